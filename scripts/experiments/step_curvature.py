"""Why ADMM's steps overshoot the trust region: the step length's curvature estimate, checked.

    python scripts/experiments/step_curvature.py [--fraction 0.5] [--seed 2] [--iterations 40]
                                                 [--set KEY=VALUE]

Algorithm 1's step theta += sqrt(2 N delta / (sum g)^T y) y lands on the trust-region boundary
1/2 s^T H s = delta only if (sum g)^T y / N equals y^T H y. This runs the ADMM federation
(Swimmer-v4, N = 8, the selection experiment's settings) and after every round measures, on
the batches of the round's participants, the curvature actually met, mean_i y^T H_i y, against
the estimate (sum g)^T y / N. Prints one line per round and the median of their ratio: the
factor by which the step's quadratic KL exceeds delta.
"""
from __future__ import annotations

import argparse
import sys

import numpy as np

from fednpg.cli import _key_value
from fednpg.config import from_dict
from fednpg.simulate import build, run_round
from fednpg_agent_node.agent import limit_threads
from msgs_adapter.checks import ConfigError


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="step_curvature.py", description=__doc__.splitlines()[0])
    p.add_argument("--fraction", type=float, default=0.5)
    p.add_argument("--seed", type=int, default=2)
    p.add_argument("--iterations", type=int, default=40)
    p.add_argument("--set", dest="overrides", type=_key_value, action="append", default=[], metavar="KEY=VALUE")
    args = p.parse_args(argv)
    try:
        cfg = from_dict({"env": "Swimmer-v4", "agents": 8, "algo": "admm", "fraction": args.fraction,
                         "seed": args.seed, "iterations": args.iterations, **dict(args.overrides)})
    except ConfigError as err:
        print(f"step_curvature.py: error: {err}", file=sys.stderr)
        return 2
    limit_threads(1)
    pool, server = build(cfg)
    agents = pool.agents
    ratios = []
    for _ in range(cfg.iterations):
        res = run_round(pool, server)
        held = [a for a in agents if a.id in res.participants]
        met = float(np.mean([res.y @ a.problem.fisher(res.y) for a in held]))
        estimate = float(sum(a.problem.gradient() for a in held) @ res.y) / len(held)
        ratio = met / estimate if estimate > 0 else float("nan")
        ratios.append(ratio)
        print(f"round {res.round:3d}  y^T H y {met:10.4g}  (sum g)^T y / N {estimate:10.4g}  ratio {ratio:8.3g}  "
              f"return {res.mean_return:7.2f}  {res.skipped}", flush=True)
    finite = [r for r in ratios if np.isfinite(r)]
    print(f"fraction {cfg.server.fraction}: median ratio {np.median(finite):.3g} over {len(finite)} stepped rounds "
          f"(1 = the step lands on the trust-region boundary)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
