"""A short learning check: the federation must beat what a wrong gradient can do.

Measured on this machine (Swimmer-v4, N=3, T=1000, 8 rounds, seeds 0-3, see
docs/benchmarks.md): the initial policy returns -8..+8; with the true gradient the mean
of rounds 6-8 was 24.2-26.3; with g_i replaced by random directions it was -6..+6 and
with -g_i it fell to about -22. A threshold of 18 sits between with room on both sides.
"""
from __future__ import annotations

import numpy as np

from fednpg.config import from_dict
from fednpg.simulate import build, run_round


def test_swimmer_admm_learns():
    cfg = from_dict({"env": "Swimmer-v4", "agents": 3, "iterations": 8, "seed": 0, "steps": 1000})
    agents, server = build(cfg)
    returns = [run_round(agents, server).mean_return for _ in range(cfg.iterations)]
    assert np.mean(returns[-3:]) > 18.0, returns
    assert np.mean(returns[-3:]) > returns[0] + 12.0, returns
