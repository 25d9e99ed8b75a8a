"""Table 2's stand-in, checked at full size: explicit-Hessian FedNPG vs FedNPG by distributed CG.

    python scripts/experiments/dense_vs_cg.py [--agents 2] [--iterations 10] [--seed 0]
                                              [--cg-iters 1000] [--cg-tol 1e-20] [--out runs/experiments]
                                              [--set KEY=VALUE]   (e.g. steps=64 hidden=[8,8]: smoke runs)

Where the explicit-Hessian FedNPG (``algo=fednpg``: every agent ships its d x d H_i) is too large
to run, Table 2 uses ``fednpg-cg``, which solves the same system mean(H_i) y = mean(g_i) by CG on
Fisher-vector products. This runs a fednpg-cg federation on Swimmer-v4 (d = 4,868; H_i would be
190 MB) and, in every round, also takes the explicit-Hessian FedNPG step from the very same
batches: each agent's dense H_i and g_i, the server's direct solve (``dense_direction``) and
trust-region step. Lockstep on one trajectory, because two separate runs drift apart: measured,
a 1e-10 relative difference in theta after round 1 changed the next batches enough to give
3e-6 in round 2's y (the damped Fisher is ill-conditioned). CG runs to a tight tolerance here (the experiments cap it at 100
iterations). Writes ``OUT/dense_vs_cg/report.md``, ``report.json`` and a PNG. Exit status 0 if
every round's y agrees to 1e-6 (relative).
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from fednpg.cli import _key_value  # noqa: E402
from fednpg.config import from_dict  # noqa: E402
from fednpg.simulate import build, run_round  # noqa: E402
from fednpg_agent_node.agent import limit_threads  # noqa: E402
from fednpg_server_node.aggregation import dense_direction, trust_region_step  # noqa: E402
from msgs_adapter.checks import ConfigError  # noqa: E402

AGREE_RTOL = 1e-6


def rel(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.linalg.norm(a - b) / max(np.linalg.norm(a), 1e-300))


def lockstep(settings: dict) -> dict:
    """Per round: the fednpg-cg result and the explicit-Hessian step from the same batches."""
    cfg = from_dict(settings)
    limit_threads(1)
    pool, server = build(cfg)
    agents = pool.agents
    d, rows, t0 = agents[0].d, [], time.perf_counter()
    for k in range(1, cfg.iterations + 1):
        theta = server.state.theta.copy()
        res = run_round(pool, server)
        problems = [a.problem for a in agents if a.id in res.participants]
        gs = [p.gradient() for p in problems]
        y = dense_direction(gs, [p.fisher.dense() for p in problems])
        step = trust_region_step(theta, y, np.sum(gs, axis=0), len(gs), cfg.server.delta, cfg.server.eta)
        rows.append({"round": k, "y_rel_diff": rel(y, res.y),
                     "y_cosine": float(y @ res.y / (np.linalg.norm(y) * np.linalg.norm(res.y))),
                     "theta_rel_diff": rel(step.theta - theta, res.theta - theta),
                     "cg_iterations": res.cg_iterations, "return": res.mean_return,
                     "dense_uplink_bytes_per_agent": (d + d * d) * 8,
                     "cg_uplink_bytes_per_agent": float(np.mean(list(res.uplink_bytes.values())))})
        left = (time.perf_counter() - t0) / k * (cfg.iterations - k)
        print(f"round {k:3d}/{cfg.iterations}  rel. diff y {rows[-1]['y_rel_diff']:.2e}  "
              f"CG iterations {res.cg_iterations}  return {res.mean_return:8.2f}  left {left:5.0f} s", flush=True)
    return {"settings": settings, "d": d, "rounds": rows, "wall_time_s": time.perf_counter() - t0,
            "agree": all(r["y_rel_diff"] <= AGREE_RTOL for r in rows)}


def plot(rep: dict, out: Path) -> Path:
    k = [r["round"] for r in rep["rounds"]]
    fig, ax = plt.subplots(figsize=(6.4, 4.0))
    ax.semilogy(k, [r["y_rel_diff"] for r in rep["rounds"]], "o-", label="|y_dense - y_cg| / |y_dense|")
    ax.semilogy(k, [r["theta_rel_diff"] for r in rep["rounds"]], "s-", label="same, for the step on theta")
    ax.axhline(AGREE_RTOL, color="grey", ls=":", label=f"pass line {AGREE_RTOL:g}")
    ax.set(xlabel="iteration", ylabel="relative difference",
           title="Swimmer-v4: explicit-Hessian FedNPG vs distributed CG")
    ax.grid(alpha=0.3, which="both")
    ax.legend(fontsize=8)
    fig.tight_layout()
    path = out / "dense_vs_cg.png"
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def report_md(rep: dict, png: str) -> str:
    st = rep["settings"]
    lines = ["# Explicit-Hessian FedNPG vs distributed-CG FedNPG, Swimmer-v4", "",
             f"{st['agents']} agents, seed {st['seed']}, {st['iterations']} iterations, d = {rep['d']:,}, CG up to "
             f"{st['cg_iters']} iterations or squared residual < {st['cg_tol']:g}; both steps from the same batches "
             f"in every round. Every round's y agrees to {AGREE_RTOL:g}: {'yes' if rep['agree'] else '**no**'}. "
             f"Wall time {rep['wall_time_s']:.0f} s.", "", f"![difference per round]({png})", "",
             "| round | rel. diff y | cosine y | rel. diff step | CG iterations | return "
             "| uplink B/agent dense | uplink B/agent CG |", "|---|---|---|---|---|---|---|---|"]
    for r in rep["rounds"]:
        lines.append(f"| {r['round']} | {r['y_rel_diff']:.2e} | {r['y_cosine']:.12f} | {r['theta_rel_diff']:.2e} "
                     f"| {r['cg_iterations']} | {r['return']:.3f} "
                     f"| {r['dense_uplink_bytes_per_agent']:,.0f} | {r['cg_uplink_bytes_per_agent']:,.0f} |")
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="dense_vs_cg.py", description=__doc__.splitlines()[0])
    p.add_argument("--agents", type=int, default=2)
    p.add_argument("--iterations", type=int, default=10)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--cg-iters", type=int, default=1000)
    p.add_argument("--cg-tol", type=float, default=1e-20)
    p.add_argument("--out", default="runs/experiments")
    p.add_argument("--set", dest="overrides", type=_key_value, action="append", default=[], metavar="KEY=VALUE",
                   help="any other setting, repeatable")
    args = p.parse_args(argv)
    here = Path(args.out) / "dense_vs_cg"
    settings = {"env": "Swimmer-v4", "agents": args.agents, "iterations": args.iterations, "seed": args.seed,
                "algo": "fednpg-cg", "cg_iters": args.cg_iters, "cg_tol": args.cg_tol, **dict(args.overrides)}
    try:
        rep = lockstep(settings)
    except ConfigError as err:
        print(f"dense_vs_cg.py: error: {err}", file=sys.stderr)
        return 2
    here.mkdir(parents=True, exist_ok=True)
    png = plot(rep, here)
    (here / "report.json").write_text(json.dumps(rep, indent=1))
    (here / "report.md").write_text(report_md(rep, png.name))
    worst = max(r["y_rel_diff"] for r in rep["rounds"])
    print(f"worst relative difference of y over {args.iterations} rounds: {worst:.2e}; "
          f"agree to {AGREE_RTOL:g}: {rep['agree']}; wrote {here / 'report.md'}")
    return 0 if rep["agree"] else 1


if __name__ == "__main__":
    sys.exit(main())
