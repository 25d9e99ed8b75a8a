"""The agent half of one-step ADMM (Algorithm 1, lines 6-8), on any SPD operator H_i."""
from __future__ import annotations

from typing import Callable

import numpy as np

from fednpg_server_node.cg import CGIteration, conjugate_gradient

Operator = Callable[[np.ndarray], np.ndarray]


class AdmmState:
    """lambda_i and y_i: they persist across policy iterations, as in Algorithm 1.

    Both start at the first broadcast y^0 (y_i^0 = y^0, lambda_i = 0), so the dual update
    of round 1 is a no-op and sum_i lambda_i = 0 holds under full participation.
    """

    def __init__(self) -> None:
        self.lam: np.ndarray | None = None
        self.y_i: np.ndarray | None = None
        self.last_cg: CGIteration | None = None

    def step(self, g: np.ndarray, hvp: Operator, y: np.ndarray, rho: float,
             cg_iters: int, cg_tol: float) -> np.ndarray:
        """lambda_i += rho (y_i - y); y_i = (H_i + rho I)^-1 (g_i - lambda_i + rho y), by CG from y_i."""
        if self.y_i is None or self.lam is None:
            self.y_i, self.lam = y.copy(), np.zeros_like(y)
        self.lam += rho * (self.y_i - y)
        rhs = g - self.lam + rho * y
        self.last_cg = conjugate_gradient(lambda v: hvp(v) + rho * v, rhs, x0=self.y_i,
                                          iters=cg_iters, tol=cg_tol)
        self.y_i = self.last_cg.x
        return self.y_i
