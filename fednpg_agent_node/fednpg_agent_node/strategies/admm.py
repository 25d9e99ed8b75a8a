"""FedNPG-ADMM's agent: y_i, g_i up (2d floats), the dual step at every broadcast."""
from __future__ import annotations

import numpy as np

from msgs_adapter.envelope import Envelope, make

from ..local_problem import LocalProblem
from .admm_state import AdmmState
from .base import AgentStrategy


class AdmmAgent(AgentStrategy):
    uplink_kind = "update"

    def __init__(self, *args, **kw):
        super().__init__(*args, **kw)
        self.admm = AdmmState()
        self._heard = -1  # round of the last global broadcast seen

    def state(self) -> dict:
        return {"admm": self.admm.state(), "heard": self._heard}

    def restore(self, st: dict) -> None:
        self.admm.restore(st["admm"])
        self._heard = int(st["heard"])

    def observe(self, agent: int, msg: Envelope) -> None:
        if 0 <= self._heard < msg.round - 1:
            first, last = self._heard + 1, msg.round - 1
            rounds = f"round {first}" if first == last else f"rounds {first}-{last}"
            self.log(f"agent {agent}: missed the broadcast of {rounds}: its lambda_i misses "
                     f"{last - first + 1} dual update(s)")
        self._heard = msg.round
        used = str(agent) in msg.extra.get("used", "").split(",")
        self.admm.observe(msg.rows[1], self.cfg.rho, used)

    def uplink(self, agent: int, rnd: int, prob: LocalProblem, theta: np.ndarray, y: np.ndarray,
               extra: dict) -> Envelope:
        cfg = self.cfg
        g = prob.gradient()
        y_i = self.admm.solve(g, prob.fisher, y, cfg.rho, cfg.cg_iters, cfg.cg_tol, cfg.cg_warm_start)
        self.cg_iterations = self.admm.last_cg.iterations
        return make(self.uplink_kind, cfg.algo, rnd, [y_i, g], agent=agent, **extra)
