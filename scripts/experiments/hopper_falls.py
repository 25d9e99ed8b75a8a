"""Why a trained hopper falls: which of Hopper's health checks ends each episode.

    python scripts/experiments/hopper_falls.py RUN_DIR [--episodes 10] [--seed 0] [--round K]

Hopper-v4's episode ends (before its 1,000-step limit) when the torso drops below z = 0.7, tilts
past |angle| = 0.2 rad, or a state leaves [-100, 100]. On our plateaus the policy runs fast and
falls (docs/RESULTS.md): this says which check it fails, and when, with the mean action, so
a fix can aim at it. One line per episode, then the counts.
"""
from __future__ import annotations

import argparse
import sys
from collections import Counter
from pathlib import Path

import numpy as np

from fednpg.evaluate import load_policy, run_episodes
from fednpg_server_node.checkpoint import CheckpointError
from msgs_adapter.checks import ConfigError


def failed_check(env) -> str:
    """The health check the hopper's final state fails ('' if healthy: the time limit ended it)."""
    u = env.unwrapped
    z, angle = float(u.data.qpos[1]), float(u.data.qpos[2])
    lo_z, hi_z = u._healthy_z_range
    lo_a, hi_a = u._healthy_angle_range
    lo_s, hi_s = u._healthy_state_range
    state = u.state_vector()[2:]
    causes = ([f"z {z:.2f} below {lo_z:g}"] if z < lo_z else []) + ([f"z {z:.2f} above {hi_z:g}"] if z > hi_z else [])
    if not lo_a < angle < hi_a:
        causes.append(f"angle {angle:+.2f} rad past {'+' if angle > 0 else '-'}{hi_a:g}")
    if not np.all((lo_s < state) & (state < hi_s)):
        causes.append("a state out of range")
    return ", ".join(causes)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="hopper_falls.py", description=__doc__.splitlines()[0])
    p.add_argument("run", type=Path)
    p.add_argument("--episodes", type=int, default=10)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--round", type=int, default=None, help="the checkpoint's round (default: the newest; a run without checkpoints: its export)")
    args = p.parse_args(argv)
    try:
        pol = load_policy(args.run, args.round)
        if not pol.cfg.env.startswith("Hopper"):
            raise ConfigError(f"{args.run} is a {pol.cfg.env} run; this reads Hopper's health checks")
    except (ConfigError, CheckpointError) as err:
        print(f"hopper_falls.py: error: {err}", file=sys.stderr)
        return 2
    causes: list[str] = []
    returns, lengths, _ = run_episodes(pol, args.episodes, args.seed, True, on_end=lambda env: causes.append(
        failed_check(env)))
    for k, (ret, n, cause) in enumerate(zip(returns, lengths, causes, strict=True)):
        print(f"episode {k}: return {ret:8.1f}, {n:4d} steps, {cause or 'time limit'}")
    kinds = Counter(c.split(" ")[0] if c else "time limit" for c in causes)
    print(f"{args.run} round {pol.round}, mean action: " + ", ".join(f"{v} ended by {k}" for k, v in kinds.items()))
    return 0


if __name__ == "__main__":
    sys.exit(main())
