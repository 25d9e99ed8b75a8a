"""ADMM (Algorithm 1) on random SPD quadratics, where the answer is known in closed form."""
from __future__ import annotations

import math

import numpy as np
import pytest

from fednpg_agent_node.admm import AdmmState
from fednpg_server_node.aggregation import admm_direction, trust_region_step


def spd(rng: np.random.Generator, d: int, cond: float = 30.0) -> np.ndarray:
    q, _ = np.linalg.qr(rng.standard_normal((d, d)))
    return q @ np.diag(np.geomspace(1.0, cond, d)) @ q.T / 10.0


def run_admm(hs, gs, rho, rounds, cg_iters=None):
    d = gs[0].size
    states = [AdmmState() for _ in hs]
    y = np.zeros(d)
    for _ in range(rounds):
        ys = [s.step(g, (lambda v, h=h: h @ v), y, rho, cg_iters or 4 * d, 1e-28) for s, h, g in zip(states, hs, gs)]
        y = admm_direction(ys)
    return y, states


@pytest.mark.parametrize("n,rho", [(2, 0.1), (4, 0.5), (8, 1.0)])
def test_converges_to_global_newton_direction(n, rho):
    rng = np.random.default_rng(n)
    d = 12
    hs = [spd(rng, d) for _ in range(n)]
    gs = [rng.standard_normal(d) for _ in range(n)]
    y, _ = run_admm(hs, gs, rho, rounds=400)
    exact = np.linalg.solve(sum(hs), sum(gs))
    assert np.allclose(y, exact, rtol=1e-6, atol=1e-8)


def test_one_round_is_not_the_answer():
    """Guards the test above: a single ADMM step is far from (sum H)^-1 sum g."""
    rng = np.random.default_rng(0)
    hs = [spd(rng, 12) for _ in range(4)]
    gs = [rng.standard_normal(12) for _ in range(4)]
    y, _ = run_admm(hs, gs, 0.5, rounds=1)
    exact = np.linalg.solve(sum(hs), sum(gs))
    assert np.linalg.norm(y - exact) > 0.1 * np.linalg.norm(exact)


def test_duals_sum_to_zero_under_full_participation():
    rng = np.random.default_rng(3)
    hs = [spd(rng, 10) for _ in range(5)]
    gs = [rng.standard_normal(10) for _ in range(5)]
    states = [AdmmState() for _ in hs]
    y = np.zeros(10)
    for k in range(30):
        # g_i change every round, as they do between policy iterations
        gs = [g + 0.1 * rng.standard_normal(10) for g in gs]
        ys = [s.step(g, (lambda v, h=h: h @ v), y, 0.3, 3, 1e-12) for s, h, g in zip(states, hs, gs)]
        y = admm_direction(ys)
        if k:
            assert np.abs(sum(s.lam for s in states)).max() < 1e-10
    assert max(np.abs(s.lam).max() for s in states) > 1e-3  # the duals are not trivially zero


def test_single_agent_converged_step_is_npg_step():
    rng = np.random.default_rng(7)
    d, delta = 9, 0.01
    h, g, theta = spd(rng, d), rng.standard_normal(d), rng.standard_normal(d)
    y, _ = run_admm([h], [g], rho=0.2, rounds=300)
    step = trust_region_step(theta, y, g, 1, delta, eta=1.0)
    hinv_g = np.linalg.solve(h, g)
    npg = theta + math.sqrt(2 * delta / (g @ hinv_g)) * hinv_g
    assert np.allclose(step.theta, npg, rtol=1e-7, atol=1e-10)
    # and the step sits on the trust-region boundary: 1/2 s^T H s = delta
    s = step.theta - theta
    assert 0.5 * s @ h @ s == pytest.approx(delta, rel=1e-6)
