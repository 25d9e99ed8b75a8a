"""Conjugate gradient as a resumable iteration, shared by the agent (local solve) and the
server (distributed CG, where each matvec is one round trip to the agents)."""
from __future__ import annotations

from typing import Callable

import numpy as np


class CGIteration:
    """CG on an SPD operator that is applied outside: ask ``direction()``, answer ``feed(A p)``."""

    def __init__(self, b: np.ndarray, x0: np.ndarray | None = None, r0: np.ndarray | None = None,
                 iters: int = 10, tol: float = 1e-10):
        self.x = np.zeros_like(b) if x0 is None else x0.copy()
        self.r = b.copy() if r0 is None else r0.copy()
        self.p = self.r.copy()
        self.rr = float(self.r @ self.r)
        self.iterations, self.max_iters, self.tol = 0, iters, tol
        self.broken = False

    def direction(self) -> np.ndarray | None:
        """The vector to multiply by A next, or None when CG has finished."""
        if self.broken or self.iterations >= self.max_iters or self.rr < self.tol:
            return None
        return self.p

    def feed(self, ap: np.ndarray) -> None:
        pap = float(self.p @ ap)
        if not np.isfinite(pap) or pap <= 0.0:
            self.broken = True  # not SPD along p (numerically): keep the last good iterate
            return
        alpha = self.rr / pap
        self.x += alpha * self.p
        self.r -= alpha * ap
        rr_new = float(self.r @ self.r)
        self.p = self.r + (rr_new / self.rr) * self.p
        self.rr = rr_new
        self.iterations += 1

    @property
    def residual_norm(self) -> float:
        return float(np.sqrt(self.rr))


def conjugate_gradient(matvec: Callable[[np.ndarray], np.ndarray], b: np.ndarray,
                       x0: np.ndarray | None = None, iters: int = 10, tol: float = 1e-10) -> CGIteration:
    """Solve A x = b from x0 (warm start costs one extra matvec); returns the finished iteration."""
    warm = x0 is not None and bool(np.any(x0))
    cg = CGIteration(b, x0, b - matvec(x0) if warm else None, iters, tol)
    while (p := cg.direction()) is not None:
        cg.feed(matvec(p))
    return cg
