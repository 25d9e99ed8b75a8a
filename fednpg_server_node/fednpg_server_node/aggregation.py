"""The server's arithmetic, as pure functions of the received vectors (replayable from a log)."""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Step:
    theta: np.ndarray
    alpha: float          # multiplier of y in theta += alpha y (0 when skipped)
    skipped: str          # "" or why no step was taken
    kl: float = math.nan          # the step's mean KL, measured on the round's batches (line search)
    gain: float = math.nan        # its surrogate gain, likewise
    tries: int = 0                # step lengths the line search evaluated before accepting
    fraction: float = math.nan    # accepted step / the curvature's full step (0: none accepted)

    def norm(self, theta_old: np.ndarray) -> float:
        return float(np.linalg.norm(self.theta - theta_old))


def trust_region_step(theta: np.ndarray, y: np.ndarray, g_sum: np.ndarray, n: int,
                      delta: float, eta: float) -> Step:
    """theta + eta sqrt(2 N delta / (sum g)^T y) y  (Algorithm 1, line 13).

    (sum g)^T y is positive when y solves an SPD system with right-hand side sum g. If it
    is not positive or not finite (a poorly converged ADMM iterate, say) the direction is
    not an ascent direction of the surrogate: theta stays put and the reason is returned.
    """
    denom = float(g_sum @ y)
    if not math.isfinite(denom) or denom <= 0.0:
        return Step(theta.copy(), 0.0, f"(sum g)^T y = {denom:.3g} is not positive")
    alpha = eta * math.sqrt(2.0 * n * delta / denom)
    return Step(theta + alpha * y, alpha, "")


def admm_direction(ys: list[np.ndarray]) -> np.ndarray:
    """y^k = mean of the y_i (Algorithm 1, line 12): the latest one of every agent heard from."""
    return np.mean(ys, axis=0)


def dense_direction(gs: list[np.ndarray], hs: list[np.ndarray]) -> np.ndarray:
    """Standard FedNPG: (sum H_i)^-1 sum g_i, by a direct solve of the averaged H."""
    g = np.mean(gs, axis=0)
    try:
        return np.linalg.solve(np.mean(hs, axis=0), g)
    except np.linalg.LinAlgError:
        return np.full_like(g, np.nan)  # singular: trust_region_step skips the step


def fedavg_delta(theta: np.ndarray, deltas: list[np.ndarray]) -> Step:
    """FedPPO: theta + mean(theta_i - theta)."""
    return Step(theta + np.mean(deltas, axis=0), 1.0, "")
