"""The Table 2 run Swimmer-v4, N = 4, FedNPG-ADMM, seed 0, once more as a real ROS 2 deployment.

    python scripts/experiments/ros_spot_check.py [--budget cpu|paper] [--out runs/experiments]
                                                 [--iterations-override N] [--set KEY=VALUE]

The simulator run is table2_swimmer's own (``agents=4_algo=admm_seed=0``, run by run.py's
runner if it is not there yet), so the ROS run is checked against the very number in the
table. The ROS run (``fednpg run --record``) goes to ``OUT/BUDGET/ros_spot_check/ros``. The
report (``ros_spot_check/spot_check.md`` and ``.json``, plots) puts side by side, per round:

- the two reward curves, which must be identical, and the final thetas, which must be
  bit-identical: agents seed their streams the same way and run one BLAS thread in both;
- the uplink per agent that ``fednpg audit FILE --json`` counts in the traffic/ bag, against the
  simulator's accounting (metrics.csv ``uplink_bytes_per_agent``, float64 payload) and theory.

Both runs resume like run.py's: a complete one is kept, a partial one redone. Exit status 0 if
everything matches, 1 if not, 2 on bad input.
"""
from __future__ import annotations

import dataclasses
import json
import math
import shutil
import subprocess
import sys
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parent))
import run as exprun  # noqa: E402  (scripts/experiments/run.py)

from fednpg.plot import read_metrics  # noqa: E402
from fednpg_server_node import checkpoint  # noqa: E402
from msgs_adapter.checks import ConfigError  # noqa: E402

EXPERIMENT = "table2_swimmer"
POINT = {"agents": 4, "algo": "admm"}
SEED = 0


def spot_run(budget: str, overrides: dict[str, Any], out: Path) -> exprun.Run:
    """table2_swimmer's N = 4 ADMM seed-0 run, as run.py plans it."""
    runs = exprun.plan(exprun.load_experiments(), budget, overrides, out)
    for r in runs[EXPERIMENT]:
        if r.point == POINT and r.cfg.seed == SEED:
            return r
    raise ConfigError(f"{EXPERIMENT} has no run {exprun.point_name(POINT, SEED)}")


def run_ros(sim: exprun.Run, ros: Path) -> None:
    """``fednpg run --record`` with the simulator run's config file, unless already complete."""
    if exprun.is_complete(dataclasses.replace(sim, path=ros, entry=ros)) and (ros / "traffic" / "metadata.yaml").is_file():
        print(f"ROS run {ros} is complete: kept")
        return
    if ros.exists():
        shutil.rmtree(ros)  # stopped partway: the launcher, like the simulator, starts from round 1
    cmd = [sys.executable, "-m", "fednpg.cli", "run", "--config", str(exprun.config_file(sim.path)), "--record",
           "--out", str(ros)]
    print("$ " + " ".join(cmd), flush=True)
    if subprocess.call(cmd) != 0:
        raise RuntimeError(f"fednpg run failed (logs in {ros}/logs)")


def audit(traffic: Path) -> tuple[dict[int, dict[str, float]], str]:
    """Per round: mean payload and wire bytes per agent, and theory, from ``fednpg audit --json``."""
    proc = subprocess.run([sys.executable, "-m", "fednpg.cli", "audit", str(traffic), "--json"],
                          capture_output=True, text=True)
    if proc.returncode != 0:
        return {}, (proc.stderr.strip().splitlines() or [f"exit {proc.returncode}"])[-1]
    (log,) = json.loads(proc.stdout)["logs"]
    per_round = {}
    for r in log["rounds"]:
        agents = list(r["agents"].values())
        if agents:
            per_round[r["round"]] = {"payload": float(np.mean([a["payload_bytes"] for a in agents])),
                                     "wire": float(np.mean([a["wire_bytes"] for a in agents])),
                                     "theory": float(r["theory_payload_bytes_per_agent"])}
    return per_round, ""


def final_theta(run: Path) -> np.ndarray:
    latest = checkpoint.latest(run / "checkpoints")
    if latest is None:
        raise RuntimeError(f"{run} has no checkpoint")
    return checkpoint.load(latest)[0].theta


def _value(x: float) -> float | None:
    """A metrics cell for JSON: None where no episode ended (NaN)."""
    return None if math.isnan(x) else float(x)


def compare(sim: Path, ros: Path) -> dict[str, Any]:
    """Per-round rewards and uplink of both runs and the audit, and whether they agree."""
    ms, mr = read_metrics(sim), read_metrics(ros)
    uplink, audit_error = audit(ros / "traffic")
    rows = []
    for i, k in enumerate(ms["round"].astype(int)):
        a = uplink.get(int(k), {})
        rows.append({"round": int(k), "sim_return": _value(ms["mean_return"][i]),
                     "ros_return": _value(mr["mean_return"][i]) if i < len(mr["round"]) else None,
                     "sim_uplink_bytes_per_agent": float(ms["uplink_bytes_per_agent"][i]),
                     "audited_payload_bytes_per_agent": a.get("payload"),
                     "audited_wire_bytes_per_agent": a.get("wire"), "theory_bytes_per_agent": a.get("theory")})
    return {
        "sim": str(sim), "ros": str(ros), "rounds": rows,
        "returns_identical": len(ms["round"]) == len(mr["round"])
        and all(r["sim_return"] == r["ros_return"] for r in rows),
        "final_theta_identical": bool(np.array_equal(final_theta(sim), final_theta(ros))),
        "audit_error": audit_error,
        "audit_matches_sim": not audit_error and all(
            r["audited_payload_bytes_per_agent"] == r["sim_uplink_bytes_per_agent"] for r in rows),
        "wall_time_s": {"sim": float(ms["wall_time_s"][-1]), "ros": float(mr["wall_time_s"][-1])},
    }


def plot(report: dict[str, Any], out: Path) -> Path:
    rounds = [r["round"] for r in report["rounds"]]
    fig, ax = plt.subplots(figsize=(6.4, 4.2))
    for key, style, label in (("sim_return", "-", "simulator (fednpg simulate)"),
                              ("ros_return", "o", "ROS 2 (fednpg run --record)")):
        ax.plot(rounds, [math.nan if r[key] is None else r[key] for r in report["rounds"]], style, ms=3, label=label)
    ax.set(xlabel="iteration", ylabel="mean episode return", title="Swimmer-v4, N = 4, FedNPG-ADMM, seed 0")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    out.mkdir(parents=True, exist_ok=True)
    fig.savefig(out / "rewards_sim_vs_ros.png", dpi=120)
    plt.close(fig)
    return out / "rewards_sim_vs_ros.png"


def _num(x: float | None, fmt: str) -> str:
    return "-" if x is None else format(x, fmt)


def verdicts(rep: dict[str, Any]) -> list[str]:
    def yes(ok: bool) -> str:
        return "yes" if ok else "**no**"
    audited = yes(rep["audit_matches_sim"]) if not rep["audit_error"] else f"**audit failed**: {rep['audit_error']}"
    return [f"- reward curves identical: {yes(rep['returns_identical'])}",
            f"- final theta bit-identical: {yes(rep['final_theta_identical'])}",
            f"- audited uplink payload per agent = simulator's accounting: {audited}",
            f"- wall time: simulator {rep['wall_time_s']['sim']:.0f} s, ROS {rep['wall_time_s']['ros']:.0f} s"]


def report_md(rep: dict[str, Any], plot_path: str) -> str:
    lines = ["# ROS spot check: Swimmer-v4, N = 4, FedNPG-ADMM, seed 0", "",
             f"Simulator run `{rep['sim']}`, ROS run `{rep['ros']}`.", "", *verdicts(rep), "",
             f"![rewards]({plot_path})", "",
             "| round | sim return | ROS return | sim uplink B/agent | audited payload B/agent "
             "| audited wire B/agent | theory B/agent |", "|---|---|---|---|---|---|---|"]
    bytes_keys = ("sim_uplink_bytes_per_agent", "audited_payload_bytes_per_agent", "audited_wire_bytes_per_agent",
                  "theory_bytes_per_agent")
    for r in rep["rounds"]:
        cells = [str(r["round"]), _num(r["sim_return"], ".4f"), _num(r["ros_return"], ".4f")]
        lines.append("| " + " | ".join(cells + [_num(r[k], ",.0f") for k in bytes_keys]) + " |")
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    p = exprun.OneLineParser(prog="ros_spot_check.py", description=__doc__.splitlines()[0])
    p.add_argument("--budget", default="cpu", choices=exprun.BUDGETS)
    p.add_argument("--out", default="runs/experiments", help="root of the run directories (as run.py's)")
    exprun.add_override_options(p)
    args = p.parse_args(argv)
    try:
        sim = spot_run(args.budget, exprun.overrides_of(args), Path(args.out))
        if not exprun.is_complete(sim) and exprun.execute([sim], 1, sim.path.parents[1], lambda _: None):
            raise RuntimeError(f"the simulator run failed, see {exprun.log_file(sim.path)}")
        here = sim.path.parents[1] / "ros_spot_check"
        run_ros(sim, here / "ros")
        rep = compare(sim.path, here / "ros")
    except ConfigError as err:
        print(f"ros_spot_check.py: error: {err}", file=sys.stderr)
        return 2
    except RuntimeError as err:
        print(f"ros_spot_check.py: {err}", file=sys.stderr)
        return 1
    png = plot(rep, here / "plots")
    (here / "spot_check.json").write_text(json.dumps(rep, indent=1, allow_nan=False))
    (here / "spot_check.md").write_text(report_md(rep, str(png.relative_to(here))))
    print("\n".join(verdicts(rep)) + f"\nwrote {here / 'spot_check.md'}")
    ok = rep["returns_identical"] and rep["final_theta_identical"] and rep["audit_matches_sim"]
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
