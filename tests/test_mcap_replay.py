"""Replay and audit on synthetic logs: a real FedServer with fake agents, every algorithm,
and tampered copies. Fast; the recorded ROS federation is in test_mcap_ros.py."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from mcaputil import cdr, label_of, rewrite, synthetic_run  # noqa: I001  (skips without rclpy)

from fednpg.audit import audit
from fednpg.config import from_dict
from fednpg.replay import Report, load_server_config, replay, summary
from fednpg.runs import load_verifier
from msgs_adapter.codec import from_cdr
from msgs_adapter.envelope import make
from msgs_adapter.mcap_io import read_log
from msgs_adapter.registration import PROTOCOL

D = 8


def run_replay(log):
    cfg, agents = load_server_config(log, None)
    return replay(log, cfg, agents, verifier=load_verifier(log, None))


def _relabel(env, stats, rows=None):
    """``env`` with other stats (and rows), its label's crc and stats= made to fit them."""
    extra = {k: v for k, v in env.extra.items() if k not in ("stats", "crc")}
    return cdr(make(env.kind, env.algo, env.round, list(env.rows) if rows is None else rows, agent=env.agent,
                    stats=stats, **extra))


def updates(msgs, rnd=None, agent=None):
    """Indices of the agent messages of a round (and agent) in a message list."""
    out = []
    for i, (topic, typ, *_rest, data) in enumerate(msgs):
        meta = label_of(data)
        if "agent" in meta and (rnd is None or int(meta["round"]) == rnd) and \
                (agent is None or int(meta["agent"]) == agent):
            out.append(i)
    return out


@pytest.mark.parametrize("algo", ["admm", "fedppo", "fednpg", "fednpg-cg"])
def test_replay_passes_and_audit_meets_theory(tmp_path, algo):
    log = synthetic_run(tmp_path / algo, algo, rounds=3, d=D)
    report = run_replay(log)
    assert report.passed, summary(report)
    assert report.rounds == 3 and report.max_error == 0.0
    a = audit(log)
    assert a.algo == algo and a.d == D
    for k in (1, 2, 3):
        r = a.rounds[k]
        assert sorted(r.agents) == [0, 1, 2]
        assert all(b.payload == a.theory(r) for b in r.agents.values()), (k, r)
    if algo == "fednpg-cg":
        assert all(a.rounds[k].cg_iterations > 0 for k in (1, 2, 3))


def test_partial_selection_is_replayed_from_the_seed(tmp_path):
    log = synthetic_run(tmp_path / "r", "admm", rounds=4, agents=5, fraction=0.4, d=D)
    report = run_replay(log)
    assert report.passed, summary(report)
    assert report.updates == 4 * 2 * 3  # update, curv, lsgain of 2 agents a round


def test_a_log_from_before_phase_ids_still_replays(tmp_path):
    """Logs recorded before broadcasts carried ph= and replies ans= replay as before; in a new
    log, a reply answering another broadcast than its phase's is named."""
    log = synthetic_run(tmp_path / "r", "admm", rounds=3, d=D)

    def strip(msgs):
        out = []
        for topic, typ, lt, pt, data in msgs:
            env = from_cdr(data)
            extra = {k: v for k, v in env.extra.items() if k not in ("ph", "ans", "crc", "stats")}
            out.append((topic, typ, lt, pt, cdr(make(env.kind, env.algo, env.round, list(env.rows), agent=env.agent,
                                                     stats=env.stats if env.stats.size else None, **extra))))
        return out
    (tmp_path / "old").mkdir()
    report = run_replay(tamper(tmp_path / "old", log, strip))
    assert report.passed and report.max_error == 0.0, summary(report)

    def other(msgs):
        i = next(i for i in updates(msgs, rnd=2, agent=1) if label_of(msgs[i][-1])["kind"] == "curv")
        env = from_cdr(msgs[i][-1])
        msgs[i] = (*msgs[i][:-1], cdr(make("curv", "admm", 2, list(env.rows), agent=1, ans="0" * 16)))
        return msgs
    (tmp_path / "other").mkdir()
    report = run_replay(tamper(tmp_path / "other", log, other))
    assert any(p.what == "injected" and p.agent == 1 and "answers broadcast ans=0000" in p.detail
               for p in report.problems), summary(report)


def test_a_round_a_restarted_server_re_opened_replays_with_the_dead_servers_probe_as_a_note(tmp_path):
    """Round 3's first phase closes with agents 0 and 1, who answer its probe; the server dies and
    a second launch re-opens round 3 from round 2's checkpoint with all three agents, so another
    probe. The log holds both probes: the replay follows the live server's, and the dead one's
    probe and its answers are notes, not injections by honest agents (review finding)."""
    from fednpg.simulate import build
    from fednpg.runs import write_config
    from fednpg_server_node import checkpoint
    from fednpg_server_node.server import FedServer, RoundResult
    from msgs_adapter.mcap_io import BagWriter
    from mcaputil import vec_topic

    cfg = from_dict({"env": "Swimmer-v4", "agents": 3, "iterations": 4, "steps": 256, "hidden": [8, 8], "seed": 1,
                     "keep_checkpoints": 0})
    out = tmp_path / "run"
    out.mkdir()
    write_config(out, cfg)
    pool, server = build(cfg)
    log: list[tuple[str, object]] = []

    def answer(srv, msg, agents):
        log.append(("/fednpg/global", msg))
        for a in agents:
            reply = a.handle(msg)
            if reply is not None:
                log.append((f"/fednpg/agent_{a.id}/update", reply))
                srv.offer(reply)

    def full_round(srv):
        msg = srv.open_round()
        while not isinstance(msg, RoundResult):
            answer(srv, msg, pool.agents)
            msg = srv.close_phase()
    full_round(server), full_round(server)
    ck = checkpoint.save(tmp_path / "round_2.npz", server.state)
    g = server.open_round()
    answer(server, g, pool.agents[:2])
    answer(server, server.close_phase(), pool.agents[:2])  # the probe along y of agents 0 and 1
    pool.agents[2].handle(g)
    server = FedServer(cfg.server, [0, 1, 2], checkpoint.load(ck)[0])
    full_round(server), full_round(server)
    log.append(("/fednpg/global", server.closing()))
    w = BagWriter(out / "traffic")
    for t, (topic, env) in enumerate(log, start=1):
        w.write(vec_topic(topic), cdr(env), t, t)
    w.close()
    report = replay(out / "traffic", *load_server_config(out, out / "config.yaml"))
    assert report.passed and report.max_error == 0.0, summary(report)
    notes = [p.detail for p in report.problems if p.round == 3]
    assert sum("superseded: another launch of the server re-opened the round" in n for n in notes) == 1
    assert sum("curv answers the superseded broadcast" in n for n in notes) == 2, notes


def test_replay_re_decides_the_line_search(tmp_path):
    """The logged replies say every trial step breaks the KL bound, yet the logged server
    stepped: the replayed server keeps theta, so the next broadcast diverges."""
    log = synthetic_run(tmp_path / "r", "admm", rounds=3, d=D)

    def edit(msgs):
        for i in updates(msgs, rnd=2):
            env = from_cdr(msgs[i][-1])
            if env.kind == "lsgain":
                msgs[i] = (*msgs[i][:-1], cdr(make("lsgain", "admm", 2, [env.rows[0], env.rows[1] + 1.0],
                                                   agent=env.agent, ans=env.extra["ans"])))
        return msgs

    report = run_replay(tamper(tmp_path, log, edit))
    assert not report.passed
    first = report.first_divergence()
    assert first.round == 2 and "theta^2" in first.detail, summary(report)


def tamper(tmp_path, log, edit):
    bad = tmp_path / "bad" / "traffic"
    bad.parent.mkdir(exist_ok=True)
    (bad.parent / "config.yaml").write_text((log.parent / "config.yaml").read_text())
    return rewrite(log, bad, edit)


def test_altered_payload_fails_at_that_round(tmp_path):
    log = synthetic_run(tmp_path / "r", "admm", rounds=3, d=D)

    def edit(msgs):
        i = updates(msgs, rnd=2, agent=1)[0]
        env = from_cdr(msgs[i][-1])
        msgs[i] = (*msgs[i][:-1], _relabel(env, env.stats, [env.rows[0] * 1.5, env.rows[1]]))
        return msgs

    report = run_replay(tamper(tmp_path, log, edit))
    assert not report.passed
    first = report.first_divergence()
    assert first.round == 2 and "differs" in first.detail
    assert "round 2: divergence: recorded probe differ" in summary(report)


def test_non_finite_payload_is_named(tmp_path):
    log = synthetic_run(tmp_path / "r", "admm", rounds=3, d=D)

    def edit(msgs):
        i = updates(msgs, rnd=2, agent=1)[0]
        data = bytearray(msgs[i][-1])
        data[-8:] = np.float64(np.nan).tobytes()
        msgs[i] = (*msgs[i][:-1], bytes(data))
        return msgs

    report = run_replay(tamper(tmp_path, log, edit))
    assert not report.passed
    injected = [p for p in report.problems if p.what == "injected"]
    # its update is dropped, so its curv and lsgain answer phases it was never asked to
    assert {(p.round, p.agent) for p in injected} == {(2, 1)} and "non-finite" in injected[0].detail
    assert report.first_divergence().agent == 1


def test_deleted_update_is_named(tmp_path):
    log = synthetic_run(tmp_path / "r", "admm", rounds=3, d=D)
    report = run_replay(tamper(tmp_path, log, lambda m: [x for i, x in enumerate(m)
                                                         if i not in updates(m, rnd=2, agent=0)]))
    assert not report.passed
    first = report.first_divergence()
    assert (first.round, first.agent) == (2, 0) and "missing update of agent 0 in round 2" in first.detail


def test_genuine_dropout_passes_with_a_note(tmp_path):
    log = synthetic_run(tmp_path / "r", "admm", rounds=3, d=D, drop=frozenset({(2, 0)}))
    report = run_replay(log)
    assert report.passed, summary(report)
    assert [(p.round, p.agent, p.what) for p in report.problems] == [(2, 0, "missing")]


@pytest.mark.parametrize("where", ["after", "before"])
def test_injected_duplicate_is_named(tmp_path, where):
    """A second, different update of agent 2 in round 2, logged after or before the real one."""
    log = synthetic_run(tmp_path / "r", "admm", rounds=3, d=D)

    def edit(msgs):
        i = updates(msgs, rnd=2, agent=2)[0]
        real = from_cdr(msgs[i][-1])
        fake = _relabel(real, real.stats, [np.ones(D), np.ones(D)])
        msgs.insert(i + (where == "after"), (*msgs[i][:-1], fake))
        return msgs

    report = run_replay(tamper(tmp_path, log, edit))
    assert not report.passed
    dup = [p for p in report.problems if p.what == "duplicate"]
    assert [(p.round, p.agent) for p in dup] == [(2, 2)]
    if where == "before":  # the fake one was taken: the next broadcast no longer fits
        assert (report.first_divergence().round, report.first_divergence().agent) == (2, 2)


def test_update_from_unselected_agent_is_injected(tmp_path):
    log = synthetic_run(tmp_path / "r", "admm", rounds=2, agents=4, fraction=0.5, d=D)
    selected = {int(a) for a in from_cdr(next(d for t, *_r, d in _messages(log) if t == "/fednpg/global")
                                         ).extra["agents"].split(",")}
    outsider = min(set(range(4)) - selected)

    def edit(msgs):
        msgs.insert(updates(msgs, rnd=1)[0], ("/rogue/fednpg/agent_x/update", msgs[0][1], 5, 5,
                                             cdr(make("update", "admm", 1, [np.ones(D), np.ones(D)], agent=outsider))))
        return msgs

    report = run_replay(tamper(tmp_path, log, edit))
    assert not report.passed
    assert [(p.round, p.agent, p.what) for p in report.problems if p.fatal] == [(1, outsider, "injected")]
    assert "not selected" in str(report.problems[0])


def test_identical_resend_passes(tmp_path):
    log = synthetic_run(tmp_path / "r", "admm", rounds=2, d=D)

    def edit(msgs):
        i = updates(msgs, rnd=1, agent=1)[0]
        msgs.insert(i + 1, msgs[i])
        return msgs

    report = run_replay(tamper(tmp_path, log, edit))
    assert report.passed, summary(report)
    assert any(p.what == "note" and "resend" in p.detail for p in report.problems)


def test_wrong_config_diverges(tmp_path):
    """A replay with another delta must fail: the check is not vacuous."""
    log = synthetic_run(tmp_path / "r", "admm", rounds=2, d=D)
    cfg, agents = load_server_config(log, None)
    cfg.delta *= 2
    assert not replay(log, cfg, agents).passed


def _messages(log):
    return [(r.topic, r.type, r.log_time, r.publish_time, r.data) for r in read_log(log)]


def test_a_log_that_starts_after_round_1_passes_under_selection(tmp_path):
    """y is unknown until every agent has been heard: neither the globals nor the probes
    (which carry y) can be checked before; afterwards they must fit."""
    log = synthetic_run(tmp_path / "r", "admm", rounds=8, agents=3, fraction=0.67, d=D)
    late = tamper(tmp_path, log, lambda m: [x for x in m if int(label_of(x[-1])["round"]) > 2])
    report = run_replay(late)
    assert report.passed, summary(report)
    assert report.rounds >= 5


def test_a_curvature_reply_after_the_trial_is_a_note_not_a_divergence(tmp_path):
    """A curv the server rejected as late (it had sent its trial) is logged too; the trial's
    agents= says it was not used."""
    log = synthetic_run(tmp_path / "r", "admm", rounds=3, d=D)

    def edit(msgs):
        i = next(i for i in updates(msgs, rnd=2, agent=0) if from_cdr(msgs[i][-1]).kind == "curv")
        j = next(j for j, x in enumerate(msgs) if from_cdr(x[-1]).kind == "trial" and label_of(x[-1])["round"] == "2")
        late = msgs[i]
        trial = from_cdr(msgs[j][-1])
        # the server went on without agent 0's curvature: its trial names only 1 and 2
        rows = [np.mean([from_cdr(msgs[k][-1]).rows[0, 0] for k in updates(msgs, rnd=2)
                         if from_cdr(msgs[k][-1]).kind == "curv" and k != i])]
        steps = np.sqrt(2 * 0.01 / rows[0]) * 0.8 ** np.arange(10)
        msgs[j] = (*msgs[j][:-1], cdr(make("trial", "admm", 2, steps, agents="1,2", ph=trial.extra["ph"])))
        assert trial.extra["agents"] == "0,1,2"
        out = [x for k, x in enumerate(msgs) if k != i]
        return out[:j] + [late] + out[j:]  # logged after the trial

    report = run_replay(tamper(tmp_path, log, edit))
    notes = [p for p in report.problems if p.what == "note"]
    assert any(p.agent == 0 and "trial of round 2 does not name it" in p.detail for p in notes), summary(report)
    assert not [p for p in report.problems if p.what in ("divergence", "injected") and p.round == 2 and
                "trial" in p.detail], summary(report)


def test_observation_moments_are_replayed_and_audited(tmp_path):
    log = synthetic_run(tmp_path / "r", "admm", rounds=3, d=D, obs_norm=True)
    report = run_replay(log)
    assert report.passed and report.max_error == 0.0, summary(report)
    a = audit(log)
    assert all(a.rounds[k].stats == 7 for k in (1, 2, 3))  # 1 + 2 x obs_dim 3
    assert all(b.payload == a.theory(a.rounds[k]) for k in (1, 2, 3) for b in a.rounds[k].agents.values())


@pytest.mark.parametrize("who", ["agent", "server"])
def test_altered_moments_diverge_at_the_next_global(tmp_path, who):
    """An agent's moments re-signed with a fresh crc, or a server that broadcast other
    moments than the merge: the round-3 global's moments no longer fit the recompute."""
    log = synthetic_run(tmp_path / "r", "admm", rounds=3, d=D, obs_norm=True)

    def edit(msgs):
        if who == "agent":
            i = next(i for i in updates(msgs, rnd=2, agent=1) if label_of(msgs[i][-1])["kind"] == "update")
        else:
            i = next(i for i, m in enumerate(msgs) if label_of(m[-1]).get("kind") == "global"
                     and label_of(m[-1])["round"] == "3")
        env = from_cdr(msgs[i][-1])
        stats = env.stats.copy()
        stats[1] += 0.5  # the first mean
        msgs[i] = (*msgs[i][:-1], _relabel(env, stats))
        return msgs

    report = run_replay(tamper(tmp_path, log, edit))
    first = report.first_divergence()
    assert not report.passed and first.round == 2 and "theta^2" in first.detail, summary(report)


def _slip_in(tmp_path, log, signer) -> tuple[Path, Report]:
    """Agent 0's round-2 update scaled by 1e6, signed by ``signer``, logged just before the
    real one, then replayed with the run's keys."""
    def edit(msgs):
        i = next(i for i in updates(msgs, rnd=2, agent=0) if label_of(msgs[i][-1])["kind"] == "update")
        env = from_cdr(msgs[i][-1])
        slipped = signer.sign(make("update", "admm", 2, [env.rows[0] * 1e6, env.rows[1]], agent=0, eps=1,
                                   ret="1.0", steps=10))
        msgs.insert(i, (msgs[i][0], msgs[i][1], msgs[i][2] - 1, msgs[i][3] - 1, cdr(slipped)))
        return msgs

    bad = tamper(tmp_path, log, edit)
    (bad.parent / "keys").symlink_to(log.parent / "keys")
    report = run_replay(bad)
    assert not report.passed and report.first_divergence() is None, summary(report)  # it never entered y
    return bad, report


def test_a_signed_log_replays_and_a_forgery_is_named_with_its_real_signer(tmp_path):
    """Agent 2 (authenticated, but compromised) sends a scaled y_i in agent 0's name in round 2.
    The nodes drop it; replay and audit verify every signature, name agent 2, and the
    broadcasts still fit: the forgery never entered y."""
    from msgs_adapter.signing import Signer
    log = synthetic_run(tmp_path / "r", "admm", rounds=3, d=D, signed=True)
    report = run_replay(log)
    assert report.passed and report.max_error == 0.0, summary(report)
    a = audit(log, load_verifier(log, None))
    assert set(a.signatures) == {"verified"} and a.signatures["verified"] == 1 + 3 * (1 + 3 * 3 + 2)
    bad, report = _slip_in(tmp_path, log, Signer.load(tmp_path / "r" / "keys", "agent_2"))
    injected = [p for p in report.problems if p.what == "injected"]
    assert len(injected) == 1 and injected[0].round == 2 and injected[0].agent == 0
    assert "forged: kind=update round=2 claims to be from agent_0, signed by agent_2" in injected[0].detail
    forged_audit = audit(bad, load_verifier(bad, None))
    assert forged_audit.signatures["forged"] == 1 and "signed by agent_2" in forged_audit.forgeries[0]


def test_a_message_replayed_from_another_run_with_the_same_keys_is_named(tmp_path):
    """The fleet kept its keys: agent 0's update of an earlier run, validly signed, slipped into
    round 2. Replay names it injected, as of the other run, and the broadcasts still fit."""
    from msgs_adapter.signing import Signer
    log = synthetic_run(tmp_path / "r", "admm", rounds=3, d=D, signed=True, run_id="aaaa")
    assert run_replay(log).passed
    _, report = _slip_in(tmp_path, log, Signer.load(tmp_path / "r" / "keys", "agent_0", "bbbb"))
    (injected,) = [p for p in report.problems if p.what == "injected"]
    assert injected.round == 2 and "other run: kind=update round=2 from agent_0 is validly signed but of run bbbb" \
        in injected.detail


def test_an_unsigned_log_of_a_keyed_fleet_fails(tmp_path):
    log = synthetic_run(tmp_path / "r", "admm", rounds=2, d=D)
    from msgs_adapter.signing import init_keys
    init_keys(tmp_path / "r" / "keys", [0, 1, 2])
    report = run_replay(log)
    assert not report.passed and all(p.detail.startswith("unsigned") for p in report.problems if p.fatal)


def test_a_first_reply_logged_after_the_deadline_is_a_note_not_a_divergence(tmp_path):
    """Agent 1's round-2 update reached the recorder after the server had closed the round
    without it (as under packet loss): the next global's used= says so, and replay passes."""
    log = synthetic_run(tmp_path / "r", "admm", rounds=3, d=D, drop=frozenset({(2, 1)}))

    def edit(msgs):
        j = next(j for j, x in enumerate(msgs) if label_of(x[-1]).get("kind") == "global"
                 and label_of(x[-1])["round"] == "3")
        template = from_cdr(msgs[updates(msgs, rnd=3, agent=1)[0]][-1])
        late = make("update", "admm", 2, list(template.rows), agent=1, eps=1, ret="1.0", steps=10,
                    stats=template.stats)
        return msgs[:j] + [(msgs[j - 1][0].replace("agent_0", "agent_1"), *msgs[j - 1][1:-1], cdr(late))] + msgs[j:]

    report = run_replay(tamper(tmp_path, log, edit))
    assert report.passed, summary(report)
    assert any(p.agent == 1 and p.round == 2 and "does not name it in used=" in p.detail for p in report.problems)


def _logged_late(msgs: list[tuple], rnd: int, agent: int, after_round: int) -> list[tuple]:
    """``agent``'s reply of ``rnd`` moved to just after the global of ``after_round``, as the
    recorder got it under packet loss while the server had it in time; the log times are made
    a second apart (a round takes about 9 s here)."""
    i = updates(msgs, rnd=rnd, agent=agent)[0]
    moved = msgs.pop(i)
    j = next(j for j, x in enumerate(msgs) if label_of(x[-1]).get("kind") == "global"
             and label_of(x[-1])["round"] == str(after_round))
    msgs = msgs[:j + 1] + [moved] + msgs[j + 1:]
    return [(topic, typ, n * 10**9, n * 10**9 - 10, data) for n, (topic, typ, _lt, _pt, data) in enumerate(msgs, 1)]


def test_a_reply_the_recorder_logged_rounds_late_is_still_replayed_within_the_window(tmp_path):
    """Under 10% loss the recorder's copy of a reply the server used came up to 8.9 s late,
    rounds after (issue #11): within LATE_S of log time it still counts; past it, it is named."""
    log = synthetic_run(tmp_path / "r", "admm", rounds=6, d=D)
    late = tamper(tmp_path, log, lambda m: _logged_late(m, 2, 1, after_round=4))
    cfg, agents = load_server_config(late, None)
    report = replay(late, cfg, agents)
    assert report.passed and report.rounds == 6, summary(report)
    assert not [p for p in report.problems if p.what != "note" or "late" in p.detail], summary(report)
    short = replay(late, cfg, agents, late_s=5.0)  # the same log with a window shorter than the delay
    assert not short.passed and (short.first_divergence().round, short.first_divergence().agent) == (2, 1), \
        summary(short)


@pytest.mark.parametrize("protocol", [{"protocol": PROTOCOL}, {}], ids=["now", "recorded before protocol"])
def test_a_first_launchs_done_replayed_into_an_extended_runs_log_is_a_note(tmp_path, protocol):
    """The run's own server key signed a done=1 in an earlier launch of the same run; replayed
    into the extended run's bag it names that launch's registrations (reg=), not those in this
    log, so replay leaves it out as the agents did. Once failed as 'round 3 was not replayed';
    so did a log whose registrations predate their protocol field (red-team review)."""
    import json

    from rclpy.serialization import serialize_message
    from std_msgs.msg import String

    from msgs_adapter.signing import Signer
    log = synthetic_run(tmp_path / "r", "admm", rounds=4, d=D, signed=True, run_id="run1")
    keys = tmp_path / "r" / "keys"
    server = Signer.load(keys, "server", "run1")
    now = {a: f"{a:016x}" for a in range(3)}
    ack = ",".join(f"{a}:{n}" for a, n in now.items())

    def named(data: bytes, reg: str) -> bytes:
        env = from_cdr(data)
        return cdr(server.sign(env.with_labels(reg=reg)))

    def edit(msgs):
        regs = [("/fednpg/register", "std_msgs/msg/String", msgs[0][2] - 10, msgs[0][3] - 10, serialize_message(
            String(data=json.dumps(Signer.load(keys, f"agent_{a}", "run1").sign_fields(
                {"agent": a, "d": D, "update_topic": f"/robot_{a}/fednpg/agent_{a}/update", "nonce": n,
                 **protocol})))))
                for a, n in now.items()]
        msgs = [(*m[:-1], named(m[-1], ack)) if "agent" not in label_of(m[-1]) else m for m in msgs]
        i = next(i for i, m in enumerate(msgs) if label_of(m[-1]).get("kind") == "global"
                 and label_of(m[-1])["round"] == "3")
        old = from_cdr(msgs[i][-1])
        old_done = cdr(server.sign(old.with_labels(done="1", reg="0:" + "e" * 16 + ",1:" + "f" * 16)))
        return regs + msgs[:i] + [(*msgs[i][:2], msgs[i][2] - 1, msgs[i][3] - 1, old_done)] + msgs[i:]

    bad = tmp_path / "bad"
    bad.mkdir()
    (bad / "config.yaml").write_text((log.parent / "config.yaml").read_text())
    (bad / "keys").symlink_to(keys)
    report = run_replay(rewrite(log, bad / "traffic", edit))
    assert report.passed and report.rounds == 4, summary(report)
    assert [p.round for p in report.problems if "names no registration in this log" in p.detail] == [3]
