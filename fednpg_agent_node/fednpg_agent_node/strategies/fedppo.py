"""FedPPO's agent: local clipped-surrogate epochs, theta_i - theta up (d floats)."""
from __future__ import annotations

import numpy as np

from msgs_adapter.envelope import Envelope, make

from ..local_problem import LocalProblem
from .base import AgentStrategy
from .ppo_learner import PPOLearner


class PPOAgent(AgentStrategy):
    uplink_kind = "delta"

    def __init__(self, cfg, policy, seed, log):
        super().__init__(cfg, policy, seed, log)
        self.ppo = PPOLearner(policy, policy.spec.d, cfg.ppo_lr, cfg.ppo_clip, cfg.ppo_epochs,
                              cfg.ppo_minibatch, seed + 2)

    def state(self) -> dict:
        return self.ppo.state()

    def restore(self, st: dict) -> None:
        self.ppo.restore(st)

    def uplink(self, agent: int, rnd: int, prob: LocalProblem, theta: np.ndarray, y: np.ndarray,
               extra: dict) -> Envelope:
        delta = self.ppo.delta(theta, prob.obs, prob.act, prob.adv)
        return make(self.uplink_kind, self.cfg.algo, rnd, delta, agent=agent, **extra)
