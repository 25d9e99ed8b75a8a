"""What one agent's partition, its death, or packet loss on its link cost a real ROS 2 federation (issue #11).

    python scripts/bench_partition.py --partition-s 40 --agents 3 --round-timeout 5     # as root
    python scripts/bench_partition.py --loss 10 --rounds 100 --steps 512                # the loss soak instead

Server and agents 0..N-2 in one network namespace, agent N-1 in another joined by a veth
pair (tests/netns.py). First a partition: nftables drops every packet on the far agent's veth
for --partition-s, then the heal. Then a fresh federation whose far agent is SIGKILLed. Prints
the normal round time, what a round cost while the fault lasted, and how long the healed
agent took to take part again. With --loss P instead: a recorded federation whose far agent's
veth drops a random P% of its packets, in and out, for --rounds rounds after --before, then
``fednpg replay`` of the bag: the round times, the rounds without that agent, the replay's
verdict and its notes. Needs root, iproute2 and nftables.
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

from netfleet import FleetSpec, Outcome, kill_run, loss_run, partition_run, spread  # noqa: E402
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


def report_loss(run: Outcome, percent: int) -> None:
    c, lacking = run.cost, run.lacking()
    median, p95, top = spread(c.during)
    print(f"{percent}% packet loss on agent {run.agent}'s veth: server exit {run.code}, {len(run.rounds)}/"
          f"{run.iterations} rounds, {run.dropped} packets dropped, {run.rejected} messages refused (late replies)")
    print(f"  normal round: {_s(c.normal_s)} (median before the loss); the {len(c.during)} rounds opened under it: "
          f"median {median:.2f} s, p95 {p95:.2f} s, max {top:.2f} s")
    print(f"  rounds without agent {run.agent}: {len(lacking)} of {len(c.during)} ({', '.join(map(str, lacking))})")
    print(f"  fednpg replay: exit {run.replay_code}, {run.replay.strip().splitlines()[-1]}")
    for line, n in run.replay_notes().most_common():
        print(f"    {n} x {line}")


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--partition-s", type=float, default=40.0, help="how long the far agent is cut off")
    p.add_argument("--agents", type=int, default=3)
    p.add_argument("--round-timeout", type=float, default=5.0, help="the deadline of each phase of a round")
    p.add_argument("--steps", type=int, default=2048, help="T per agent per round")
    p.add_argument("--hidden", default="16,16")
    p.add_argument("--before", type=int, default=5, help="rounds before the fault")
    p.add_argument("--after", type=int, default=6, help="rounds after the fault (after the heal: at least)")
    p.add_argument("--loss", type=int, default=0, help="instead: this percentage of the far agent's packets dropped")
    p.add_argument("--rounds", type=int, default=100, help="with --loss: rounds under the loss")
    p.add_argument("--out", help="keep the run directories (logs, bag) in this new directory (default: none kept)")
    a = p.parse_args()
    why = unavailable()
    if why:
        print(f"bench_partition: {why}", file=sys.stderr)
        return 2
    if (a.agents < 2 or a.partition_s <= 0 or a.round_timeout <= 0 or a.before < 2 or a.after < 1
            or not 0 <= a.loss < 100 or a.rounds < 2):
        print("bench_partition: needs --agents >= 2, --partition-s and --round-timeout > 0, --before >= 2, "
              "--after >= 1, --loss in 0..99, --rounds >= 2", file=sys.stderr)
        return 2
    spec = FleetSpec(agents=a.agents, steps=a.steps, hidden=a.hidden, round_timeout_s=a.round_timeout)
    print(f"Swimmer-v4, N={a.agents}, T={a.steps}, hidden {a.hidden}, round_timeout_s={a.round_timeout:g}; "
          f"load average {os.getloadavg()[0]:.1f} at the start", flush=True)
    with tempfile.TemporaryDirectory(prefix="fednpg-partition-") as tmp:
        runs = Path(a.out or tmp)
        if a.loss:
            report_loss(loss_run(runs / "loss", spec, a.loss, a.before, a.rounds), a.loss)
        else:
            report_partition(partition_run(runs / "partition", spec, a.partition_s, a.before, a.after),
                             a.partition_s)
            report_kill(kill_run(runs / "kill", spec, a.before, a.after))
    print(f"load average {os.getloadavg()[0]:.1f} at the end")
    return 0


if __name__ == "__main__":
    sys.exit(main())
