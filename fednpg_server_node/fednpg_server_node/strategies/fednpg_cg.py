"""Exact FedNPG by distributed CG: CG on mean(H_i) x = mean(g_i), one round trip per iteration."""
from __future__ import annotations

import numpy as np

from msgs_adapter.envelope import Envelope, make

from ..cg import CGIteration
from .base import Ask, Direction, Outcome, ServerStrategy


class DistributedCGServer(ServerStrategy):
    uplink_kind = "grad"

    def first(self, state, received: dict[int, Envelope]) -> Outcome:
        self.agents = sorted(received)
        gs = [received[a].rows[0] for a in self.agents]
        self.g_sum = np.sum(gs, axis=0)
        self.cg = CGIteration(np.mean(gs, axis=0), iters=self.cfg.cg_iters, tol=self.cfg.cg_tol)
        self.round = next(iter(received.values())).round
        return self._ask()

    def next(self, state, received: dict[int, Envelope], missing: list[int]) -> Outcome:
        if missing:
            self.log(f"round {self.round}: CG stopped at iteration {self.cg.iterations}: "
                     f"the operator changed when agent(s) {missing} dropped out")
            self.agents = [a for a in self.agents if a not in missing]
            return self._done()
        self.cg.feed(np.mean([received[a].rows[0] for a in self.agents], axis=0))
        return self._ask()

    def _ask(self) -> Outcome:
        p = self.cg.direction()
        if p is None:
            return self._done()
        it = str(self.cg.iterations)
        return Ask(make("cgvec", self.cfg.algo, self.round, p, it=it, agents=",".join(map(str, self.agents))),
                   "fvp", self.agents, p.size, it)

    def _done(self) -> Direction:
        return Direction(self.cg.x, self.g_sum, len(self.agents), self.cg.iterations, list(self.agents))
