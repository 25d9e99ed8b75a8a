"""One federated agent: answers the server's broadcasts with its local step.

The simulator and the ROS agent node both drive this object with Envelopes, so the
mathematics (and the random streams) are the same in both.
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Callable

import numpy as np
import torch
from threadpoolctl import threadpool_limits

from msgs_adapter.checks import ConfigError
from msgs_adapter.envelope import Envelope, EnvelopeError, make

from .admm import AdmmState
from .config import AgentConfig
from .critic import Critic
from .local_problem import LocalProblem
from .policy import GaussianPolicy, PolicySpec
from .ppo import PPOLearner
from .rollout import Sampler, gae, make_env


def agent_seed(seed: int, agent_id: int) -> int:
    """Independent, reproducible stream per agent (same in every process)."""
    return int(np.random.SeedSequence([seed, agent_id]).generate_state(1)[0])


def policy_spec(env_id: str, hidden: tuple[int, ...]) -> PolicySpec:
    env, _ = make_env(env_id, 0)
    spec = PolicySpec(int(env.observation_space.shape[0]), int(env.action_space.shape[0]), tuple(hidden))
    env.close()
    return spec


@dataclass
class RoundReport:
    """What the agent did in its last local step (for metrics topics and progress)."""

    round: int
    episode_returns: list[float]
    env_steps: int
    timings: dict[str, float] = field(default_factory=dict)
    cg_iterations: int = 0


class FedAgent:
    def __init__(self, agent_id: int, cfg: AgentConfig, seed: int, log: Callable[[str], None] = lambda _: None):
        self.id, self.cfg, self.log = agent_id, cfg, log
        s = agent_seed(seed, agent_id)
        self.spec = policy_spec(cfg.env_id, cfg.hidden)
        self.policy = GaussianPolicy(self.spec)
        self.sampler = Sampler(cfg.env_id, self.policy, s)
        self.critic = Critic(self.spec.obs_dim, cfg.hidden, cfg.critic_lr, cfg.critic_epochs,
                             cfg.critic_minibatch, s + 1)
        self.admm = AdmmState()
        self.ppo = (PPOLearner(self.policy, self.spec.d, cfg.ppo_lr, cfg.ppo_clip, cfg.ppo_epochs,
                               cfg.ppo_minibatch, s + 2) if cfg.algo == "fedppo" else None)
        if cfg.algo == "fednpg" and self.spec.d > cfg.max_dense_d:
            raise ConfigError(
                f"algo=fednpg ships the d x d Hessian; d={self.spec.d} exceeds max_dense_d="
                f"{cfg.max_dense_d} ({self.spec.d ** 2 * 8 / 1e9:.1f} GB per agent): use fednpg-cg")
        self.problem: LocalProblem | None = None
        self.round = -1
        self.report: RoundReport | None = None
        self._last: tuple[tuple, Envelope | None] | None = None
        self._heard = -1  # round of the last global broadcast seen

    @property
    def d(self) -> int:
        return self.spec.d

    def handle(self, msg: Envelope) -> Envelope | None:
        """Reply to a broadcast, or None when this agent is not selected for the round.

        A repeated broadcast (the server re-sends when its quorum was not met) gets the
        same reply again: the local step, and the ADMM state, advance once per round.
        """
        if msg.d != self.d:
            raise EnvelopeError(f"broadcast has d={msg.d}, this agent's policy has d={self.d}")
        key = (msg.round, msg.kind, msg.extra.get("it"))
        if self._last is not None and self._last[0] == key:
            return self._last[1]
        reply = self._reply(msg)
        self._last = (key, reply)
        return reply

    def _reply(self, msg: Envelope) -> Envelope | None:
        if msg.kind == "cgvec":
            if self.problem is None or msg.round != self.round:
                raise EnvelopeError(f"cgvec for round {msg.round}, but this agent's batch is of round {self.round}")
            return make("fvp", self.cfg.algo, msg.round, self.problem.fisher(msg.rows[0]), agent=self.id,
                        it=msg.extra.get("it", "0"))
        if msg.kind != "global":
            raise EnvelopeError(f"agents do not take kind={msg.kind} messages")
        if self.cfg.algo == "admm":
            self._observe(msg)
        selected = msg.extra.get("agents")
        if selected is not None and str(self.id) not in selected.split(","):
            return None
        return self._local_step(msg.round, msg.rows[0], msg.rows[1])

    def _observe(self, msg: Envelope) -> None:
        """The dual update every agent takes at every broadcast (see AdmmState)."""
        if 0 <= self._heard < msg.round - 1:
            first, last = self._heard + 1, msg.round - 1
            rounds = f"round {first}" if first == last else f"rounds {first}-{last}"
            self.log(f"agent {self.id}: missed the broadcast of {rounds}: its lambda_i misses "
                     f"{last - first + 1} dual update(s)")
        self._heard = msg.round
        used = str(self.id) in msg.extra.get("used", "").split(",")
        self.admm.observe(msg.rows[1], self.cfg.rho, used)

    def _local_step(self, rnd: int, theta: np.ndarray, y: np.ndarray) -> Envelope:
        cfg = self.cfg
        kl = self.problem.kl_to(theta) if self.problem is not None else None
        t0 = time.perf_counter()
        batch = self.sampler.sample(theta, cfg.steps)
        t1 = time.perf_counter()
        values = self.critic.values(np.vstack([batch.obs, batch.final_obs, batch.last_obs[None]]))
        v, v_final, v_last = values[:cfg.steps], values[cfg.steps:2 * cfg.steps], values[-1]
        next_v = np.append(v[1:], v_last)
        next_v[batch.boundary] = v_final[batch.boundary]
        adv = gae(batch.rew, v, next_v, batch.terminal, batch.boundary, cfg.gamma, cfg.gae_lambda)
        self.critic.fit(batch.obs, adv + v)
        if cfg.normalize_adv:
            adv = (adv - adv.mean()) / (adv.std() + 1e-8)
        t2 = time.perf_counter()
        self.problem = LocalProblem(self.policy, theta, batch.obs, batch.act, adv, cfg.damping)
        extra = {"eps": len(batch.episode_returns), "steps": cfg.steps}
        if batch.episode_returns:
            extra["ret"] = repr(float(np.mean(batch.episode_returns)))
        if kl is not None:
            extra["kl"] = repr(kl)
        reply, cg_its = self._solve(rnd, theta, y, extra)
        t3 = time.perf_counter()
        self.round = rnd
        self.report = RoundReport(rnd, batch.episode_returns, cfg.steps,
                                  {"rollout": t1 - t0, "critic": t2 - t1, "solve": t3 - t2}, cg_its)
        return reply

    def _solve(self, rnd: int, theta: np.ndarray, y: np.ndarray, extra: dict) -> tuple[Envelope, int]:
        cfg, prob, algo = self.cfg, self.problem, self.cfg.algo
        assert prob is not None
        if algo == "admm":
            g = prob.gradient()
            y_i = self.admm.solve(g, prob.fisher, y, cfg.rho, cfg.cg_iters, cfg.cg_tol)
            prob.release()
            return make("update", algo, rnd, [y_i, g], agent=self.id, **extra), self.admm.last_cg.iterations
        if algo == "fednpg":
            g = prob.gradient()
            h = prob.fisher.dense()
            prob.release()
            return make("hessian", algo, rnd, [g[None, :], h], agent=self.id, **extra), 0
        if algo == "fednpg-cg":
            return make("grad", algo, rnd, prob.gradient(), agent=self.id, **extra), 0
        assert self.ppo is not None
        delta = self.ppo.delta(theta, prob.obs, prob.act, prob.adv)
        return make("delta", algo, rnd, delta, agent=self.id, **extra), 0


def limit_threads(n: int = 1) -> None:
    """One torch and one BLAS thread per agent process.

    Several agents per 2-core machine oversubscribe otherwise, and the thread count
    changes the rounding of large matmuls: the simulator and the ROS nodes must use the
    same count to produce the same theta sequence.
    """
    torch.set_num_threads(n)
    threadpool_limits(n)
