"""Standard FedNPG's agent: g_i and the explicit d x d H_i up, O(d^2)."""
from __future__ import annotations

import numpy as np

from msgs_adapter.checks import ConfigError
from msgs_adapter.envelope import Envelope, make

from ..local_problem import LocalProblem
from .base import AgentStrategy


class DenseAgent(AgentStrategy):
    uplink_kind = "hessian"

    def __init__(self, *args, **kw):
        super().__init__(*args, **kw)
        d, cap = self.policy.spec.d, self.cfg.max_dense_d
        if d > cap:
            raise ConfigError(f"algo=fednpg ships the d x d Hessian; d={d} exceeds max_dense_d="
                              f"{cap} ({d ** 2 * 8 / 1e9:.1f} GB per agent): use fednpg-cg")

    def uplink(self, agent: int, rnd: int, prob: LocalProblem, theta: np.ndarray, y: np.ndarray,
               extra: dict) -> Envelope:
        return make(self.uplink_kind, self.cfg.algo, rnd, [prob.gradient()[None, :], prob.fisher.dense()],
                    agent=agent, **extra)
