"""Scale of a real ROS 2 federation on this machine: N agent processes, a few rounds.

    python scripts/bench_ros_scale.py --agents 32 --rounds 5 --steps 64

Reports whether every round completed with all N agents, the round time, and the memory
(RSS) of each agent process, sampled while the federation runs.
"""
from __future__ import annotations

import argparse
import statistics
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests"))

from rosutil import fresh_domain, metrics_rows  # noqa: E402

from fednpg.config import from_dict  # noqa: E402
from fednpg.launch import Federation, LaunchOptions, node_params, prepare, ros_env  # noqa: E402


def rss_mb(pid: int) -> float:
    try:
        with open(f"/proc/{pid}/status") as f:
            for line in f:
                if line.startswith("VmRSS:"):
                    return int(line.split()[1]) / 1024
    except OSError:
        pass
    return 0.0


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--agents", type=int, default=32)
    p.add_argument("--rounds", type=int, default=5)
    p.add_argument("--steps", type=int, default=64)
    p.add_argument("--env", default="Swimmer-v4")
    a = p.parse_args()
    cfg = from_dict({"env": a.env, "agents": a.agents, "iterations": a.rounds, "steps": a.steps})
    with tempfile.TemporaryDirectory(prefix="fednpg-scale-") as tmp:
        out = Path(tmp) / "run"
        prepare(cfg, out)
        server_p, agents_p = node_params(cfg, out, LaunchOptions(round_timeout_s=600, start_timeout_s=900))
        fed = Federation(out, ros_env(fresh_domain()))
        peak: dict[str, float] = {}
        t0 = time.monotonic()
        try:
            fed.start_nodes(server_p, agents_p)
            shown = 0
            while fed.procs["server"].poll() is None and time.monotonic() - t0 < 1800:
                for name, proc in fed.procs.items():
                    peak[name] = max(peak.get(name, 0.0), rss_mb(proc.pid))
                rows = metrics_rows(out)
                for r in rows[shown:]:
                    print(f"round {r['round']}: {r['participants']} participants, t={r['wall_time_s']} s", flush=True)
                shown = len(rows)
                time.sleep(0.5)
        finally:
            fed.stop()
            fed.clean_shm()
        rows = metrics_rows(out)
    agents = [v for k, v in peak.items() if k.startswith("agent_")]
    walls = [float(r["wall_time_s"]) for r in rows]
    rounds = [b - a for a, b in zip(walls, walls[1:])]
    complete = len(rows) == a.rounds and all(int(r["participants"]) == a.agents for r in rows)
    print(f"N={a.agents} agents, T={a.steps}: {len(rows)}/{a.rounds} rounds, all agents every round: {complete}; "
          f"start-up to round 1 {walls[0] if walls else float('nan'):.0f} s, round time median "
          f"{statistics.median(rounds) if rounds else float('nan'):.2f} s; agent RSS peak median "
          f"{statistics.median(agents):.0f} MB (max {max(agents):.0f}), server {peak.get('server', 0):.0f} MB")


if __name__ == "__main__":
    main()
