"""The rollout half of a local step, as SB3 splits a rollout buffer from the training step:
sample T steps, fit the critic, compute GAE. A strategy then works on the LocalProblem."""
from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from msgs_adapter.moments import Moments

from .config import AgentConfig
from .critic import Critic, explained_variance
from .local_problem import LocalProblem
from .policy import GaussianPolicy
from .rollout import ObsNormalizer, Sampler, gae


@dataclass
class Collected:
    problem: LocalProblem
    episode_returns: list[float]
    explained_variance: float          # of the critic's values before this batch's fit
    obs_moments: Moments               # of the batch's raw observations
    timings: dict[str, float] = field(default_factory=dict)


class Collector:
    def __init__(self, cfg: AgentConfig, policy: GaussianPolicy, seed: int):
        self.cfg, self.policy = cfg, policy
        spec = policy.spec
        self.sampler = Sampler(cfg.env_id, policy, seed)
        self.critic = Critic(spec.obs_dim, cfg.hidden, spec.activation, cfg.critic_lr, cfg.critic_epochs,
                             cfg.critic_minibatch, seed + 1, cfg.critic_normalize_targets)

    def state(self) -> dict:
        return {"sampler": self.sampler.state(), "critic": self.critic.state()}

    def restore(self, st: dict) -> None:
        self.sampler.restore(st["sampler"])
        self.critic.restore(st["critic"])

    def collect(self, theta: np.ndarray, norm: ObsNormalizer | None = None) -> Collected:
        cfg, t0 = self.cfg, time.perf_counter()
        batch = self.sampler.sample(theta, cfg.steps, norm)
        t1 = time.perf_counter()
        values = self.critic.values(np.vstack([batch.obs, batch.final_obs, batch.last_obs[None]]))
        v, v_final, v_last = values[:cfg.steps], values[cfg.steps:2 * cfg.steps], values[-1]
        next_v = np.append(v[1:], v_last)
        next_v[batch.boundary] = v_final[batch.boundary]
        adv = gae(batch.rew, v, next_v, batch.terminal, batch.boundary, cfg.gamma, cfg.gae_lambda)
        returns = adv + v
        ev = explained_variance(v, returns)
        self.critic.fit(batch.obs, returns)
        if cfg.normalize_adv:
            adv = (adv - adv.mean()) / (adv.std() + 1e-8)
        t2 = time.perf_counter()
        problem = LocalProblem(self.policy, theta, batch.obs, batch.act, adv, cfg.damping)
        return Collected(problem, batch.episode_returns, ev, batch.raw_moments,
                         {"rollout": t1 - t0, "critic": t2 - t1})
