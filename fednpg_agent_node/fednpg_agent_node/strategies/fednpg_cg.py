"""Exact FedNPG by distributed CG: g_i up, then H_i v for every CG vector the server sends."""
from __future__ import annotations

import numpy as np

from msgs_adapter.envelope import Envelope, EnvelopeError, make

from ..local_problem import LocalProblem
from .base import AgentStrategy


class DistributedCGAgent(AgentStrategy):
    uplink_kind = "grad"

    def uplink(self, agent: int, rnd: int, prob: LocalProblem, theta: np.ndarray, y: np.ndarray,
               extra: dict) -> Envelope:
        return make(self.uplink_kind, self.cfg.algo, rnd, prob.gradient(), agent=agent, **extra)

    def answer(self, agent: int, msg: Envelope, prob: LocalProblem) -> Envelope:
        if msg.kind != "cgvec":
            return super().answer(agent, msg, prob)
        if msg.d != prob.theta.size:
            raise EnvelopeError(f"cgvec has d={msg.d}, this agent's policy has d={prob.theta.size}")
        return make("fvp", self.cfg.algo, msg.round, prob.fisher(msg.rows[0]), agent=agent,
                    it=msg.extra.get("it", "0"))
