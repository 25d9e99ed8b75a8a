"""How much of the best step a federation's direction y gets, against the exact NPG direction.

    python scripts/experiments/direction_quality.py RUN_DIR [--rounds 20]

Where ADMM ends below FedNPG, the first suspect is its direction: one ADMM iteration per round,
not the solved system. This measures it. It continues a ``fednpg simulate`` run from its last
resume point, in memory (the run directory is only read), for ``--rounds`` rounds, and after each
one measures on the participants' batches, with g = mean g_i and H = mean (H_i + damping I):

- efficiency = g^T y / sqrt(y^T H y) / sqrt(g^T x*), with x* = H^-1 g by CG to 1e-10: the share of
  the best first-order surrogate gain on the trust region's boundary that a step along y gets
  (1 for the exact NPG direction, whatever y's length; the step rule only sets the length);
- cos(y, x*), the plain angle.

One line per round, then the medians. Under agent selection y also holds the left-out agents'
last y_i, while g and H are the participants': the measure is then against this round's data.
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

from fednpg.runs import read_config
from fednpg.simulate import build, resume_server, run_round
from fednpg_agent_node.agent import limit_threads
from fednpg_agent_node.state_io import StateError
from fednpg_server_node.cg import conjugate_gradient
from fednpg_server_node.checkpoint import CheckpointError
from msgs_adapter.checks import ConfigError

EXACT_ITERS = 500
EXACT_TOL = 1e-10


def quality(y: np.ndarray, problems: list) -> tuple[float, float, int]:
    """(efficiency, cos(y, x*), CG iterations for x*) on these agents' batches."""
    g = np.mean([p.gradient() for p in problems], axis=0)

    def hv(v: np.ndarray) -> np.ndarray:
        return np.mean([p.fisher(v) for p in problems], axis=0)

    cg = conjugate_gradient(hv, g, iters=EXACT_ITERS, tol=EXACT_TOL)
    best = float(g @ cg.x)
    efficiency = float(g @ y) / np.sqrt(float(y @ hv(y))) / np.sqrt(best)
    cos = float(y @ cg.x) / (np.linalg.norm(y) * np.linalg.norm(cg.x))
    return efficiency, cos, cg.iterations


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="direction_quality.py", description=__doc__.splitlines()[0])
    p.add_argument("run", type=Path, help="a fednpg simulate run directory with a resume point")
    p.add_argument("--rounds", type=int, default=20)
    args = p.parse_args(argv)
    limit_threads(1)
    try:
        if args.rounds < 1:
            raise ConfigError(f"--rounds must be at least 1, got {args.rounds}")
        cfg = read_config(args.run)
        pool, server = build(cfg)
    except ConfigError as err:
        print(f"direction_quality.py: error: {err}", file=sys.stderr)
        return 2
    try:
        server = resume_server(cfg, args.run, pool, server)
        effs, coss = [], []
        print(f"{args.run}: {cfg.algo}, N = {cfg.agents}, from round {server.state.round}", flush=True)
        for _ in range(args.rounds):
            res = run_round(pool, server)
            held = [a.problem for a in pool.agents if a.id in res.participants]
            eff, cos, iters = quality(res.y, held)
            effs.append(eff)
            coss.append(cos)
            print(f"round {res.round:5d}  efficiency {eff:7.4f}  cos(y, x*) {cos:7.4f}  exact CG iterations "
                  f"{iters:3d}  return {res.mean_return:8.2f}", flush=True)
    except (ConfigError, StateError, CheckpointError) as err:
        print(f"direction_quality.py: error: {err}", file=sys.stderr)
        return 2
    finally:
        pool.close()
    print(f"median efficiency {np.median(effs):.4f}, median cos(y, x*) {np.median(coss):.4f} over "
          f"{len(effs)} rounds (1 = the exact NPG direction)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
