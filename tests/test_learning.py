"""A short learning check: the federation must beat what a wrong gradient can do.

Measured on this machine (Swimmer-v4, N=3, T=1000, 8 rounds, seeds 0-3, see
docs/benchmarks.md): the initial policy returns -8..+8; with the true gradient the mean
of rounds 6-8 was 24.2-26.3; with g_i replaced by random directions it was -6..+6 and
with -g_i it fell to about -22. A threshold of 18 sits between with room on both sides.
"""
from __future__ import annotations

import numpy as np
import pytest

from fednpg.config import from_dict
from fednpg.simulate import build, run_round


def test_swimmer_admm_learns():
    cfg = from_dict({"env": "Swimmer-v4", "agents": 3, "iterations": 8, "seed": 0, "steps": 1000})
    pool, server = build(cfg)
    returns = [run_round(pool, server).mean_return for _ in range(cfg.iterations)]
    assert np.mean(returns[-3:]) > 18.0, returns
    assert np.mean(returns[-3:]) > returns[0] + 12.0, returns


# The wave-1 defaults, under which long runs diverged (docs/algorithm.md, "practical settings").
WAVE1 = {"step": "paper", "damping": 0.01, "mean_output": "tanh", "critic_lr": 3e-4, "critic_epochs": 5,
         "critic_minibatch": 256, "critic_normalize_targets": False}


@pytest.mark.parametrize("settings", [{}, pytest.param(WAVE1, marks=pytest.mark.xfail(strict=True, reason=(
    "wave-1 defaults: measured 9% of steps above 1.5 delta (max 0.089) and ||theta|| 6.9 -> 30.7")))],
    ids=["defaults", "wave1-defaults"])
def test_no_late_divergence_over_200_rounds(settings):
    """Swimmer, N = 1, T = 128 (H_i of rank <= 256 against d = 452): the directions one batch
    does not see pile up when damping is small and the step is not sized on the direction
    taken. Measured with today's defaults: max KL 0.013, ||theta|| 6.9 -> 8.8."""
    cfg = from_dict({"env": "Swimmer-v4", "agents": 1, "seed": 0, "steps": 128, "hidden": [16, 16], **settings})
    pool, server = build(cfg)
    agents = pool.agents
    norms, kls = [np.linalg.norm(server.state.theta)], []
    for _ in range(200):
        res = run_round(pool, server)
        kls.append(agents[0].problem.kl_to(res.theta))  # the step's KL, measured on its own batch
        norms.append(np.linalg.norm(res.theta))
        assert np.isfinite(res.theta).all()
    kls = np.array(kls)
    assert np.mean(kls <= 1.5 * cfg.server.delta) >= 0.99, np.sort(kls)[-5:]
    assert max(norms) < 1.6 * norms[0], (norms[0], max(norms))


@pytest.mark.parametrize("warm", [False, pytest.param(True, marks=pytest.mark.xfail(strict=True, reason=(
    "CG warm-started at y_i: ||theta|| drifts (measured 16.7 -> 18.1 by round 120, 20.0 by 300)")))],
    ids=["cg-from-zero", "cg-warm-start"])
def test_admm_weights_do_not_drift_where_the_batch_cannot_see(warm):
    """Hopper, N = 1, T = 256: TRPO's ||theta|| stays at 16.7-17.2 over 300 rounds; ADMM's
    must too. A warm-started local CG reaches the exact solve in low-curvature directions,
    which the batch's KL hardly constrains, and the weights grow without bound (over 2,000
    rounds at T = 1,024: 17 -> 117, and the return fell from 2,200 to 234)."""
    cfg = from_dict({"env": "Hopper-v4", "agents": 1, "seed": 0, "steps": 256, "cg_warm_start": warm})
    pool, server = build(cfg)
    start = np.linalg.norm(server.state.theta)
    for _ in range(150):
        res = run_round(pool, server)
    assert np.linalg.norm(res.theta) < 1.05 * start, (start, np.linalg.norm(res.theta))
