"""Runs that survive a stop: agent state files, resume points, SIGKILL, worker processes.

Resumed or parallel, a run must give the metrics and theta sequence of the plain serial
run bit for bit; every comparison is against such a run made in the same test.
"""
from __future__ import annotations

import csv
import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import yaml

from fednpg.cli import main
from fednpg.config import from_dict, versions
from fednpg.runs import run_dir_lock, version_drift
from fednpg.simulate import build, latest_resume_point, point_round, run_round, simulate
from fednpg_agent_node import state_io
from fednpg_agent_node.state_io import StateError
from fednpg_server_node import checkpoint
from fednpg_server_node.run_log import server_lock
from fednpg_server_node.server import FedServer

SMALL = {"env": "Swimmer-v4", "agents": 2, "steps": 300, "hidden": [16, 16], "keep_checkpoints": 0}


def rows(run: Path) -> list[dict]:
    with open(run / "metrics.csv") as f:
        return [{k: v for k, v in r.items() if k != "wall_time_s"} for r in csv.DictReader(f)]


def thetas(run: Path, rounds: int) -> list[np.ndarray]:
    return [checkpoint.load(checkpoint.path_for(run / "checkpoints", k))[0].theta for k in range(1, rounds + 1)]


def same_run(a: Path, b: Path, rounds: int) -> None:
    assert rows(a) == rows(b) and len(rows(a)) == rounds
    assert all(np.array_equal(x, y) for x, y in zip(thetas(a, rounds), thetas(b, rounds), strict=True))


@pytest.mark.parametrize("algo,step,env", [("admm", "paper", "Swimmer-v4"), ("fedppo", "linesearch", "Swimmer-v4"),
                                           ("fednpg-cg", "linesearch", "Hopper-v4")])
def test_an_agent_restored_from_its_file_continues_bit_for_bit(tmp_path, algo, step, env):
    """Three rounds, save every agent, three more; fresh agents restored from the files (and
    a server from its state) take the same three, and fresh agents that are not restored do not."""
    cfg = from_dict({**SMALL, "env": env, "algo": algo, "step": step, "iterations": 6, "obs_norm": True})
    pool, server = build(cfg)
    for _ in range(3):
        run_round(pool, server)
    files = {a.id: state_io.save(tmp_path / f"agent_{a.id}.npz", a.state()) for a in pool.agents}
    st = checkpoint.load(checkpoint.save(tmp_path / "server.npz", server.state, {}))[0]
    st2 = checkpoint.load(tmp_path / "server.npz")[0]
    ref = [run_round(pool, server) for _ in range(3)]
    for restore, state in ((True, st), (False, st2)):
        pool2, _ = build(cfg)
        if restore:
            pool2.restore({i: state_io.load(f) for i, f in files.items()})
        server2 = FedServer(cfg.server, pool2.ids, state)
        got = [run_round(pool2, server2) for _ in range(3)]
        same = all(np.array_equal(r.theta, g.theta) and (r.kl == g.kl or np.isnan(r.kl)) for r, g in zip(ref, got))
        assert same == restore


def _legacy_save(path: Path, state: dict) -> Path:
    """An agent state as written before 644cd9a (JSON member ``__json__``) and d46aeab (no ``heard``)."""
    arrays, meta = {}, {}
    state_io._flatten({k: v for k, v in state.items() if k != "heard"}, "", arrays, meta)
    np.savez(path, **arrays, __json__=np.frombuffer(json.dumps(meta).encode(), dtype=np.uint8))
    return path


def test_a_state_file_of_an_older_version_still_resumes_bit_for_bit(tmp_path):
    """Resume points written by older versions (the horizon runs of docs/RESULTS.md among them)
    continue under this one as they would have under theirs."""
    cfg = from_dict({**SMALL, "iterations": 4, "obs_norm": True})
    pool, server = build(cfg)
    for _ in range(2):
        run_round(pool, server)
    files = {a.id: _legacy_save(tmp_path / f"agent_{a.id}.npz", a.state()) for a in pool.agents}
    state = checkpoint.load(checkpoint.save(tmp_path / "server.npz", server.state, {}))[0]
    ref = [run_round(pool, server) for _ in range(2)]
    pool2, _ = build(cfg)
    pool2.restore({i: state_io.load(f) for i, f in files.items()})
    server2 = FedServer(cfg.server, pool2.ids, state)
    got = [run_round(pool2, server2) for _ in range(2)]
    assert all(np.array_equal(r.theta, g.theta) and r.kl == g.kl for r, g in zip(ref, got, strict=True))


def test_an_older_state_of_an_agent_left_out_of_its_last_round_keeps_the_broadcast_it_took(tmp_path):
    """Under agent selection an agent left out of round k took round k's global (its dual step)
    without a local step: its round is older than the broadcast it took. A state file from
    before 'heard' existed must still refuse a replay of that global, which would take the dual
    step twice: ADMM's own state says which global it took."""
    cfg = from_dict({**SMALL, "agents": 4, "fraction": 0.5, "algo": "admm", "iterations": 6})
    pool, server = build(cfg)
    for _ in range(6):
        res = run_round(pool, server)
        out = [a for a in pool.agents if a.id not in res.participants and a.round >= 0]
        if out:
            break
    assert out, "no agent was left out of a round after its first local step"
    agent = out[0]
    assert agent.round < agent.heard == res.round
    path = _legacy_save(tmp_path / "agent.npz", agent.state())
    pool2, _ = build(cfg)
    fresh = next(a for a in pool2.agents if a.id == agent.id)
    fresh.restore(state_io.load(path))
    assert (fresh.round, fresh.heard) == (agent.round, agent.heard)


def test_a_state_file_of_another_agent_is_refused(tmp_path):
    pool, _ = build(from_dict({**SMALL, "iterations": 1}))
    path = state_io.save(tmp_path / "a.npz", pool.agents[0].state())
    with pytest.raises(StateError, match="this agent is \\[1"):
        pool.agents[1].restore(state_io.load(path))
    (tmp_path / "bad.npz").write_bytes(b"not a state")
    (tmp_path / "cut.npz").write_bytes(path.read_bytes()[:len(path.read_bytes()) // 2])  # a torn copy
    (tmp_path / "empty.npz").write_bytes(b"")
    flipped = bytearray(path.read_bytes())
    flipped[100:116] = bytes(b ^ 0xFF for b in flipped[100:116])  # in the first member's deflate stream: zlib's error
    (tmp_path / "flipped.npz").write_bytes(bytes(flipped))
    for name in ("bad.npz", "cut.npz", "empty.npz", "flipped.npz"):
        with pytest.raises(StateError, match="cannot read agent state"):
            state_io.load(tmp_path / name)


def test_an_agents_ring_sets_aside_the_rounds_of_a_branch_its_server_left(tmp_path):
    """Its server restarted from an older state: the agent's newer saved rounds are another
    branch. Left in place they pruned each new save at once, and a crash restored the
    abandoned branch's state; they are moved to abandoned/."""
    ring = state_io.StateRing(tmp_path, keep=3)
    for rnd in (8, 9, 10):
        ring.save(rnd, {"round": rnd})
    ring.save(5, {"round": 5})
    assert [r for r, _ in ring.before(11)] == [5]
    assert sorted(p.name for p in (tmp_path / "abandoned").iterdir()) == [f"round_0000{r:02d}.npz" for r in (8, 9, 10)]


def test_resume_drops_the_rounds_after_the_point_and_reruns_them(tmp_path):
    """A run stopped after round 5 whose last resume point is round 3 (as after a kill):
    rounds 4 and 5 are run again, and the run then goes on to round 7 as if never stopped."""
    simulate(from_dict({**SMALL, "iterations": 7, "checkpoint_every": 3}), tmp_path / "straight", progress=False)
    cut = tmp_path / "cut"
    simulate(from_dict({**SMALL, "iterations": 5, "checkpoint_every": 3}), cut, progress=False)
    final = latest_resume_point(cut)
    assert final.name == "round_000005"
    shutil.rmtree(final)  # the kill came before round 5's point was written
    with open(cut / "metrics.csv") as f:
        assert len(f.readlines()) == 1 + 5
    assert main(["simulate", "--resume", "--out", str(cut), "--iterations", "7", "--workers", "1", "--quiet"]) == 0
    same_run(tmp_path / "straight", cut, 7)
    assert "iterations: 7" in (cut / "config.yaml").read_text()
    assert main(["simulate", "--resume", "--out", str(cut), "--quiet"]) == 0  # finished: nothing left
    assert len(rows(cut)) == 7
    launches = yaml.safe_load((cut / "config.yaml").read_text())["launches"]
    assert launches == [{"round": 0, "workers": 1}, {"round": 3, "workers": 1}]  # the finished run's resume: none


def test_a_damaged_launch_record_is_a_one_line_error_and_an_empty_one_a_fresh_list(tmp_path, capsys):
    run = tmp_path / "r"
    simulate(from_dict({**SMALL, "iterations": 2, "checkpoint_every": 1}), run, progress=False)
    doc = yaml.safe_load((run / "config.yaml").read_text())
    (run / "config.yaml").write_text(yaml.safe_dump({**doc, "launches": "two"}))
    assert main(["simulate", "--resume", "--out", str(run), "--iterations", "3", "--quiet"]) == 2
    assert "launches must be a list of {round, workers}, got str" in capsys.readouterr().err
    (run / "config.yaml").write_text(yaml.safe_dump({**doc, "launches": None}))
    assert main(["simulate", "--resume", "--out", str(run), "--iterations", "3", "--workers", "1", "--quiet"]) == 0
    assert yaml.safe_load((run / "config.yaml").read_text())["launches"] == [{"round": 2, "workers": 1}]


def test_sigkill_at_any_moment_then_resume_gives_the_uninterrupted_run(tmp_path):
    args = ["--agents", "2", "--steps", "300", "--hidden", "16,16", "--iterations", "24", "--set", "keep_checkpoints=0",
            "--set", "checkpoint_every=4", "--workers", "2", "--quiet"]
    assert main(["simulate", *args, "--out", str(tmp_path / "straight")]) == 0
    run = tmp_path / "killed"
    proc = subprocess.Popen([sys.executable, "-m", "fednpg.cli", "simulate", *args, "--out", str(run)],
                            start_new_session=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline and proc.poll() is None:
        if (run / "metrics.csv").exists() and len((run / "metrics.csv").read_text().splitlines()) >= 1 + 6:
            break
        time.sleep(0.02)
    assert proc.poll() is None, "the run ended before it could be killed"
    os.killpg(proc.pid, signal.SIGKILL)  # the workers too
    proc.wait()
    point = point_round(latest_resume_point(run))  # 4 unless the test was slow to kill: any will do
    assert point % 4 == 0 and 4 <= point < 24, point
    assert main(["simulate", "--resume", "--out", str(run), "--workers", "1", "--quiet"]) == 0
    same_run(tmp_path / "straight", run, 24)
    launches = yaml.safe_load((run / "config.yaml").read_text())["launches"]
    assert launches == [{"round": 0, "workers": 2}, {"round": point, "workers": 1}]  # what run.py's rates price


@pytest.mark.parametrize("algo,fraction", [("admm", 0.67), ("fednpg-cg", 1.0), ("fedppo", 1.0)])
def test_worker_processes_give_the_serial_run(tmp_path, algo, fraction):
    cfg = from_dict({**SMALL, "agents": 3, "iterations": 4, "algo": algo, "fraction": fraction, "cg_iters": 4})
    simulate(cfg, tmp_path / "serial", progress=False, workers=1)
    simulate(cfg, tmp_path / "parallel", progress=False, workers=2)
    same_run(tmp_path / "serial", tmp_path / "parallel", 4)


@pytest.mark.parametrize("argv,message", [
    (["--resume", "--env", "Hopper-v4"], "only --iterations may be given, not --env"),
    (["--resume"], "is not a run directory"),
    (["--workers", "0"], "workers must be 'auto' or a positive integer"),
])
def test_resume_and_workers_errors_are_one_line(tmp_path, capsys, argv, message):
    assert main(["simulate", *argv, "--out", str(tmp_path / "r"), "--quiet"]) == 2
    err = capsys.readouterr().err.strip()
    assert message in err and len(err.splitlines()) == 1


def test_an_agent_answers_a_repeated_broadcast_once_and_refuses_an_old_one():
    """The server re-sending this round's global (after a probe, or after its own restart) gets
    the cached reply, not a second local step and dual update; a replayed older global is
    refused."""
    from msgs_adapter.envelope import EnvelopeError
    pool, server = build(from_dict({**SMALL, "iterations": 3}))
    agent = pool.agents[0]
    first = server.open_round()
    run_round(pool, server)
    second = server.open_round()
    reply = agent.handle(second)
    lam = agent.strategy.admm.lam.copy()
    assert agent.handle(second) is reply and np.array_equal(agent.strategy.admm.lam, lam)
    with pytest.raises(EnvelopeError, match="old or replayed"):
        agent.handle(first)
    assert np.array_equal(agent.strategy.admm.lam, lam) and agent.heard == 2


def test_a_resume_under_other_package_versions_says_it_is_no_longer_bit_for_bit(tmp_path, capsys):
    run = tmp_path / "run"
    simulate(from_dict({**SMALL, "iterations": 2, "checkpoint_every": 2}), run, progress=False)
    assert version_drift(run) == []
    doc = yaml.safe_load((run / "config.yaml").read_text())
    doc["versions"]["mujoco"] = "0.0.1"
    (run / "config.yaml").write_text(yaml.safe_dump(doc, sort_keys=False))
    assert version_drift(run) == [f"mujoco 0.0.1 -> {versions()['mujoco']}"]
    assert main(["simulate", "--resume", "--out", str(run), "--iterations", "3", "--quiet"]) == 0
    assert "mujoco 0.0.1 -> " in capsys.readouterr().err


def test_a_run_directory_in_use_is_refused_in_one_line(tmp_path, capsys):
    """Two simulators or launchers in one directory (a runner started twice) would interleave two
    runs' metrics and resume points: the second is refused, the directory left as it was."""
    run = tmp_path / "run"
    with run_dir_lock(run):
        for command in ("simulate", "run"):  # the ROS launcher holds it too, for its server node
            assert main([command, "--out", str(run), "--iterations", "2", "--steps", "64", "--quiet"]) == 2
            err = capsys.readouterr().err
            assert err.count("\n") == 1 and f"{run} is in use by another fednpg process" in err
    assert sorted(p.name for p in run.iterdir()) == [".lock"]
    assert main(["simulate", "--out", str(run), "--iterations", "2", "--steps", "64", "--quiet"]) == 0  # freed
    config = (run / "config.yaml").read_text()
    with run_dir_lock(run):  # a resume that would extend it changes nothing either
        assert main(["simulate", "--resume", "--out", str(run), "--iterations", "3", "--quiet"]) == 2
    assert (run / "config.yaml").read_text() == config
    with server_lock(run):  # a server node started by hand in it: the simulator is its server too
        assert main(["simulate", "--resume", "--out", str(run), "--iterations", "3", "--quiet"]) == 2
        assert f"{run} has another server writing its metrics and checkpoints" in capsys.readouterr().err
    assert (run / "config.yaml").read_text() == config


def test_a_lock_file_planted_as_a_symlink_is_refused_and_its_target_kept(tmp_path, capsys):
    """The lock is opened without following links or truncating: a link to another file
    neither empties it nor takes the run."""
    run, target = tmp_path / "run", tmp_path / "precious.txt"
    run.mkdir()
    target.write_text("keep me")
    (run / ".lock").symlink_to(target)
    assert main(["simulate", "--out", str(run), "--iterations", "2", "--steps", "64", "--quiet"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and f"cannot open the lock file {run / '.lock'}" in err, err
    assert target.read_text() == "keep me"
