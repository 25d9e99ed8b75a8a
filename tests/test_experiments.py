"""The experiment configs (scripts/experiments/) cannot silently rot.

Every file expands, in both budgets, into settings the simulator accepts; the paper budget is
the paper's; the cpu budget fits the stated two hours by the very estimator run.py prints; and
the smallest experiment runs end to end through run.py, resumes, and restarts a broken run.
"""
from __future__ import annotations

import importlib.util
import json
import math
import os
import signal
import subprocess
import sys
import time
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
import yaml

from fednpg.config import RunConfig, from_dict
from fednpg.runs import run_dir_lock, write_config
from fednpg_agent_node.config import PAPER_TASKS

SCRIPTS = Path(__file__).resolve().parents[1] / "scripts" / "experiments"
# one seed: startup dominates; a resume point every round, so a broken run resumes
SMOKE = ["--iterations-override", "2", "--set", "steps=64", "--set", "checkpoint_every=1", "--seeds", "0"]
# "About two hours" on 2 cores, two runs at a time. The estimate is 2:22 since Hopper's and
# Humanoid's costs were re-measured on the cpu runs themselves (docs/results_cpu_wave1.md, "The cpu
# budget"): the budget those runs used overshoots two hours, and this bound says by how much
# at most, so a further change of cost or budget shows.
CPU_WALL_LIMIT_S = 2.5 * 3600


def _load(script: str):
    spec = importlib.util.spec_from_file_location(f"experiments_{Path(script).stem}", SCRIPTS / script)
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module  # dataclasses look their module up
    spec.loader.exec_module(module)
    return module


xr = _load("run.py")
EXPERIMENTS = xr.load_experiments()


def test_every_experiment_of_the_issue_has_a_file():
    assert {"table2_swimmer", "table2_hopper", "fig3_swimmer", "fig3_humanoid", "selection_swimmer"} <= \
        {e.name for e in EXPERIMENTS}


@pytest.mark.parametrize("exp", EXPERIMENTS, ids=lambda e: e.name)
@pytest.mark.parametrize("budget", xr.BUDGETS)
def test_expands_into_valid_run_configs(exp, budget):
    runs = xr.expand(exp, budget, {})
    assert len(runs) == len(exp.points_for(budget)) * len(exp.budgets[budget]["seeds"])
    assert len({name for name, _, _ in runs}) == len(runs)
    assert all(isinstance(cfg, RunConfig) for _, _, cfg in runs)


@pytest.mark.parametrize("exp", EXPERIMENTS, ids=lambda e: e.name)
def test_paper_budget_is_the_papers_and_cpu_cuts_are_stated(exp):
    for _, _, cfg in xr.expand(exp, "paper", {}):
        task = PAPER_TASKS[cfg.env.split("-")[0]]
        assert cfg.iterations == task["iterations"]
        assert (cfg.agent.steps, cfg.agent.hidden, cfg.agent.rho) == (task["steps"], task["hidden"], task["rho"])
        assert cfg.server.delta == 0.01
    assert exp.budgets["paper"]["seeds"] == list(range(10))
    cpu = exp.budgets["cpu"]
    assert f"{cpu['iterations']} iterations" in exp.description
    assert "seed" in exp.description
    horizon = xr.expand(exp, "horizon", {})
    assert "horizon budget" in exp.description and horizon
    cut = {cfg.iterations for _, _, cfg in horizon} != {PAPER_TASKS[exp.base["env"].split("-")[0]]["iterations"]}
    assert not cut or "horizon budget cuts:" in exp.description  # the paper's horizon, or the cut said


def test_paper_values_each_match_exactly_one_config():
    for exp in EXPERIMENTS:
        configs = [cfg for _, _, cfg in xr.expand(exp, "cpu", {}) if cfg.seed == 0]
        for value in exp.paper.get("values", []):
            matches = [c for c in configs if xr.paper_value(exp, c) == {"mean": value["mean"], "std": value["std"]}]
            assert len(matches) == 1, (exp.name, value)


def test_shared_configuration_runs_once():
    runs = xr.plan(EXPERIMENTS, "cpu", {}, Path("out"))
    by_name = {(e, r.name): r for e, rs in runs.items() for r in rs}
    owner = by_name[("fig3_swimmer", "algo=admm_seed=0")]
    assert not owner.shared
    for key in (("table2_swimmer", "agents=8_algo=admm_seed=0"), ("selection_swimmer", "fraction=1.0_seed=0")):
        assert by_name[key].path == owner.path and by_name[key].shared


def test_cpu_budget_fits_two_hours_and_dry_run_prints_the_estimate(tmp_path, capsys):
    runs = xr.plan(EXPERIMENTS, "cpu", {}, tmp_path)
    costs = [xr.estimate_s(r.cfg) for r in xr.unique_runs(runs, list(runs))]
    wall = xr.makespan_s(costs, 2)
    assert 3600 < wall <= CPU_WALL_LIMIT_S
    assert xr.main(["all", "--dry-run", "--out", str(tmp_path), "--workers", "1"]) == 0
    out = capsys.readouterr().out
    assert f"total: {len(costs)} runs to run, est. {xr.clock(sum(costs))} single-core, {xr.clock(wall)} wall" in out
    # one run at a time: alone on one worker it is the sum; on two, a run's agents split over both
    # (N = 1 runs cannot), so between half the sum and the sum
    walls = {}
    for w in (1, 2):
        assert xr.main(["all", "--dry-run", "--out", str(tmp_path), "--jobs", "1", "--workers", str(w)]) == 0
        h, m, sec = capsys.readouterr().out.split(" wall at --jobs 1")[0].rsplit(" ", 1)[1].split(":")
        walls[w] = 3600 * int(h) + 60 * int(m) + int(sec)
    assert walls[1] == int(sum(costs)) and sum(costs) / 2 < walls[2] < 0.9 * sum(costs)
    assert not any(tmp_path.iterdir())  # a dry run creates nothing


def test_where_picks_the_runs_of_one_setting_value(tmp_path):
    """Hopper's Tanh runs come after the linear set: --where mean_output=linear runs that set first."""
    runs = xr.plan(EXPERIMENTS, "horizon", {}, tmp_path)
    hopper = [e for e in EXPERIMENTS if e.name == "table2_hopper"]
    every = xr.to_run(hopper, runs, None)
    linear = xr.to_run(hopper, runs, None, [("mean_output", "linear")])
    tanh = xr.to_run(hopper, runs, [0], [("mean_output", "tanh"), ("agents", 8)])
    assert {r.cfg.agent.mean_output for r in linear} == {"linear"} and len(linear) == len(every) - 3
    assert [(r.cfg.agent.mean_output, r.cfg.agents, r.cfg.seed) for r in tanh] == [("tanh", 8, 0)]


def test_time_left_at_measured_rates_bounds_the_groups_with_no_complete_run():
    """Every measured group has run slower than the model: an unmeasured group gets its
    algorithm's measured range on other tasks (every group's if it has none) besides the
    model's own figure."""
    todo = [SimpleNamespace(cfg=SimpleNamespace(env=env, algo=algo))
            for env, algo in (("Swimmer-v4", "admm"), ("Hopper-v4", "admm"), ("Hopper-v4", "fedppo"))]
    rates = {"Swimmer admm": (1.5, 3), "Swimmer fednpg-cg": (2.0, 1)}
    lines = xr.at_measured_rates(todo, [100.0, 1000.0, 1000.0], [1, 1, 1], rates, 0, 2)
    assert lines[0] == ("measured, complete runs' core time against the model: Swimmer admm 1.50x (3 runs), "
                        "Swimmer fednpg-cg 2.00x (1 run)")
    assert lines[1].startswith("  at those rates: 0:35:50 single-core, 0:19:10 wall at --jobs 2; 95% of the estimate")
    assert lines[2] == ("  with those groups at their algorithm's measured range (Hopper admm 1.50x, "
                        "Hopper fedppo 1.50x-2.00x, every group's: none of its own): 0:27:30-0:33:20 wall at --jobs 2")
    # a group's own runs under way widen its range (their rate may still drift)
    lines = xr.at_measured_rates(todo, [100.0, 1000.0, 1000.0], [1, 1, 1], rates, 0, 2, {"Hopper admm": (1.8, 2)})
    assert lines[2] == ("  with those groups at their algorithm's measured range (Hopper admm 1.50x-1.80x, 1.80x so far "
                        "on its 2 runs under way, Hopper fedppo 1.50x-2.00x, every group's: none of its own): "
                        "0:27:30-0:33:20 wall at --jobs 2")
    assert len(xr.at_measured_rates(todo[:1], [100.0], [1], rates, 0, 2)) == 2  # all measured: no range
    assert xr.at_measured_rates(todo, [100.0, 1000.0, 1000.0], [1, 1, 1], {}, 0, 2) == []


def _timed_run(tmp_path: Path, launches: object, agents: int = 2, rounds: int = 6) -> Path:
    """A run directory whose every round took 10 s of wall time, with ``launches`` as config.yaml's
    record (None: none, as before launches were recorded)."""
    run = tmp_path / "timed"
    write_config(run, from_dict({"env": "Swimmer-v4", "agents": agents, "iterations": rounds}))
    if launches is not None:
        doc = yaml.safe_load((run / "config.yaml").read_text())
        (run / "config.yaml").write_text(yaml.safe_dump({**doc, "launches": launches}))
    (run / "metrics.csv").write_text("round,wall_time_s\n" + "".join(f"{r},{10.0 * r}\n" for r in range(1, rounds + 1)))
    return run


@pytest.mark.parametrize("launches,agents,cost", [
    (None, 2, 60.0),  # before launches were recorded: one worker
    ([{"round": 0, "workers": 2}], 2, 120.0),
    ([{"round": 0, "workers": 4}], 2, 120.0),  # at most one worker per agent is busy
    ([{"round": 0, "workers": 1}, {"round": 3, "workers": 2}], 2, 90.0),
    ([{"round": 3, "workers": 2}], 2, 90.0),  # an old run resumed under the record: its first rounds on one
    # killed after round 5 of a launch from round 4, resumed from round 2: rounds 3-6 were the last launch's
    ([{"round": 0, "workers": 1}, {"round": 4, "workers": 2}, {"round": 2, "workers": 1}], 2, 60.0),
    ("two", 2, None), ([{"round": 0}], 2, None), ([{"round": 0, "workers": 0}], 2, None),
    ([{"round": 0, "workers": True}], 2, None), ([{"round": 0, "workers": 2.9}], 2, None),
    ([{"round": "0", "workers": 2}], 2, None),
])
def test_core_time_prices_each_round_by_the_workers_of_the_launch_that_ran_it(tmp_path, launches, agents, cost):
    assert xr.core_time(_timed_run(tmp_path, launches, agents)) == cost


def test_core_time_of_a_run_with_a_missing_round_is_unknown(tmp_path):
    run = _timed_run(tmp_path, None)
    rows = (run / "metrics.csv").read_text().splitlines()
    (run / "metrics.csv").write_text("\n".join(rows[:3] + rows[4:]) + "\n")
    assert xr.core_time(run) is None


def _smallest() -> str:
    """The experiment cheapest to smoke-run, by the same estimator, among those with several
    cpu seeds (the test runs seed 0 only and checks that the others are left to run)."""
    runs = xr.plan(EXPERIMENTS, "cpu", {"iterations": 2, "steps": 64}, Path("out"))
    several = [e for e in runs if len({r.cfg.seed for r in runs[e]}) > 1]
    return min(several, key=lambda e: sum(xr.estimate_s(r.cfg) for r in runs[e]))


def test_smallest_experiment_runs_resumes_and_restarts_a_broken_run(tmp_path, capsys):
    name = _smallest()
    argv = [name, "--out", str(tmp_path), *SMOKE]
    assert xr.main(argv) == 0
    root = tmp_path / "cpu-checkpoint_every1-iterations2-steps64"
    summary = json.loads((root / name / "summary.json").read_text())
    assert summary["runs_complete"] == len(summary["configs"]) > 0
    assert summary["runs_planned"] > summary["runs_complete"]  # the other seeds are still to run
    assert all(c["iterations"] == [2] and c["seeds"] == [0] for c in summary["configs"])
    assert "| config | final reward |" in (root / name / "summary.md").read_text()
    assert (root / name / "plots" / "rewards.png").stat().st_size > 1000
    metrics = sorted(root.glob(f"{name}/*/metrics.csv"))
    assert len(metrics) == len(summary["configs"])
    for m in metrics:  # each complete run's final policy, as plain torch: what a clone of results/ can run
        assert (m.parent / "export" / "round_000002" / "policy.ts").is_file()
    stamps = [m.stat().st_mtime_ns for m in metrics]
    capsys.readouterr()

    assert xr.main(argv) == 0  # resume: nothing to do
    assert "total: 0 runs to run" in capsys.readouterr().out
    assert [m.stat().st_mtime_ns for m in metrics] == stamps

    broken = metrics[0]  # a run killed in round 2, mid-line: it resumes from round 1's point
    whole = broken.read_text()
    broken.write_text("\n".join(whole.split("\n")[:2]) + "\n2,0.5,12")
    args = xr.parser().parse_args(argv)
    runs = xr.unique_runs(xr.plan(EXPERIMENTS, "cpu", xr.overrides_of(args), tmp_path), [name])
    half = next(r for r in runs if r.path == broken.parent)  # the cost left is the half not yet run
    assert xr.left_s(half) == pytest.approx(xr.STARTUP_S + (xr.estimate_s(half.cfg) - xr.STARTUP_S) / 2)
    assert all(xr.left_s(r) == xr.estimate_s(r.cfg) for r in runs if r.cfg.seed != 0)  # not started
    damaged, kept = metrics[1], metrics[2]  # a complete run whose wall time is unusable is left out, and said
    good = damaged.read_text()
    rows = good.rstrip("\n").split("\n")
    last = rows[-1].split(",")
    damaged.write_text("\n".join([*rows[:-1], ",".join([last[0], "nan", *last[2:]])]) + "\n")
    measured = next(r for r in runs if r.path.resolve() == kept.parent.resolve())
    # the pricing itself is test_core_time_prices_each_round_...; here, that the plan prints it
    ratio = xr.core_time(kept.parent) / (xr.estimate_s(measured.cfg) - xr.STARTUP_S)
    assert xr.main([*argv, "--dry-run"]) == 0
    out = capsys.readouterr().out
    assert f"against the model: Swimmer admm {ratio:.2f}x (1 run); 1 complete run(s) without a usable " in out
    assert "0% of the estimate is of groups with no complete run" in out
    assert xr.main(["fig3_humanoid", *argv[1:], "--dry-run"]) == 0  # another task's plan: every experiment's rates
    assert f"against the model: Swimmer admm {ratio:.2f}x (1 run)" in capsys.readouterr().out
    rows = good.rstrip("\n").split("\n")  # halfway through its rounds, as the broken run: two runs under way
    damaged.write_text("\n".join(rows[:2]) + "\n")
    halves = [r for r in runs if r.path.resolve() in {damaged.parent.resolve(), broken.parent.resolve()}]
    assert xr.measured_rates(runs, True)[0] == {"Swimmer admm": (sum(xr.core_time(r.path) for r in halves) / sum(
        (xr.estimate_s(r.cfg) - xr.STARTUP_S) / 2 for r in halves), 2)}
    damaged.write_text(good)
    assert xr.main(argv) == 0
    out = capsys.readouterr().out
    assert "total: 1 runs to run" in out and "[  1/1]" in out
    assert xr.rounds_done(broken.parent) == 2
    log = root / name / "logs" / f"{broken.parent.name}.log"
    assert "1 run now" in log.read_text()
    strip = lambda t: [",".join(r.split(",")[:1] + r.split(",")[2:]) for r in t.splitlines()]  # noqa: E731
    assert strip(broken.read_text()) == strip(whole)  # wall time aside, the run it would have been

    config = broken.parent / "config.yaml"  # a directory holding some other run is never deleted
    config.write_text(config.read_text().replace("rho: 0.1", "rho: 0.2"))
    assert xr.main(argv) == 2
    assert "holds a run with other settings" in capsys.readouterr().err


def _alive(pid: int) -> bool:
    """Running, not a zombie (an orphan that has ended waits for a reaper this container may not have)."""
    try:
        return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0] != "Z"
    except OSError:
        return False


def _descendants(pid: int) -> set[int]:
    """Live processes below ``pid`` (from /proc: every process's parent)."""
    parent = {}
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue  # ended meanwhile
        parent[int(stat.parent.name)] = int(fields[1])
    found, frontier = set(), {pid}
    while frontier:
        frontier = {p for p, pp in parent.items() if pp in frontier} - found
        found |= frontier
    return found


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGKILL])
def test_a_killed_runner_leaves_no_run_or_worker_behind(tmp_path, sig):
    """As ``kill`` or a service manager stops it, with SIGINT ignored as a shell's background
    jobs have it: nothing of the set goes on running without its runner (one run in flight, its
    agents in two worker processes), and the run stopped is free to be resumed. SIGTERM: the
    runner stops its runs itself; SIGKILL (or a second signal while it does): the kernel's
    parent-death signal stops them."""
    cmd = [sys.executable, str(SCRIPTS / "run.py"), _smallest(), "--out", str(tmp_path), "--iterations-override",
           "500", "--set", "steps=64", "--set", "checkpoint_every=1", "--seeds", "0", "--jobs", "1",
           "--workers", "2", "--where", "algo=admm"]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True,
                            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_IGN))
    below: set[int] = set()
    try:
        deadline = time.monotonic() + 120
        while not any(xr.latest_resume_point(m.parent) for m in tmp_path.glob("*/*/*/metrics.csv")):
            assert proc.poll() is None and time.monotonic() < deadline, proc.communicate()
            time.sleep(0.2)
        below = _descendants(proc.pid)
        proc.send_signal(sig)
        err = proc.communicate(timeout=60)[1]
    finally:
        if proc.poll() is None:
            proc.kill()
        end = time.monotonic() + 30  # let a run that got the signal finish closing its workers
        while (left := [p for p in below if _alive(p)]) and time.monotonic() < end:
            time.sleep(0.2)
        try:
            os.killpg(proc.pid, signal.SIGKILL)  # whatever of its session is left, failed or not
        except ProcessLookupError:
            pass
    assert len(below) >= 3, below  # the run and its two agent workers
    assert proc.returncode == (130 if sig == signal.SIGTERM else -sig), err
    assert ("run.py: interrupted; run it again to resume" in err) == (sig == signal.SIGTERM)
    assert not left
    log = next(tmp_path.glob("*/*/logs/*.log")).read_text()
    assert "fednpg: interrupted" in log and "Traceback" not in log  # the run closed its workers itself
    with run_dir_lock(next(tmp_path.glob("*/*/*/metrics.csv")).parent):
        pass  # nothing holds the run any more: it can be resumed


def _experiment_dir(tmp_path: Path, text: str) -> Path:
    (tmp_path / "exp").mkdir()
    (tmp_path / "exp" / "tiny.yaml").write_text(text)
    return tmp_path / "exp"


GOOD = """name: tiny
base: {env: Swimmer-v4}
grid: {agents: [1]}
budgets: {paper: {seeds: [0]}, cpu: {seeds: [0]}}
"""


@pytest.mark.parametrize("argv,text,message", [
    (["nope"], None, "unknown experiment set 'nope'"),
    (["all", "--budget", "gpu"], None, "invalid choice: 'gpu'"),
    (["all", "--jobs", "0"], None, "--jobs and --workers must be at least 1"),
    (["all", "--seeds", "0,x"], None, "seeds look like 0,1,2"),
    (["all", "--where", "x"], None, "--where takes key=value, got 'x'"),
    (["all", "--where", "colour=red"], None, "--where: unknown setting(s): colour"),
    (["all", "--where", "mean_output=Linear"], None,
     "--where mean_output='Linear' matches no run of the chosen experiments (they have 'linear')"),
    (["all", "--where", "obs_norm=1"], None,
     "--where obs_norm=1 matches no run of the chosen experiments (they have True)"),
    (["tiny"], "name: tiny\nbase: [1", "cannot read config"),
    (["tiny"], GOOD.replace("env: Swimmer-v4", "env: Swimmer-v4, colour: red"), "unknown setting(s): colour"),
    (["tiny"], GOOD.replace("cpu: {seeds: [0]}", "cpu: {seeds: []}"), "budget cpu needs seeds"),
    (["tiny"], GOOD.replace("paper: {seeds: [0]}, ", ""), "budgets must be paper, cpu and optionally horizon"),
    (["tiny"], GOOD.replace("cpu: {seeds: [0]}", "cpu: {seeds: [0], grid: {agents: 2}}"), "grid must map each"),
    (["tiny"], GOOD.replace("{agents: [1]}", "{agents: 1}"), "grid must map each setting to a non-empty list"),
    (["tiny"], GOOD.replace("name: tiny", "name: other"), "name must be the file's stem"),
    (["tiny"], GOOD.replace("env: Swimmer-v4", "env: Ant-v4"), "no measured cost for admm on Ant-v4"),
])
def test_bad_input_is_a_one_line_error(tmp_path, capsys, argv, text, message):
    extra = ["--experiments", str(_experiment_dir(tmp_path, text))] if text is not None else []
    try:
        code = xr.main([*argv, *extra, "--out", str(tmp_path / "out"), "--dry-run"])
    except SystemExit as stop:  # argparse's own errors
        code = stop.code
    assert code == 2
    err = capsys.readouterr().err
    assert message in err and err.count("\n") == 1, err


def test_final_reward_is_the_mean_of_the_last_tenth():
    ret = np.array([0.0] * 18 + [np.nan, 10.0])
    assert xr.final_reward({"mean_return": ret}) == 10.0
    assert math.isnan(xr.final_reward({"mean_return": np.array([np.nan, np.nan])}))


@pytest.mark.slow
@pytest.mark.ros
def test_ros_spot_check_matches_the_simulator(tmp_path):
    pytest.importorskip("rclpy", reason="needs ROS 2")
    spot = _load("ros_spot_check.py")
    assert spot.main(["--out", str(tmp_path), "--iterations-override", "2", "--set", "steps=1024"]) == 0
    rep = json.loads((tmp_path / "cpu-iterations2-steps1024" / "ros_spot_check" / "spot_check.json").read_text())
    assert rep["returns_identical"] and rep["final_theta_identical"] and rep["audit_matches_sim"]
    assert all(r["sim_return"] is not None and r["audited_payload_bytes_per_agent"] == 77888 for r in rep["rounds"])


def test_dense_vs_cg_report_agrees_at_smoke_size(tmp_path):
    """dense_vs_cg.py end to end at a small policy; the full-size figure is in docs/RESULTS.md."""
    dvc = _load("dense_vs_cg.py")
    assert dvc.main(["--iterations", "2", "--out", str(tmp_path), "--set", "steps=256", "--set", "hidden=[8,8]",
                     "--cg-iters", "500"]) == 0
    rep = json.loads((tmp_path / "dense_vs_cg" / "report.json").read_text())
    d = rep["d"]
    assert [r["round"] for r in rep["rounds"]] == [1, 2]
    assert all(r["y_rel_diff"] < 1e-6 and r["dense_uplink_bytes_per_agent"] == (d + d * d) * 8 for r in rep["rounds"])
    assert (tmp_path / "dense_vs_cg" / "dense_vs_cg.png").stat().st_size > 1000


def test_dense_vs_cg_fails_when_cg_is_cut_short(tmp_path):
    """The check can fail: 2 CG iterations are far from the direct solve."""
    dvc = _load("dense_vs_cg.py")
    assert dvc.main(["--iterations", "1", "--out", str(tmp_path), "--set", "steps=256", "--set", "hidden=[8,8]",
                     "--cg-iters", "2"]) == 1


def test_step_curvature_diagnostic_runs(capsys):
    sc = _load("step_curvature.py")
    assert sc.main(["--iterations", "2", "--fraction", "1.0", "--set", "steps=256", "--set", "hidden=[8,8]",
                    "--set", "agents=2"]) == 0
    out = capsys.readouterr().out
    assert out.count("ratio") == 3 and "median ratio" in out


def test_direction_quality_is_one_for_the_solved_system_and_less_for_one_admm_step(tmp_path, capsys):
    """The measure can fail: CG run to tolerance is the exact NPG direction, one ADMM step is not."""
    from fednpg.config import from_dict
    from fednpg.simulate import simulate
    dq = _load("direction_quality.py")
    small = {"env": "Swimmer-v4", "agents": 2, "steps": 256, "hidden": [8, 8], "iterations": 1, "checkpoint_every": 1}
    medians = {}
    for algo, extra in (("fednpg-cg", {"cg_iters": 500}), ("admm", {})):
        simulate(from_dict({**small, "algo": algo, **extra}), tmp_path / algo, progress=False)
        assert dq.main([str(tmp_path / algo), "--rounds", "2"]) == 0
        medians[algo] = float(capsys.readouterr().out.split("median efficiency ")[1].split(",")[0])
    assert medians["fednpg-cg"] > 0.9999 and medians["admm"] < 0.99, medians
    assert dq.main([str(tmp_path / "missing")]) == 2
    assert "not a run directory" in capsys.readouterr().err


def test_hopper_falls_names_the_health_check_each_episode_fails(tmp_path, capsys):
    from fednpg.cli import main
    hf = _load("hopper_falls.py")
    assert main(["simulate", "--env", "Hopper-v4", "--agents", "1", "--iterations", "1", "--steps", "128",
                 "--hidden", "8,8", "--quiet", "--out", str(tmp_path / "h")]) == 0
    capsys.readouterr()
    assert hf.main([str(tmp_path / "h"), "--episodes", "2"]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert len(lines) == 3 and all(("below 0.7" in x or "past" in x) for x in lines[:2])  # an untrained hopper falls
    assert "time limit" not in lines[2] and "round 1, mean action: " in lines[2]
    assert main(["simulate", "--agents", "1", "--iterations", "1", "--steps", "64", "--hidden", "4",
                 "--quiet", "--out", str(tmp_path / "s")]) == 0
    capsys.readouterr()
    assert hf.main([str(tmp_path / "s")]) == 2 and "this reads Hopper's health checks" in capsys.readouterr().err
