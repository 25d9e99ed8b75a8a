"""What the Byzantine norm screen costs in reward, and what one scaled y_i does with and without it.

    python scripts/bench_screening.py [--iterations 100] [--seed 0] [--scales 1000,-1000] [--screen 3]
        [--out runs/bench_screening]

Swimmer-v4, N = 8, FedNPG-ADMM, everything else at the defaults. Runs: clean, then attacked
with each of --scales, each with the screen off and on. In the attacked runs agent 0 is
compromised but authenticated: every round it sends its honest y_i times the scale (its
signature would verify); a negative scale points y downhill.
Per run: the final reward (mean return over the last 10% of rounds), the rounds run (a run
stops when an honest agent's local step is no longer finite), the rounds whose step had a
KL above 1.5 delta, the screened updates, and ||theta|| at the end.
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import math
from pathlib import Path

import numpy as np

from fednpg.config import from_dict
from fednpg.diagnostics import final
from fednpg.simulate import build
from fednpg_agent_node.agent import limit_threads
from fednpg_server_node.server import RoundResult
from msgs_adapter.envelope import EnvelopeError


def run(iterations: int, seed: int, scale: float, screen: float) -> dict:
    cfg = from_dict({"env": "Swimmer-v4", "agents": 8, "algo": "admm", "iterations": iterations, "seed": seed,
                     "screen": screen})
    pool, server = build(cfg)
    returns, kls, broken = [], [], ""
    try:
        for k in range(1, iterations + 1):
            msg = server.open_round()
            try:
                while True:
                    for reply in pool.handle(msg):
                        if reply.agent == 0 and reply.kind == "update" and scale != 1.0:
                            reply = dataclasses.replace(reply, rows=np.vstack([reply.rows[0] * scale, reply.rows[1:]]))
                        server.offer(reply)
                    nxt = server.close_phase()
                    if isinstance(nxt, RoundResult):
                        break
                    msg = nxt if nxt is not None else msg
            except EnvelopeError as err:  # an honest agent's own local step is no longer finite
                broken = f"round {k}: {err}"
                break
            returns.append(nxt.mean_return)
            kls.append(nxt.kl)
    finally:
        pool.close()
    kl = np.array(kls)
    return {"final_reward": final(np.array(returns)), "rounds": len(returns), "broken": broken,
            "kl_over_1.5delta": int(np.sum(kl > 1.5 * cfg.server.delta)),
            "kl_max": float(np.nanmax(kl)) if len(kl) else math.nan,
            "screened": int(server.state.rejected.get("screened", 0)),
            "theta_norm": float(np.linalg.norm(server.state.theta))}


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--iterations", type=int, default=100)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--scales", default="1000,-1000")
    p.add_argument("--no-clean", action="store_true", help="only the attacked runs")
    p.add_argument("--screen", type=float, default=3.0)
    p.add_argument("--out", default="runs/bench_screening")
    a = p.parse_args(argv)
    limit_threads(1)
    rows = {}
    for scale in [*([] if a.no_clean else [1.0]), *(float(x) for x in a.scales.split(","))]:
        for screen in (0.0, a.screen):
            what = "clean" if scale == 1.0 else f"agent 0 sends {scale:g} x y_i"
            name = f"{what}, screen {'off' if not screen else f'{screen:g}x median'}"
            rows[name] = run(a.iterations, a.seed, scale, screen)
            r = rows[name]
            print(f"| {name} | {r['final_reward']:.1f} | {r['rounds']}{' (' + r['broken'] + ')' if r['broken'] else ''} "
                  f"| {r['kl_over_1.5delta']} | {r['kl_max']:.3g} | {r['screened']} | {r['theta_norm']:.1f} |", flush=True)
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "summary.json").write_text(json.dumps(rows, indent=1, allow_nan=True))
    print(f"wrote {out / 'summary.json'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
