"""Real nodes in separate processes over Fast DDS, on private domain ids."""
from __future__ import annotations

import os
import secrets
import signal
import subprocess
import sys
import threading
import time

import numpy as np
import pytest

from rosutil import assert_same_run, fresh_domain, metrics_rows, our_processes, wait_for  # noqa: I001  (skips without rclpy)

from fednpg import cli
from fednpg.config import from_dict
from fednpg.launch import Federation, LaunchOptions, node_params, prepare, ros_env, run
from fednpg.runs import run_dir_lock
from fednpg.shm import SHM, ShmLedger, fd_targets, held_locks, locked_by, shm_in_use
from fednpg.simulate import simulate
from fednpg_server_node import checkpoint
from msgs_adapter.checks import ConfigError

SWIMMER_3 = {"env": "Swimmer-v4", "agents": 3, "iterations": 3, "steps": 600, "seed": 4, "keep_checkpoints": 0}


def server_exit(fed: Federation, server_p: dict, agents_p: list[dict], kill_agent_1: bool,
                timeout: float = 120) -> int:
    """Start the nodes; with ``kill_agent_1``, SIGKILL agent 1 once round 1 is in; the server's
    exit code. Every process is stopped whatever happens."""
    try:
        fed.start_nodes(server_p, agents_p)
        if kill_agent_1:
            wait_for(lambda: len(metrics_rows(fed.out)) >= 1, 120, "round 1")
            os.killpg(fed.procs["agent_1"].pid, signal.SIGKILL)
        return fed.procs["server"].wait(timeout=timeout)
    finally:
        fed.stop()
        fed.clean_shm()


@pytest.mark.parametrize("overrides", [{}, {"agents": 4, "fraction": 0.5, "iterations": 4, "obs_norm": False}],
                         ids=["all-agents", "agent-selection+raw-observations"])
def test_ros_run_is_bit_identical_to_simulator(tmp_path, overrides):
    """Same seed and config: the ROS federation's theta after every round == the simulator's.

    Bit-identical, not merely close: both drive the same core objects with the same
    random streams, with one torch and one BLAS thread, and the wire carries float64
    bytes unchanged. Under agent selection the left-out agents' dual updates (driven by
    the broadcasts they hear) must also agree, or y would differ from round 3 on; with
    observation normalisation, so must the merged moments every policy normalises with.
    """
    cfg = from_dict({**SWIMMER_3, **overrides})
    assert run(cfg, tmp_path / "ros", LaunchOptions(round_timeout_s=120, domain_id=fresh_domain(),
                                                    namespaces=True), progress=False) == 0
    simulate(cfg, tmp_path / "sim", progress=False)
    assert_same_run(tmp_path / "ros", tmp_path / "sim", cfg.iterations)
    assert not our_processes(tmp_path / "ros")
    logs = sorted(p.name for p in (tmp_path / "ros" / "logs").iterdir())
    assert logs == [f"agent_{i}.log" for i in range(cfg.agents)] + ["server.log"]
    assert "/robot_1/fednpg/agent_1/update" in (tmp_path / "ros" / "logs" / "agent_1.log").read_text()


def test_killed_agent_costs_a_deadline_per_round_and_never_a_stall(tmp_path):
    """Rounds go on without a SIGKILLed agent, also after DDS has dropped it from discovery
    (Fast DDS's participant lease is 20 s; the server used to wait for ever from then on)."""
    cfg = from_dict({**SWIMMER_3, "iterations": 10, "steps": 300})
    out = tmp_path / "run"
    prepare(cfg, out)
    opts = LaunchOptions(round_timeout_s=4.0)
    server_p, agents_p = node_params(cfg, out, opts)
    assert server_exit(Federation(out, ros_env(fresh_domain())), server_p, agents_p, kill_agent_1=True) == 0
    rows = metrics_rows(out)
    assert [r["round"] for r in rows] == [str(k) for k in range(1, 11)]
    parts = [r["participants"] for r in rows]
    n = parts.count("3")  # the kill may land after round 2's or, on a loaded machine, round 3's reply
    assert 1 <= n <= 3 and parts == ["3"] * n + ["2"] * (10 - n), parts
    assert float(rows[-1]["wall_time_s"]) > 25  # so DDS had dropped the dead agent by the last rounds
    log = (out / "logs" / "server.log").read_text()
    assert "no answer from agent(s) [1]" in log and "waiting to close round" in log
    assert not our_processes(out)


@pytest.mark.parametrize("when", ["first round", "later round"])
def test_a_fleet_below_its_quorum_ends_the_run_with_the_reason_and_its_checkpoint(tmp_path, when):
    """Quorum 2 of 2: with agent 1 never started, round 1 cannot open; with agent 1 killed after
    round 1, round 2 cannot close. Either way the server stops after quorum_timeout_s with a
    one-line error (status 2), instead of re-broadcasting for ever, and the last round's
    checkpoint is there to resume from."""
    cfg = from_dict({**SWIMMER_3, "agents": 2, "iterations": 50, "steps": 300, "min_agents": 2})
    out = tmp_path / "run"
    prepare(cfg, out)
    # the first round opens as soon as both agents listen; the test with one waits 1 s for the second
    opts = LaunchOptions(round_timeout_s=1.0, start_timeout_s=1.0 if when == "first round" else 120.0)
    server_p, agents_p = node_params(cfg, out, opts)
    later = when == "later round"
    assert server_exit(Federation(out, ros_env(fresh_domain())), {**server_p, "quorum_timeout_s": 3.0},
                       agents_p if later else agents_p[:1], kill_agent_1=later, timeout=60) == 2
    done = len(metrics_rows(out))
    log = (out / "logs" / "server.log").read_text()
    error = [line for line in log.splitlines() if line.startswith("fednpg_server: error:")]
    reason = "round 1 could not open" if when == "first round" else f"round {done + 1} has 1 of 2 answers, quorum 2"
    assert len(error) == 1 and "no quorum for quorum_timeout_s=3 s: " + reason in error[0], log
    assert f"the checkpoint of round {done} is kept" in error[0] and "Traceback" not in log
    assert checkpoint.latest(out / "checkpoints") == checkpoint.path_for(out / "checkpoints", done)
    assert (done == 0) == (when == "first round")


def test_an_agent_back_after_missed_rounds_catches_up_its_dual_steps(tmp_path):
    """kill -9 an agent, let two rounds pass without it, start it again: it continues from its
    saved state, asks the server for the y_i and lambda_i it missed, and answers the same round.
    Then every agent's lambda_i is the server's mirror bit for bit, so sum lambda_i = 0.

    Meanwhile a second server and a second agent 0 started by hand on the same params (same
    run_dir, same state_dir) are refused in one line and change nothing; the SIGKILLed agent
    left no stale lock behind."""
    from fednpg_agent_node import state_io
    cfg = from_dict({**SWIMMER_3, "iterations": 10, "steps": 300})  # rounds enough for its restart (2 s here)
    out = tmp_path / "run"
    prepare(cfg, out)
    server_p, agents_p = node_params(cfg, out, LaunchOptions(round_timeout_s=3.0))
    fed = Federation(out, ros_env(fresh_domain()))
    try:
        fed.start_nodes(server_p, agents_p)
        wait_for(lambda: len(metrics_rows(out)) >= 2, 120, "round 2")
        os.killpg(fed.procs["agent_1"].pid, signal.SIGKILL)
        gone = len(metrics_rows(out))
        fed.start("server_twin", "fednpg_server_node.node", out / "params" / "server.yaml")
        fed.start("agent_0_twin", "fednpg_agent_node.node", out / "params" / "agent_0.yaml")
        wait_for(lambda: len(metrics_rows(out)) >= gone + 2, 120, "two rounds without agent 1")
        fed.start("agent_1", "fednpg_agent_node.node", out / "params" / "agent_1.yaml")
        assert fed.procs["server"].wait(timeout=180) == 0
        wait_for(lambda: not {"server_twin", "agent_0_twin"} & set(fed.alive()), 60, "the twins to exit")
    finally:
        fed.stop()
        fed.clean_shm()
    rows = metrics_rows(out)
    back = [int(r["round"]) for r in rows if r["participants"] == "3" and int(r["round"]) > gone + 2]
    assert back and back[-1] == cfg.iterations, [(r["round"], r["participants"]) for r in rows]
    assert "missed broadcasts since round" in (out / "logs" / "server.log").read_text()
    for twin, line in (("server_twin", f"fednpg_server: error: {out.resolve()} has another server writing its"),
                       ("agent_0_twin", "fednpg_agent: error: agent 0 has another node writing its state to ")):
        log = (out / "logs" / f"{twin}.log").read_text()
        assert fed.procs[twin].returncode == 2 and "Traceback" not in log, log
        assert [row for row in log.splitlines() if "error" in row][-1].startswith(line), log
    final = checkpoint.load(checkpoint.path_for(out / "checkpoints", cfg.iterations))[0]
    lam = {i: state_io.load(sorted((out / "agents" / f"agent_{i}").glob("round_*.npz"))[-1])["strategy"]["admm"]["lam"]
           for i in range(3)}
    assert all(np.array_equal(lam[i], final.lam_agents[i]) for i in range(3))
    assert np.abs(sum(lam.values())).max() < 1e-12 * max(1.0, max(np.abs(v).max() for v in lam.values()))


def test_sigkill_of_the_launcher_leaves_no_node_behind(tmp_path):
    out = tmp_path / "run"
    cmd = [sys.executable, "-m", "fednpg.cli", "run", "--agents", "2", "--iterations", "100000", "--steps", "300",
           "--hidden", "16,16", "--out", str(out), "--domain-id", str(fresh_domain())]
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        wait_for(lambda: len(metrics_rows(out)) >= 1, 120, "round 1")
        pids = [int(line.split()[0]) for line in our_processes(out)]
        lock = str((out / ".lock").resolve())  # every node holds the run, not the launcher only
        assert len(pids) >= 4 and all(lock in fd_targets(p) for p in pids), [(p, fd_targets(p)) for p in pids]
        proc.kill()  # SIGKILL: no handler, no teardown
        proc.wait()
        wait_for(lambda: not our_processes(out), 30, "the nodes to die with their launcher")
        # and they hold it no longer: a process's command line is gone from ps while the kernel
        # still tears down its memory, before it closes its files, so give that a moment
        wait_for(lambda: _free(out), 10, "the run's lock to be free")
    finally:
        for line in our_processes(out):
            os.kill(int(line.split()[0]), signal.SIGKILL)


def _free(out) -> bool:
    try:
        with run_dir_lock(out):
            return True
    except ConfigError:
        return False


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM], ids=["ctrl-c", "sigterm"])
def test_ctrl_c_tears_everything_down(tmp_path, sig):
    """Also when the launcher starts with SIGINT ignored, as a shell's background jobs do."""
    out = tmp_path / "run"
    cmd = [sys.executable, "-m", "fednpg.cli", "run", "--agents", "2", "--iterations", "50", "--steps", "300",
           "--hidden", "16,16", "--out", str(out), "--domain-id", str(fresh_domain())]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_IGN))
    try:
        wait_for(lambda: len(metrics_rows(out)) >= 1, 120, "round 1")
        owned = [locked_by(lock) for line in our_processes(out) for lock in held_locks(int(line.split()[0]))]
        proc.send_signal(sig)
        output = proc.communicate(timeout=60)[0]
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 130, output
    assert "interrupted" in output
    assert not our_processes(out)
    busy = shm_in_use()  # a port number another process has taken over meanwhile is that one's
    left = [files for files in owned if not busy.intersection(files) and any(os.path.exists(SHM + f) for f in files)]
    assert owned and not left, left
    assert checkpoint.latest(out / "checkpoints") is not None


SAVER = """
import os, signal, sys, time
from rclpy.node import Node
from std_msgs.msg import String
from msgs_adapter.node_main import run_node

class Saver(Node):
    def __init__(self):
        super().__init__("saver")
        self.done = False
        self.pub = self.create_publisher(String, "saver", 10)
        self.create_timer(0.05, self.save)

    def save(self):
        os.kill(os.getpid(), signal.SIGINT)
        if sys.argv[1] == "stuck":
            time.sleep(1.5)
            os.kill(os.getpid(), signal.SIGTERM)  # asked again
            time.sleep(30)
        time.sleep(0.5)  # what a checkpoint write would be doing
        self.pub.publish(String(data="reply"))  # and the reply after it: the context is still up
        print("written", flush=True)

sys.exit(run_node(Saver, "saver"))
"""


@pytest.mark.parametrize("start", [signal.default_int_handler, signal.SIG_IGN], ids=["sigint", "sigint-ignored"])
def test_a_node_stopped_while_it_saves_finishes_the_file_first(tmp_path, start):
    """A stop signal in the middle of a callback (a checkpoint write, then a reply) lets it
    end, then stops the node: exit 130, no traceback; also with SIGINT ignored at start, as in
    a shell's background job (before: KeyboardInterrupt mid-write, or exit 0; with rclpy's
    handlers on, the context closed under the callback and its publish failed)."""
    (tmp_path / "saver.py").write_text(SAVER)
    proc = subprocess.run([sys.executable, str(tmp_path / "saver.py"), "save"], env=ros_env(fresh_domain()),
                          timeout=60, capture_output=True, text=True,
                          preexec_fn=lambda: signal.signal(signal.SIGINT, start))
    assert proc.returncode == 130 and proc.stdout == "written\n", (proc.stdout, proc.stderr)
    assert proc.stderr == "", proc.stderr


def test_a_node_asked_twice_stops_inside_a_long_callback(tmp_path):
    """A node stuck in a callback still stops when signalled a second time (exit 130, at once)."""
    (tmp_path / "saver.py").write_text(SAVER)
    start = time.monotonic()
    proc = subprocess.run([sys.executable, str(tmp_path / "saver.py"), "stuck"], env=ros_env(fresh_domain()),
                          timeout=60, capture_output=True, text=True)
    assert proc.returncode == 130 and proc.stdout == "" and "Traceback" not in proc.stderr, (proc.stdout, proc.stderr)
    assert time.monotonic() - start < 20  # not the callback's 30 s


QUITTER = """
import os, signal, sys, time
from rclpy.node import Node
from msgs_adapter.node_main import run_node

class Quitter(Node):
    def __init__(self):
        super().__init__("quitter")
        self.done = True

    def destroy_node(self):
        os.kill(os.getpid(), signal.SIGINT)
        time.sleep(1.2)
        os.kill(os.getpid(), signal.SIGTERM)  # asked again while the node is torn down
        time.sleep(30)
        super().destroy_node()

before = signal.getsignal(signal.SIGINT)  # SIG_IGN in a background job
code = run_node(Quitter, "quitter")
print(code, signal.getsignal(signal.SIGINT) is before, flush=True)
sys.exit(code)
"""


def test_a_node_asked_twice_while_it_tears_down_exits_130_with_its_handlers_back(tmp_path):
    """A stop asked again during destroy_node or rclpy's shutdown ends the node as a stop
    (exit 130, no traceback), and run_node still puts back the signal handlers it replaced."""
    (tmp_path / "quitter.py").write_text(QUITTER)
    proc = subprocess.run([sys.executable, str(tmp_path / "quitter.py")], env=ros_env(fresh_domain()),
                          timeout=60, capture_output=True, text=True)
    assert (proc.returncode, proc.stdout, proc.stderr) == (130, "130 True\n", ""), (proc.stdout, proc.stderr)


def test_teardown_removes_its_own_shm_files_and_nobody_elses(tmp_path, monkeypatch):
    """A SIGKILLed agent leaves its Fast DDS segment behind; the launcher removes it at the
    end, and no file of any other process: not a stale segment and port that nobody uses.
    (Not asserted, as other processes on this machine may change them meanwhile: that those
    two still exist, a launcher of the old kind sweeps every unused file; that the agent's
    ports are gone, the next participant to start may take over a port number.)"""
    foreign = [f"fastrtps_{secrets.token_hex(8)}", f"fastrtps_port{secrets.randbelow(9999) + 90000}"]
    foreign += [f"{name}_el" for name in foreign]
    for name in foreign:
        open(SHM + name, "w").close()
    cleaned: dict[str, set[str]] = {}
    clean, watch, ledgers = ShmLedger.clean, ShmLedger.watch, {}

    def spy(ledger: ShmLedger) -> list[str]:
        removed = clean(ledger)
        cleaned.update(removed=set(removed))
        return removed

    def watch_spy(ledger: ShmLedger, proc: subprocess.Popen) -> None:
        ledgers.setdefault("ledger", ledger)
        watch(ledger, proc)
    monkeypatch.setattr(ShmLedger, "clean", spy)
    monkeypatch.setattr(ShmLedger, "watch", watch_spy)
    out, killed = tmp_path / "run", {}

    def kill_agent_1():
        """Once round 1 is in and the ledger has seen agent 1's lock files: an agent killed
        before the ledger's first look at them is the documented blind spot, not this test's
        subject (it failed so when agent 1 died 0.3 s after it started)."""
        try:
            wait_for(lambda: len(metrics_rows(out)) >= 1, 120, "round 1", step=0.01)
            agent = next(p for p in ledgers["ledger"].procs if "agent_1.yaml" in " ".join(p.args))

            def noted() -> set[str]:
                locks = held_locks(agent.pid)
                return locks if locks and locks <= ledgers["ledger"].locks else set()
            killed["locks"] = wait_for(noted, 10, "the ledger to note agent 1's lock files", step=0.01)
            os.kill(agent.pid, signal.SIGKILL)
        except Exception as e:  # raised again in the test's thread, not lost in this one
            killed["error"] = e
    killer = threading.Thread(target=kill_agent_1)
    killer.start()
    cfg = from_dict({**SWIMMER_3, "agents": 2, "iterations": 5, "steps": 300, "hidden": [16, 16]})
    try:
        assert run(cfg, out, LaunchOptions(round_timeout_s=2, domain_id=fresh_domain()), progress=False) == 0
    finally:
        killer.join()
        for name in foreign:
            if os.path.exists(SHM + name):
                os.unlink(SHM + name)
    if "error" in killed:
        raise killed["error"]
    segment = {name for lock in killed["locks"] if "port" not in lock for name in locked_by(lock)}
    # gone, by our clean() or by a live participant's Fast DDS, which removes some dead ones' files
    # (measured: of the two segments of a killed agent, one each way); the ledger is what knew them
    assert segment and not segment & set(os.listdir(SHM)), segment
    assert not cleaned["removed"] & set(foreign)


def test_bad_parameter_is_one_line_error(tmp_path):
    env = ros_env(fresh_domain())
    res = subprocess.run([sys.executable, "-m", "fednpg_agent_node.node", "--ros-args", "-p", "rho:=-1.0"],
                         env=env, capture_output=True, text=True, timeout=60)
    assert res.returncode == 2 and "rho must be a positive finite number" in res.stderr
    assert "Traceback" not in res.stderr
    res = subprocess.run([sys.executable, "-m", "fednpg_server_node.node", "--ros-args", "-p",
                          f"run_dir:={tmp_path}"], env=env, capture_output=True, text=True, timeout=60)
    assert res.returncode == 2 and "no checkpoint" in res.stderr and "Traceback" not in res.stderr
    for ros_args in (["-p"], ["--bogus"]):  # ROS's own arguments malformed: rclpy.init refuses them
        res = subprocess.run([sys.executable, "-m", "fednpg_server_node.node", "--ros-args", *ros_args], env=env,
                             capture_output=True, text=True, timeout=60)
        assert res.returncode == 2 and "fednpg_server: error: cannot start ROS: " in res.stderr, res.stderr
        assert "Traceback" not in res.stderr


def test_a_killed_federation_resumes_bit_for_bit(tmp_path):
    """The launcher SIGKILLed mid-run (its nodes die with it), then ``fednpg run --resume``:
    the server continues from its newest checkpoint without losing a metrics row, every agent
    from the state it saved after its last reply before that round, and the run ends with the
    uninterrupted simulator's theta sequence and metrics, bit for bit."""
    cfg = from_dict({**SWIMMER_3, "iterations": 30})
    out = tmp_path / "ros"
    args = ["--agents", "3", "--iterations", "30", "--steps", str(cfg.agent.steps), "--hidden",
            ",".join(map(str, cfg.agent.hidden)), "--seed", str(cfg.seed), "--set", "keep_checkpoints=0",
            "--out", str(out), "--domain-id", str(fresh_domain()), "--quiet"]
    proc = subprocess.Popen([sys.executable, "-m", "fednpg.cli", "run", *args], stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL)
    try:
        wait_for(lambda: len(metrics_rows(out)) >= 4, 120, "round 4")
        proc.kill()
        proc.wait()
        wait_for(lambda: not our_processes(out), 30, "the nodes to die with their launcher")
        wait_for(lambda: _free(out), 10, "the run's lock to be free")  # as in the test above: teardown
    finally:
        if proc.poll() is None:
            proc.kill()
    stopped_at = len(metrics_rows(out))
    assert 4 <= stopped_at < 30
    assert cli.main(["run", "--resume", "--out", str(out), "--domain-id", str(fresh_domain()), "--quiet"]) == 0
    simulate(from_dict({**SWIMMER_3, "iterations": 30, "keep_checkpoints": 0}), tmp_path / "sim", progress=False)
    assert_same_run(out, tmp_path / "sim", 30)
    logs = {p.name: p.read_text() for p in (out / "logs").iterdir()}
    assert all("restored its state after round" in logs[f"agent_{i}.log"] for i in range(3))


def test_a_domain_id_out_of_range_is_a_one_line_error(tmp_path, capsys):
    assert cli.main(["run", "--agents", "1", "--iterations", "1", "--domain-id", "300",
                     "--out", str(tmp_path / "r")]) == 2
    err = capsys.readouterr().err.strip()
    assert err == ("fednpg: error: --domain-id must be in 0..232 (DDS derives UDP ports from it; 0-101 is safe on "
                   "Linux), got 300") and not (tmp_path / "r").exists()
