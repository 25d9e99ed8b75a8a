"""What one agent's partition, and its death, cost a real ROS 2 federation (issue #11 item 3).

    python scripts/bench_partition.py --partition-s 40 --agents 3 --round-timeout 5     # as root

Server and agents 0..N-2 in one network namespace, agent N-1 in another joined by a veth
pair (tests/netns.py). First a partition: nftables drops every packet on the far agent's veth
for --partition-s, then the heal. Then a fresh federation whose far agent is SIGKILLed. Prints
the normal round time, what a round cost while the fault lasted, and how long the healed
agent took to take part again. Needs root, iproute2 and nftables.
"""
from __future__ import annotations

import argparse
import math
import os
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests"))

from netfleet import FleetSpec, Outcome, kill_run, partition_run  # noqa: E402
from netns import unavailable  # noqa: E402


def _s(x: float | None) -> str:
    return "n/a" if x is None or math.isnan(x) else f"{x:.2f} s"


def _spread(xs: list[float]) -> str:
    return f"{min(xs):.2f}-{max(xs):.2f} s" if xs else "none"


def report_partition(run: Outcome, partition_s: float) -> None:
    c, lost, back = run.cost, run.dds_lost(), run.dds_back()
    print(f"partition of agent {run.agent} for {partition_s:g} s: server exit {run.code}, "
          f"{len(run.rounds)}/{run.iterations} rounds, {run.dropped} packets dropped, {run.rejected} messages "
          f"refused (stale replies to broadcasts DDS re-sent after the heal)")
    print(f"  normal round: {_s(c.normal_s)} (median before the cut)")
    print(f"  round under way at the cut: {_spread(c.spanning)}")
    print(f"  {len(c.during)} rounds opened and closed within the partition: {_spread(c.during)} each, "
          f"+{_s(c.extra_s)} over normal (median)")
    if lost is None:
        print("  DDS: the far side never lost the server (the partition was shorter than the lease)")
    else:
        print(f"  DDS: the far side lost the server {_s(lost - run.start)} after the cut, saw it again "
              f"{_s(None if back is None else back - run.end)} after the heal")
    place = run.rejoined_in()
    rejoined = ("never" if c.rejoin_round is None else
                f"{_s(c.rejoin_s)} after the heal, in round {c.rejoin_round}; rounds closed from the heal up "
                f"to it: {c.rejoin_rounds} ({', '.join(f'{s:.2f}' for s in c.after_end)} s)"
                + ("" if place is None else f"; rounds opened after DDS found the server again that went "
                                           f"without it: {place - 1}"))
    print(f"  took part again: {rejoined}")


def report_kill(run: Outcome) -> None:
    c = run.cost
    print(f"kill -9 of agent {run.agent}: server exit {run.code}, {len(run.rounds)}/{run.iterations} rounds")
    print(f"  normal round: {_s(c.normal_s)}; round under way at the kill: {_spread(c.spanning)}")
    print(f"  {len(c.during)} rounds after it: {_spread(c.during)} each, +{_s(c.extra_s)} over normal (median)")


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--partition-s", type=float, default=40.0, help="how long the far agent is cut off")
    p.add_argument("--agents", type=int, default=3)
    p.add_argument("--round-timeout", type=float, default=5.0, help="the deadline of each phase of a round")
    p.add_argument("--steps", type=int, default=2048, help="T per agent per round")
    p.add_argument("--hidden", default="16,16")
    p.add_argument("--before", type=int, default=5, help="rounds before the fault")
    p.add_argument("--after", type=int, default=6, help="rounds after the fault (after the heal: at least)")
    a = p.parse_args()
    why = unavailable()
    if why:
        print(f"bench_partition: {why}", file=sys.stderr)
        return 2
    if a.agents < 2 or a.partition_s <= 0 or a.round_timeout <= 0 or a.before < 2 or a.after < 1:
        print("bench_partition: needs --agents >= 2, --partition-s and --round-timeout > 0, --before >= 2, "
              "--after >= 1", file=sys.stderr)
        return 2
    spec = FleetSpec(agents=a.agents, steps=a.steps, hidden=a.hidden, round_timeout_s=a.round_timeout)
    print(f"Swimmer-v4, N={a.agents}, T={a.steps}, hidden {a.hidden}, round_timeout_s={a.round_timeout:g}; "
          f"load average {os.getloadavg()[0]:.1f} at the start", flush=True)
    with tempfile.TemporaryDirectory(prefix="fednpg-partition-") as tmp:
        report_partition(partition_run(Path(tmp) / "partition", spec, a.partition_s, a.before, a.after),
                         a.partition_s)
        report_kill(kill_run(Path(tmp) / "kill", spec, a.before, a.after))
    print(f"load average {os.getloadavg()[0]:.1f} at the end")
    return 0


if __name__ == "__main__":
    sys.exit(main())
