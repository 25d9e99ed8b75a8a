"""One agent in its own network namespace, its veth filtered by nftables (issue #11):

- a partition (every packet dropped) longer than Fast DDS's 20 s participant lease, then
  healed: the rounds go on at a deadline each, and the healed agent takes part again;
- a soak of 100 rounds with 10% of its packets dropped at random, recorded: the server
  finishes every round, metrics rows 1..N, and ``fednpg replay`` of the bag passes (the
  recorder's copies of that agent's messages come seconds late: replay waits for them).

The figures are those ``scripts/bench_partition.py`` prints (docs/benchmarks.md)."""
from __future__ import annotations

from pathlib import Path

import pytest

from rosutil import metrics_rows, our_processes  # noqa: I001  (skips without rclpy)
from netfleet import FleetSpec, Outcome, loss_run, partition_run, spread
from netns import unavailable

pytestmark = [pytest.mark.ros, pytest.mark.slow,
              pytest.mark.skipif(unavailable() is not None, reason=unavailable() or "")]

PARTITION_S = 40.0   # > the 20 s lease: each side drops the other from discovery
TIMEOUT_S = 5.0      # round_timeout_s, the deadline of each phase of a round
BEFORE = 3           # rounds with every agent before the cut
SLACK_S = 1.0        # scheduling on a loaded 2-core machine


def test_a_partitioned_agent_costs_a_deadline_per_round_and_rejoins_after_the_heal(tmp_path):
    out = tmp_path / "fleet"
    run = partition_run(out, FleetSpec(agents=3, steps=2048, hidden="16,16", round_timeout_s=TIMEOUT_S),
                        PARTITION_S, BEFORE, after=6)
    log = (out / "logs" / "server.log").read_text()
    assert run.code == 0, log[-2000:]                                        # (c) it finishes: no stall
    assert [r.k for r in run.rounds] == list(range(1, run.iterations + 1))
    assert not our_processes(out)
    cost, far = run.cost, run.agent
    assert all(far in r.used for r in run.rounds[:BEFORE])
    # (a) the cut is real: the far agent answers nothing, and DDS loses it once the lease runs out
    back = run.dds_back()
    assert run.dropped > 0 and run.dds_lost() is not None, run.seen
    cut_off = [r for r in run.rounds if run.start <= r.opened < run.end]
    assert all(far not in r.used for r in cut_off)
    # ... and costs each round one deadline, no more: the rounds go on through it
    assert len(cut_off) >= PARTITION_S // (TIMEOUT_S + cost.normal_s + SLACK_S)
    assert all(r.took_s <= TIMEOUT_S + cost.normal_s + SLACK_S for r in cut_off), [r.took_s for r in cut_off]
    # the round under way at the cut: a deadline in each phase the agent had been asked in (update, curvature)
    assert all(s <= 2 * TIMEOUT_S + cost.normal_s + SLACK_S for s in cost.spanning), cost.spanning
    # (b) back within the first two rounds to close after the heal: the server re-sends the open
    # phase's broadcast when the agent's node matches again, so it may join before the probe
    # (a node of its own) has seen the server again
    assert back is not None, f"the far side never saw the server again after the heal: {run.seen}"
    assert cost.rejoin_rounds is not None and cost.rejoin_rounds <= 2, (cost, back - run.end)


LOSS_PERCENT = 10
LOSS_ROUNDS = 100
PHASES = 3             # update, curvature, gains: a deadline each at most


@pytest.fixture(scope="module")
def lossy(tmp_path_factory) -> tuple[Path, Outcome]:
    """One soak for the tests below: N = 3, T = 512, 3 rounds clean, then 100 under the loss."""
    out = tmp_path_factory.mktemp("loss") / "fleet"
    spec = FleetSpec(agents=3, steps=512, hidden="16,16", round_timeout_s=TIMEOUT_S)
    return out, loss_run(out, spec, LOSS_PERCENT, BEFORE, LOSS_ROUNDS)


def test_an_agent_behind_packet_loss_costs_some_rounds_but_every_round_closes(lossy):
    out, run = lossy
    log = (out / "logs" / "server.log").read_text()
    assert run.code == 0, log[-2000:]
    assert [int(r["round"]) for r in metrics_rows(out)] == list(range(1, run.iterations + 1))
    assert not our_processes(out)
    during, lacking = run.cost.during, run.lacking()
    median, p95, top = spread(during)
    print(f"\n{LOSS_PERCENT}% loss on agent {run.agent}: {run.dropped} packets dropped; rounds under it: median "
          f"{median:.2f} s, p95 {p95:.2f} s, max {top:.2f} s; {len(lacking)} of {len(during)} without it {lacking}; "
          f"{run.rejected} replies refused as late")
    assert run.dropped > 0 and len(during) >= LOSS_ROUNDS - 1
    assert top <= PHASES * TIMEOUT_S + run.cost.normal_s + SLACK_S  # a deadline per phase at most: no stall
    assert len(lacking) < len(during) / 4  # reliable delivery repairs most losses within the deadline


def test_the_lossy_run_replays_from_its_recording(lossy):
    """Fast DDS repairs a lost datagram at the writer's next heartbeat (3 s by default), so the
    recorder's copies came up to 8.9 s late, rounds after the server used them: replay once
    called them missing and failed. It now waits ``LATE_S`` of log time past a round's end."""
    run = lossy[1]
    print(f"\nfednpg replay: exit {run.replay_code}; " + "; ".join(f"{n} x {line}" for line, n in
                                                                run.replay_notes().most_common()))
    assert run.replay_code == 0, run.replay[-3000:]
