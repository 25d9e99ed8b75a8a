"""Phase ids: every phase broadcast carries ``ph=`` and every reply names it (``ans=``). A
server killed mid-round re-opens the round from its checkpoint, possibly with another quorum
and so another probe under the same round and kind; without phase ids an agent answered the
new probe from its cache (the old curvature, then the old direction's KLs) and the server took
a recorded reply to the dead server's probe (red-team pass, nineteenth session)."""
from __future__ import annotations


import numpy as np
import pytest

from fednpg.config import from_dict
from fednpg.simulate import build, run_round
from fednpg_server_node import checkpoint
from fednpg_server_node.server import FedServer
from msgs_adapter.envelope import EnvelopeError, make, phase_id

SMALL = {"env": "Swimmer-v4", "agents": 3, "iterations": 8, "steps": 256, "hidden": [8, 8], "seed": 1,
         "keep_checkpoints": 0}


@pytest.fixture
def restarted(tmp_path):
    """Round 3 of a first launch closes its first phase with agents 0 and 1 (agent 2 late) and
    agents 0 and 1 answer its probe; the server dies; a second launch re-opens round 3 from
    round 2's checkpoint, all three answer, and it probes along another y."""
    cfg = from_dict(SMALL)
    pool, server = build(cfg)
    for _ in range(2):
        run_round(pool, server)
    ck = checkpoint.save(tmp_path / "round_000002.npz", server.state)
    agents = pool.agents
    g = server.open_round()
    for a in agents[:2]:
        assert server.offer(a.handle(g)) is None
    probe_a = server.close_phase()
    old = [a.handle(probe_a) for a in agents[:2]]
    agents[2].handle(g)  # its late update
    again = FedServer(cfg.server, [0, 1, 2], checkpoint.load(ck)[0])
    g2 = again.open_round()
    assert g2.extra["ph"] == g.extra["ph"]  # the same global: the cached updates answer it
    for a in agents:
        assert again.offer(a.handle(g2)) is None
    probe_b = again.close_phase()
    assert probe_b.kind == "probe" and not np.array_equal(probe_a.rows, probe_b.rows)
    return agents, again, probe_a, probe_b, old


def test_a_restarted_servers_probe_is_measured_along_its_own_y(restarted):
    agents, server, _, probe_b, old = restarted
    assert server.offer(old[1]).startswith("stale: agent 1 round 3 kind=curv answers broadcast")  # a replay
    curv = [a.handle(probe_b) for a in agents]
    assert curv[0] is not old[0]
    assert curv[0].rows[0, 0] == agents[0].problem.curvature(probe_b.rows[0])
    assert all(server.offer(c) is None for c in curv)
    trial = server.close_phase()
    gains, kls = agents[0].problem.line(probe_b.rows[0], trial.rows[0])
    reply = agents[0].handle(trial)
    assert np.array_equal(reply.rows[1], kls) and np.array_equal(reply.rows[0], gains)
    assert reply.extra["ans"] == trial.extra["ph"] and server.offer(reply) is None


def test_a_trial_not_along_the_probe_an_agent_measured_is_refused(restarted):
    agents, _, probe_a, probe_b, _ = restarted
    agents[0].handle(probe_b)
    steps = make("trial", "admm", 3, np.array([0.1, 0.05]), agents="0,1,2")
    along_a = steps.with_labels(ph=phase_id(steps, probe_a.extra["ph"]))
    with pytest.raises(EnvelopeError, match="not along the probe this agent measured"):
        agents[0].handle(along_a)


def test_a_reply_naming_no_broadcast_is_refused():
    server = FedServer.fresh(from_dict({"agents": 2, "obs_norm": False}).server, [0, 1], np.zeros(4))
    server.open_round()
    reply = make("update", "admm", 1, [np.ones(4), np.ones(4)], agent=0, eps=1, steps=10)
    assert server.offer(reply).startswith("malformed: agent 0 round 1 kind=update names no broadcast it answers")
    assert server.state.rejected["malformed"] == 1
