"""One agent behind a network partition (its own network namespace, every packet on its veth
dropped by nftables) for longer than Fast DDS's 20 s participant lease, then healed: the
rounds go on at a deadline each, and the healed agent takes part again (issue #11 item 3).
The figures are those ``scripts/bench_partition.py`` prints (docs/benchmarks.md)."""
from __future__ import annotations

import pytest

from rosutil import our_processes  # noqa: I001  (skips without rclpy)
from netfleet import FleetSpec, partition_run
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
    # (b) back in one of the first two rounds opened once discovery has found the server again
    assert back is not None, f"the far side never saw the server again after the heal: {run.seen}"
    assert run.rejoined_in() in (1, 2), (cost, back - run.end)
