"""Run the paper's experiments (the YAML files next to this script) on a budget, resumably.

    python scripts/experiments/run.py SET [--budget cpu|horizon|paper] [--jobs 2] [--workers W] [--out DIR]
                                          [--only EXPERIMENT] [--seeds 0,1] [--where KEY=VALUE] [--dry-run]
                                          [--iterations-override N] [--set KEY=VALUE]

SET is ``all``, an experiment (``table2_swimmer``) or a group (``table2``: the experiments whose
name starts with ``table2_``). Each run is one ``fednpg simulate`` subprocess into
``OUT/BUDGET/EXPERIMENT/RUN``, RUN naming its grid values and seed; OUT is ``results`` for the
horizon budget (tracked by git, see stage_results.py), else ``runs/experiments``. Why it works the way it does:

- Resume: a run whose metrics.csv holds the planned number of rounds is skipped; one that
  stopped partway continues from its last resume point (``fednpg simulate --resume``, bit for
  bit; every 10 rounds), or, without one, is removed and restarted. A run directory whose
  config.yaml differs from the plan is an error, never silently deleted.
  Overrides (``--iterations-override``, ``--set``) go to their own budget directory
  (``cpu-iterations2``), so a smoke run can never be mistaken for a real one.
- A configuration listed by several experiments (Table 2's N = 8 ADMM run is also Figure 3's
  and the 100% agent-selection run) runs once, under the first such experiment by name; the
  others get a symlink to it.
- Runs are started longest first (by the cost model below, counting a stopped run's remaining
  rounds only), two at a time by default: on a 2-core machine one run per core, each with one
  torch/BLAS thread. The plan also prints how far the complete runs' measured core times (wall
  time times agent workers, as config.yaml's ``launches`` records them) were from the model,
  per task and algorithm, and the time left at those rates (a task and algorithm with no complete
  run yet also at the lowest and highest rate measured).
- When the last run of an experiment ends, its plots (``fednpg.plot.plot_runs``) and
  ``summary.md`` / ``summary.json`` are written: per configuration, the final reward (per seed
  the mean of ``mean_return`` over the last 10% of rounds, then mean +- std over seeds) beside
  the paper's figure where there is one.

Experiment file keys: ``name`` (= file stem), ``description`` (what was cut), ``base`` (flat
``fednpg.config`` settings), ``grid`` (a mapping of setting: list of values, crossed; or a list
of such mappings, whose products are concatenated, as scikit-learn's ParameterGrid), optional
``plot_by`` (a grid key: one extra plot per value), ``budgets`` (``paper``, ``cpu`` and optionally
``horizon``, each ``seeds`` plus settings over ``base``, and optionally its own ``grid``, which
replaces the file's for that budget) and optional ``paper`` (``source``, ``claim``, ``values``:
``{<settings>..., mean, std}``).

Budgets: ``paper`` is the paper's (iterations, 10 seeds); ``horizon`` the paper's iterations on
the subset this machine can run in about a day (seeds 0-2; docs/RESULTS.md); ``cpu`` a two-hour
smoke-scale set (150 iterations).
"""
from __future__ import annotations

import argparse
import functools
import heapq
import itertools
import json
import math
import os
import shutil
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, NoReturn

import numpy as np
import yaml

from fednpg.cli import _key_value
from fednpg.config import ALL_KEYS, RunConfig, from_dict, from_saved, load_yaml
from fednpg.diagnostics import FINAL_SHARE, final, step_diagnostics
from fednpg.plot import plot_runs, read_metrics
from fednpg.pool import usable_cpus
from fednpg.runs import export_dir, read_config, rounds_done, run_dir_lock, version_drift
from fednpg.simulate import latest_resume_point, point_round
from fednpg.stopping import die_with_parent, stop_on_signals
from fednpg_server_node.run_log import complete_rows, server_lock
from msgs_adapter.checks import ConfigError
from msgs_adapter.dir_lock import exclusive

EXPERIMENTS_DIR = Path(__file__).resolve().parent
BUDGETS = ("paper", "horizon", "cpu")
# The horizon set takes several sessions, and a session's machine keeps only what is in git:
# its runs live in the tracked results/ (stage_results.py stages them); the rest in runs/.
TRACKED_OUT = {"horizon": "results"}
REQUIRED_BUDGETS = ("paper", "cpu")  # horizon is optional: an experiment without one has no horizon runs
EXPERIMENT_KEYS = {"name", "description", "base", "grid", "plot_by", "budgets", "paper"}
PAPER_KEYS = {"source", "claim", "values"}

# Cost model: seconds per agent per round on one core at the task's reference T (the paper's),
# measured on this machine (2 cores, another run on the other core) with today's learner
# (line search, the numpy critic): Swimmer and Hopper admm and fednpg-cg from the 1M-step
# benchmark runs (docs/benchmarks.md), FedPPO and Humanoid from 4-20-round runs. fednpg-cg's
# entry is at 10 CG iterations; each iteration more costs CG_ITERATION_S (one Fisher-vector
# product per agent and a round trip), counted as if the cap bound in every round
# (pessimistic: with damping 0.1, CG to 1e-10 took 17 iterations on Swimmer, 35 on Hopper,
# early on). A round costs participants x that.
COST_S: dict[str, tuple[int, dict[str, float]]] = {
    "Swimmer": (2048, {"admm": 0.33, "fednpg-cg": 0.30, "fedppo": 0.45}),
    "Hopper": (1024, {"admm": 0.28, "fednpg-cg": 0.25}),
    "Humanoid": (512, {"admm": 1.8, "fednpg-cg": 1.85, "fedppo": 2.3}),
}
CG_ITERATION_S = {"Swimmer": 0.002, "Hopper": 0.007, "Humanoid": 0.05}
CG_BASE_ITERATIONS = 10
STARTUP_S = 3.0  # importing torch, gymnasium and MuJoCo and building the agents, per run


@dataclass
class Experiment:
    name: str
    description: str
    base: dict[str, Any]
    points: list[dict[str, Any]]      # the expanded grid, in file order
    budgets: dict[str, dict[str, Any]]
    plot_by: str | None = None
    paper: dict[str, Any] = field(default_factory=dict)

    @property
    def group(self) -> str:
        return self.name.split("_")[0]

    def points_for(self, budget: str) -> list[dict[str, Any]]:
        """The budget's own ``grid`` if it has one (the horizon budget runs a subset), else the file's."""
        grid = self.budgets.get(budget, {}).get("grid")
        return expand_grid(grid, f"{self.name}.yaml: budget {budget}") if grid is not None else self.points


@dataclass
class Run:
    name: str                         # grid values and seed, e.g. agents=4_algo=admm_seed=0
    point: dict[str, Any]             # grid values (no seed)
    cfg: RunConfig
    path: Path                        # where it runs: under the first experiment listing it
    entry: Path                       # this experiment's entry: ``path`` itself or a symlink to it

    @property
    def shared(self) -> bool:
        return self.entry != self.path


# ---- experiment files -----------------------------------------------------------------------
def _mapping(value: Any, what: str) -> dict[str, Any]:
    if not isinstance(value, dict):
        raise ConfigError(f"{what} must be a mapping, got {type(value).__name__}")
    return value


def expand_grid(grid: Any, where: str) -> list[dict[str, Any]]:
    """The grid's points: each mapping crossed, a list of mappings concatenated; no repeats."""
    grids = grid if isinstance(grid, list) else [grid]
    points: list[dict[str, Any]] = []
    for g in grids:
        g = _mapping(g, f"{where}: grid")
        if not g or not all(isinstance(v, list) and v for v in g.values()):
            raise ConfigError(f"{where}: grid must map each setting to a non-empty list of values")
        points += [dict(zip(g, combo)) for combo in itertools.product(*g.values())]
    names = [point_name(p) for p in points]
    repeated = sorted({n for n in names if names.count(n) > 1})
    if repeated:
        raise ConfigError(f"{where}: grid lists {repeated[0]} twice")
    return points


def _slug(value: Any) -> str:
    return "x".join(map(str, value)) if isinstance(value, (list, tuple)) else str(value)


def point_name(point: dict[str, Any], seed: int | None = None) -> str:
    parts = [f"{k}={_slug(v)}" for k, v in point.items()] + ([f"seed={seed}"] if seed is not None else [])
    return "_".join(parts) or "default"


def load_experiment(path: Path) -> Experiment:
    """Read and check one experiment file; the settings themselves are checked by ``plan``."""
    where = path.name
    doc = load_yaml(path)
    unknown = sorted(set(doc) - EXPERIMENT_KEYS)
    if unknown:
        raise ConfigError(f"{where}: unknown key(s) {', '.join(unknown)} (known: {', '.join(sorted(EXPERIMENT_KEYS))})")
    if doc.get("name") != path.stem:
        raise ConfigError(f"{where}: name must be the file's stem {path.stem!r}, got {doc.get('name')!r}")
    budgets = _mapping(doc.get("budgets"), f"{where}: budgets")
    if not set(REQUIRED_BUDGETS) <= set(budgets) <= set(BUDGETS):
        raise ConfigError(f"{where}: budgets must be {', '.join(REQUIRED_BUDGETS)} and optionally horizon, "
                          f"got {', '.join(map(str, budgets))}")
    for b, spec in budgets.items():
        seeds = _mapping(spec, f"{where}: budget {b}").get("seeds")
        if not isinstance(seeds, list) or not seeds or not all(type(s) is int and s >= 0 for s in seeds):
            raise ConfigError(f"{where}: budget {b} needs seeds: a list of non-negative integers")
        if "grid" in spec:
            expand_grid(spec["grid"], f"{where}: budget {b}")
    points = expand_grid(doc.get("grid"), where)
    plot_by = doc.get("plot_by")
    if plot_by is not None and not any(plot_by in p for p in points):
        raise ConfigError(f"{where}: plot_by {plot_by!r} is not a grid key")
    paper = _mapping(doc.get("paper", {}), f"{where}: paper")
    if set(paper) - PAPER_KEYS:
        raise ConfigError(f"{where}: paper takes {', '.join(sorted(PAPER_KEYS))}")
    for v in paper.get("values", []):
        if not isinstance(v, dict) or not {"mean", "std"} <= set(v) or set(v) - {"mean", "std"} - ALL_KEYS:
            raise ConfigError(f"{where}: paper values are mappings of settings plus mean and std, got {v!r}")
    base = _mapping(doc.get("base", {}), f"{where}: base")
    return Experiment(path.stem, str(doc.get("description", "")).strip(), base, points, budgets, plot_by, paper)


def load_experiments(directory: Path = EXPERIMENTS_DIR) -> list[Experiment]:
    """Every ``*.yaml`` in ``directory``, sorted by name (the order that decides run ownership)."""
    files = sorted(directory.glob("*.yaml"))
    if not files:
        raise ConfigError(f"no experiment files (*.yaml) in {directory}")
    return [load_experiment(f) for f in files]


def select(experiments: list[Experiment], set_name: str, only: list[str] | None = None) -> list[Experiment]:
    """SET (all, a group such as table2, or an experiment) narrowed to ``only``."""
    chosen = [e for e in experiments if set_name in ("all", e.name, e.group)]
    if not chosen:
        known = sorted({"all"} | {e.group for e in experiments} | {e.name for e in experiments})
        raise ConfigError(f"unknown experiment set {set_name!r} (known: {', '.join(known)})")
    if only:
        missing = sorted(set(only) - {e.name for e in chosen})
        if missing:
            raise ConfigError(f"--only {missing[0]} is not in set {set_name!r} ({', '.join(e.name for e in chosen)})")
        chosen = [e for e in chosen if e.name in only]
    return chosen


# ---- planning ---------------------------------------------------------------------------------
def default_out(budget: str, overrides: dict[str, Any] | None = None) -> str:
    """Where a budget's runs go unless --out says: a smoke run (overridden settings) is never tracked."""
    return "runs/experiments" if overrides else TRACKED_OUT.get(budget, "runs/experiments")


def budget_dir(budget: str, overrides: dict[str, Any]) -> str:
    """``cpu``, or ``cpu-iterations2-steps64`` when settings are overridden from the command line."""
    return "-".join([budget] + [f"{k}{_slug(v)}" for k, v in sorted(overrides.items())])


def expand(exp: Experiment, budget: str, overrides: dict[str, Any]) -> list[tuple[str, dict[str, Any], RunConfig]]:
    """(run name, grid point, validated RunConfig) for every grid point x seed of one budget."""
    if budget not in exp.budgets:
        return []
    spec = dict(exp.budgets[budget])
    seeds = spec.pop("seeds")
    spec.pop("grid", None)
    out = []
    for point in exp.points_for(budget):
        clash = sorted(set(point) & set(spec))
        if clash:
            raise ConfigError(f"{exp.name}.yaml: budget {budget} sets {clash[0]}, which the grid varies")
        for seed in seeds:
            name = point_name(point, seed)
            values = {**exp.base, **spec, **point, **overrides, "seed": seed, "name": name}
            try:
                out.append((name, point, from_dict(values)))
            except (ConfigError, TypeError) as err:
                raise ConfigError(f"{exp.name}.yaml ({budget}, {name}): {err}") from None
    return out


def identity(cfg: RunConfig) -> str:
    """Everything that determines a run's result: its settings but the name."""
    d = cfg.to_dict()
    d.pop("name")
    return json.dumps(d, sort_keys=True)


def plan(experiments: list[Experiment], budget: str, overrides: dict[str, Any], out: Path) -> dict[str, list[Run]]:
    """Every experiment's runs; a configuration listed twice runs once, in the first experiment's directory."""
    root = out / budget_dir(budget, overrides)
    owner: dict[str, Path] = {}
    runs: dict[str, list[Run]] = {}
    for exp in experiments:
        runs[exp.name] = []
        for name, point, cfg in expand(exp, budget, overrides):
            entry = root / exp.name / name
            path = owner.setdefault(identity(cfg), entry)
            runs[exp.name].append(Run(name, point, cfg, path, entry))
    return runs


# ---- cost ----------------------------------------------------------------------------------------
def estimate_s(cfg: RunConfig) -> float:
    """Single-core seconds of one run under the cost model ``COST_S`` (scaled linearly in T)."""
    family = cfg.env.split("-")[0]
    try:
        t_ref, per_algo = COST_S[family]
        per_agent = per_algo[cfg.algo]
    except KeyError:
        raise ConfigError(f"no measured cost for {cfg.algo} on {cfg.env}: add it to COST_S in run.py") from None
    if cfg.algo == "fednpg-cg":
        per_agent += CG_ITERATION_S[family] * max(cfg.server.cg_iters - CG_BASE_ITERATIONS, 0)
    return STARTUP_S + cfg.iterations * cfg.server.selected_count(cfg.agents) * per_agent * cfg.agent.steps / t_ref


def left_s(run: Run) -> float:
    """Single-core seconds still to run: a stopped run continues from its resume point, so only
    its remaining rounds count (and one startup)."""
    point = latest_resume_point(run.path) if (run.path / "config.yaml").is_file() else None
    share = 1.0 - (point_round(point) / run.cfg.iterations if point else 0.0)
    return STARTUP_S + (estimate_s(run.cfg) - STARTUP_S) * max(share, 0.0)


def cost_group(cfg: RunConfig) -> str:
    """Runs whose cost the model prices alike: one task, one algorithm (``Swimmer admm``)."""
    return f"{cfg.env.split('-')[0]} {cfg.algo}"


def wall_time(run: Path) -> float | None:
    """A run's measured wall time so far (metrics.csv's last wall_time_s: its sessions added up,
    its startups left out); None if that is missing, damaged or not positive."""
    try:
        wall = float(complete_rows(run / "metrics.csv")[1][-1]["wall_time_s"])
    except (OSError, IndexError, KeyError, TypeError, ValueError):
        return None
    return wall if math.isfinite(wall) and wall > 0 else None


def core_time(run: Path) -> float | None:
    """A run's measured cost so far in core-seconds, its startups left out: each round's wall time
    (metrics.csv's wall_time_s) times the agent workers of the launch that ran it (config.yaml's
    ``launches``; one before they were recorded), at most one per agent of the round. None if a
    wall time or a launch record is missing or damaged."""
    try:
        doc = load_yaml(run / "config.yaml")
        cfg = from_saved(doc["settings"])
        walls = {0: 0.0, **{int(r["round"]): float(r["wall_time_s"]) for r in complete_rows(run / "metrics.csv")[1]}}
        marks = [(x["round"], x["workers"]) for x in doc.get("launches") or []]
    except (OSError, ConfigError, KeyError, TypeError, ValueError, AttributeError):
        return None
    if not all(type(v) is int for m in marks for v in m):  # not a bool, a float or a string that int() takes
        return None
    busy, total = cfg.server.selected_count(cfg.agents), 0.0
    for rnd in range(1, max(walls) + 1):  # a round ran under the last launch that started before it
        workers = next((w for start, w in reversed(marks) if start < rnd), 1)
        if rnd not in walls or workers < 1:
            return None
        total += (walls[rnd] - walls[rnd - 1]) * min(workers, busy)
    return total if math.isfinite(total) and total > 0 else None


def measured_rates(runs: list[Run], under_way: bool = False) -> tuple[dict[str, tuple[float, int]], int]:
    """Per cost group, (core time / the model's estimate, runs) over the complete runs in ``runs``
    (``under_way``: the started ones not complete, each against the model's share of its rounds
    done), as made on whatever machines their config.yaml records; and how many of those runs had
    no usable core time (left out)."""
    real: dict[str, float] = {}
    est: dict[str, float] = {}
    count: dict[str, int] = {}
    unusable = 0
    for r in runs:
        if is_complete(r) == under_way:
            continue
        done = min(rounds_done(r.path), r.cfg.iterations) if (r.path / "metrics.csv").is_file() else 0
        if under_way and not done:
            continue  # not started
        cost = core_time(r.path)
        if cost is None:
            unusable += 1
            continue
        g = cost_group(r.cfg)
        real[g] = real.get(g, 0.0) + cost
        est[g] = est.get(g, 0.0) + (estimate_s(r.cfg) - STARTUP_S) * done / r.cfg.iterations
        count[g] = count.get(g, 0) + 1
    return {g: (real[g] / est[g], count[g]) for g in real if est[g] > 0}, unusable


def makespan_s(costs: list[float], jobs: int) -> float:
    """Wall time of running ``costs`` longest first on ``jobs`` slots (how ``execute`` schedules)."""
    lanes = [0.0] * jobs
    for c in sorted(costs, reverse=True):
        heapq.heapreplace(lanes, lanes[0] + c)
    return max(lanes)


def unique_runs(runs: dict[str, list[Run]], names: list[str]) -> list[Run]:
    """The runs of the named experiments, each shared configuration once (as its owner's run)."""
    seen: dict[Path, Run] = {}
    for name in names:
        for r in runs[name]:
            seen.setdefault(r.path, r)
    return list(seen.values())


def clock(s: float) -> str:
    s = int(round(s))
    return f"{s // 3600}:{s % 3600 // 60:02d}:{s % 60:02d}"


# ---- state of a run directory ---------------------------------------------------------------------
def is_complete(run: Run) -> bool:
    """True if the run directory holds this very run in full; raises if it holds a different one."""
    if not (run.path / "config.yaml").is_file():
        return False
    try:
        recorded = identity(read_config(run.path))
    except (ConfigError, OSError, KeyError, TypeError, yaml.YAMLError):
        return False  # config.yaml half-written: a run that died at its start
    if recorded != identity(run.cfg):
        raise ConfigError(f"{run.path} holds a run with other settings than planned: remove it or choose another --out")
    return rounds_done(run.path) >= run.cfg.iterations


def resumable(run: Run) -> bool:
    """A run that stopped partway with a resume point to continue from."""
    return (run.path / "config.yaml").is_file() and latest_resume_point(run.path) is not None


def run_workers(jobs: int, workers: int | None) -> int:
    """Agent processes per run: ``workers``, else each run's share of the cores."""
    return workers or max(1, usable_cpus() // jobs)


def command(run: Run, cfile: Path, workers: int = 1) -> list[str]:
    head = [sys.executable, "-m", "fednpg.cli", "simulate", "--out", str(run.path), "--workers", str(workers)]
    return [*head, "--resume"] if resumable(run) else [*head, "--config", str(cfile)]


def config_file(run: Path) -> Path:
    """The settings file the runner hands the run directory ``run``: in its experiment's configs/."""
    return run.parent / "configs" / f"{run.name}.yaml"


def log_file(run: Path) -> Path:
    """The progress log of the run directory ``run``: beside it, in its experiment's logs/."""
    return run.parent / "logs" / f"{run.name}.log"


def export_final(run: Run) -> Path | None:
    """A complete run's final policy as plain torch (``fednpg export``) in ``RUN/export/round_N``:
    its checkpoints are not committed (stage_results.py), so this is the policy a clone can run.
    In a process of its own: a failed export (a full disk can abort TorchScript's writer) is
    reported, and the runs under way go on."""
    out = export_dir(run.path, run.cfg.iterations)
    if out.is_dir() or not is_complete(run):
        return None
    tmp = out.with_name(f".{out.name}.tmp")
    shutil.rmtree(tmp, ignore_errors=True)
    done = subprocess.run([sys.executable, "-m", "fednpg.cli", "export", str(run.path), "--round",
                           str(run.cfg.iterations), "--out", str(tmp)], capture_output=True, text=True,
                          stdin=subprocess.DEVNULL)
    if done.returncode != 0:
        why = (done.stderr.strip().splitlines() or [f"exit {done.returncode}"])[-1]
        print(f"{run.path}: no policy exported: {why}", flush=True)
        shutil.rmtree(tmp, ignore_errors=True)
        return None
    os.replace(tmp, out)  # whole or absent
    return out


def link_entries(runs: list[Run]) -> None:
    """Give each experiment a directory entry for every run it lists (symlinks for shared ones)."""
    for r in runs:
        if not r.shared:
            continue
        target = os.path.relpath(r.path, r.entry.parent)
        if r.entry.is_symlink():
            if os.readlink(r.entry) == target:
                continue
            r.entry.unlink()
        elif r.entry.exists():
            raise ConfigError(f"{r.entry} should be a link to {r.path} (a shared run): move it away")
        r.entry.parent.mkdir(parents=True, exist_ok=True)
        r.entry.symlink_to(target, target_is_directory=True)


# ---- execution --------------------------------------------------------------------------------------
@dataclass
class Progress:
    """Runs done / total, elapsed and time left, the estimate scaled by how the finished runs went."""
    total: int
    jobs: int
    done: int = 0
    t0: float = field(default_factory=time.monotonic)
    est_done: float = 0.0
    real_done: float = 0.0

    def finished(self, what: str, remaining_est: float) -> str:
        """The progress line for one more finished run."""
        self.done += 1
        speed = self.real_done / self.est_done if self.est_done else 1.0
        left = remaining_est * speed / self.jobs
        return (f"[{self.done:>3}/{self.total}] {what} | elapsed {clock(time.monotonic() - self.t0)}, "
                f"left ~{clock(left)}")


def execute(todo: list[Run], jobs: int, root: Path, on_finished: Callable[[Run], None],
            workers: int | None = None) -> list[Run]:
    """Run ``todo`` ``jobs`` at a time, longest first; ``on_finished(run)`` after each; the failed ones returned."""
    env = {**os.environ, "OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}
    workers = run_workers(jobs, workers)
    cost = {r.path: left_s(r) for r in todo}  # a waiting run's resume point does not move
    queue = sorted(todo, key=lambda r: cost[r.path], reverse=True)
    running: dict[subprocess.Popen, tuple[Run, float]] = {}
    progress = Progress(len(todo), jobs)
    failed: list[Run] = []
    try:
        while queue or running:
            while queue and len(running) < jobs:
                run = queue.pop(0)
                if run.path.exists() and not resumable(run):
                    with run_dir_lock(run.path), server_lock(run.path):  # refused, not removed, while a stray
                        # process (a simulator, or a server node started by hand) writes it
                        shutil.rmtree(run.path)  # stopped before its first resume point: start again
                cfile, log = config_file(run.path), log_file(run.path)
                cfile.parent.mkdir(parents=True, exist_ok=True)
                log.parent.mkdir(parents=True, exist_ok=True)
                cfile.write_text(yaml.safe_dump(run.cfg.to_dict(), sort_keys=False))
                drift = version_drift(run.path) if resumable(run) else []
                if drift:  # also in the run's log; said here so that whoever runs the set sees it
                    print(f"{run.path.relative_to(root)}: resumed under other versions ({', '.join(drift)}): it may "
                          f"not be bit-identical to an uninterrupted run", flush=True)
                with open(log, "a") as f:
                    proc = subprocess.Popen(command(run, cfile, workers), stdout=f, stderr=subprocess.STDOUT,
                                            stdin=subprocess.DEVNULL, env=env,
                                            preexec_fn=functools.partial(die_with_parent, os.getpid()))
                running[proc] = (run, time.monotonic())
            time.sleep(0.5)
            for proc in [p for p in running if p.poll() is not None]:
                run, started = running.pop(proc)
                took, est = time.monotonic() - started, cost[run.path]
                ok = proc.returncode == 0 and rounds_done(run.path) >= run.cfg.iterations
                if ok:
                    progress.est_done += est
                    progress.real_done += took
                else:
                    failed.append(run)
                remaining = sum(cost[r.path] for r in queue) + sum(
                    max(cost[r.path] - (time.monotonic() - t), 0.0) for r, t in running.values())
                status = f"done in {clock(took)} (est. {clock(est)})" if ok else \
                    f"FAILED (exit {proc.returncode}), see {log_file(run.path)}"
                print(progress.finished(f"{run.path.relative_to(root)} {status}", remaining), flush=True)
                on_finished(run)
    except BaseException:  # Ctrl-C, kill, or a fault of run.py itself: no run goes on without its runner
        for proc in running:
            proc.terminate()
        for proc in running:
            proc.wait()
        raise
    return failed


# ---- summary -----------------------------------------------------------------------------------------
def final_reward(metrics: dict[str, np.ndarray]) -> float:
    """Mean of ``mean_return`` over the last 10% of rounds (rounds without a finished episode skipped)."""
    return final(metrics["mean_return"])


def paper_value(exp: Experiment, cfg: RunConfig) -> dict[str, float] | None:
    settings = cfg.to_dict()
    for v in exp.paper.get("values", []):
        if all(settings.get(k) == x for k, x in v.items() if k not in ("mean", "std")):
            return {"mean": v["mean"], "std": v["std"]}
    return None


def _pm(mean: float | None, std: float | None) -> str:
    if mean is None:
        return "n/a"
    digits = 0 if abs(mean) >= 1000 else 1
    return f"{mean:.{digits}f}" + (f" ± {std:.{digits}f}" if std is not None else "")


def summarize(exp: Experiment, runs: list[Run], budget: str, exp_dir: Path) -> dict[str, Any]:
    """Plots and summary.md / summary.json of one experiment over its complete runs.

    ``budget`` is the budget directory's name, so a smoke run's summary says it was overridden.
    """
    complete = [r for r in runs if is_complete(r)]
    configs = []
    for point in {point_name(r.point): r.point for r in runs}.values():
        members = [r for r in complete if r.point == point]
        planned = [r for r in runs if r.point == point]
        metrics = [read_metrics(r.path) for r in members]
        finals = [final_reward(m) for m in metrics]
        finite = [f for f in finals if math.isfinite(f)]  # NaN: no episode ended in the last rounds
        configs.append({
            "config": point_name(point), "settings": point,
            "seeds": [r.cfg.seed for r in members], "seeds_planned": len(planned),
            "iterations": sorted({len(m["round"]) for m in metrics}),
            "final_reward_per_seed": [f if math.isfinite(f) else None for f in finals],
            "mean": float(np.mean(finite)) if finite else None,
            "std": float(np.std(finite, ddof=1)) if len(finite) > 1 else None,
            "uplink_bytes_per_agent_per_round": float(np.mean([m["uplink_bytes_per_agent"].mean() for m in metrics]))
            if metrics else None,
            "wall_time_s_per_run": float(np.mean([m["wall_time_s"][-1] for m in metrics])) if metrics else None,
            "steps": step_diagnostics(metrics, planned[0].cfg.server.delta),
            "paper": paper_value(exp, planned[0].cfg),
            "runs": [str(r.entry) for r in members],
        })
    plots = []
    if complete:
        plots += plot_runs([r.entry for r in complete], exp_dir / "plots")
        if exp.plot_by:
            for value in dict.fromkeys(r.point.get(exp.plot_by) for r in complete):
                subset = [r.entry for r in complete if r.point.get(exp.plot_by) == value]
                plots += plot_runs(subset, exp_dir / "plots" / f"{exp.plot_by}={_slug(value)}")
    summary = {"experiment": exp.name, "budget": budget, "description": exp.description, "paper": exp.paper,
               "runs_complete": len(complete), "runs_planned": len(runs),
               "final_reward": f"per seed the mean of mean_return over the last {FINAL_SHARE:.0%} of rounds, "
                               "then mean and std (ddof 1) over seeds",
               "configs": configs, "plots": [str(p.relative_to(exp_dir)) for p in plots]}
    exp_dir.mkdir(parents=True, exist_ok=True)
    (exp_dir / "summary.json").write_text(json.dumps(summary, indent=1, allow_nan=False))
    (exp_dir / "summary.md").write_text(summary_md(summary))
    return summary


def summary_md(s: dict[str, Any]) -> str:
    lines = [f"# {s['experiment']} ({s['budget']} budget)", "", s["description"], "",
             f"Runs complete: {s['runs_complete']} of {s['runs_planned']}. Final reward: {s['final_reward']}.", ""]
    if s["paper"].get("source"):
        claim = f" Claim: {s['paper']['claim']}" if s["paper"].get("claim") else ""
        lines += [f"Paper: {s['paper']['source']}.{claim}", ""]
    lines += ["| config | final reward | seeds | iterations | paper | uplink B / agent / round | wall s / run | "
              "KL <= 1.5 delta | max KL | no step |",
              "|---|---|---|---|---|---|---|---|---|---|"]
    for c in s["configs"]:
        paper = _pm(c["paper"]["mean"], c["paper"]["std"]) if c["paper"] else "-"
        seeds = f"{len(c['seeds'])}" + (f" of {c['seeds_planned']}" if len(c["seeds"]) < c["seeds_planned"] else "")
        iters = "/".join(map(str, c["iterations"])) or "not yet run"
        up, wall = (f"{x:,.0f}" if x is not None else "-"
                    for x in (c["uplink_bytes_per_agent_per_round"], c["wall_time_s_per_run"]))
        st = c.get("steps") or {}
        kl = (f"{100 * st['kl_within_1.5delta']:.1f}% | {st['kl_max']:.3g} | {100 * st['no_step_share']:.1f}%"
              if st.get("kl_max") is not None else "- | - | -")
        lines.append(f"| {c['config']} | {_pm(c['mean'], c['std'])} | {seeds} | {iters} | {paper} | {up} | {wall} | {kl} |")
    lines += [""] + [f"![{p}]({p})" for p in s["plots"]]
    return "\n".join(lines) + "\n"


# ---- command line --------------------------------------------------------------------------------------
class OneLineParser(argparse.ArgumentParser):
    """argparse whose usage errors are one line (exit 2), as every other bad input here."""

    def error(self, message: str) -> NoReturn:
        self.exit(2, f"{self.prog}: error: {message}\n")


def add_override_options(p: argparse.ArgumentParser) -> None:
    """--iterations-override and --set: settings forced on every run (smoke runs)."""
    p.add_argument("--iterations-override", type=int, metavar="N", help="run N rounds instead (smoke runs)")
    p.add_argument("--set", dest="overrides", type=_key_value, action="append", default=[], metavar="KEY=VALUE",
                   help="override a setting in every run (smoke runs), repeatable")


def overrides_of(args: argparse.Namespace) -> dict[str, Any]:
    out = dict(args.overrides)
    if args.iterations_override is not None:
        out["iterations"] = args.iterations_override
    return out


def _seed_list(text: str) -> list[int]:
    try:
        seeds = [int(x) for x in text.split(",")]
    except ValueError:
        raise argparse.ArgumentTypeError(f"seeds look like 0,1,2, got {text!r}") from None
    if any(s < 0 for s in seeds):
        raise argparse.ArgumentTypeError(f"seeds are non-negative, got {text!r}")
    return seeds


def parser() -> argparse.ArgumentParser:
    p = OneLineParser(prog="run.py", description="Run the paper's experiments on a budget; resumes where it stopped.")
    p.add_argument("set", metavar="SET", help="all, a group (table2, fig3, selection) or an experiment name")
    p.add_argument("--budget", default="cpu", choices=BUDGETS)
    p.add_argument("--jobs", type=int, default=2, help="runs at a time (one core each)")
    p.add_argument("--out", help="root of the run directories (default: results for the horizon budget, which git "
                   "tracks; runs/experiments for the others and for any run with overrides)")
    p.add_argument("--only", action="append", metavar="EXPERIMENT", help="only these experiments of SET (repeatable)")
    p.add_argument("--seeds", type=_seed_list, metavar="0,1", help="run only these seeds of each budget (the summary "
                   "covers every complete run)")
    p.add_argument("--where", type=_condition, action="append", metavar="KEY=VALUE", help="run only the runs whose "
                   "setting KEY is VALUE, e.g. mean_output=linear (repeatable; the summary covers every complete run)")
    p.add_argument("--dry-run", action="store_true", help="print the plan, its commands and cost; run nothing")
    p.add_argument("--workers", type=int, metavar="W", help="agent processes per run (default: cores / jobs, at "
                   "least 1); the results do not depend on it")
    add_override_options(p)
    p.add_argument("--experiments", type=Path, default=EXPERIMENTS_DIR, metavar="DIR",
                   help="directory of experiment files (default: the one run.py is in)")
    return p


def _condition(text: str) -> tuple[str, Any]:
    if "=" not in text:
        raise argparse.ArgumentTypeError(f"--where takes key=value, got {text!r}")
    return _key_value(text)


def to_run(chosen: list[Experiment], runs: dict[str, list[Run]], seeds: list[int] | None,
           where: list[tuple[str, Any]] | None = None) -> list[Run]:
    """The chosen experiments' runs that are not complete (of ``seeds`` only, and with each
    ``where`` setting's value, if given), each once."""
    unknown = sorted({k for k, _ in where or []} - ALL_KEYS)
    if unknown:
        raise ConfigError(f"--where: unknown setting(s): {', '.join(unknown)}")
    listed = unique_runs(runs, [e.name for e in chosen])
    for k, v in where or []:  # a typo would otherwise run nothing, and say nothing
        values = {repr(r.cfg.to_dict()[k]) for r in listed}
        if not any(_same(r.cfg.to_dict()[k], v) for r in listed):
            raise ConfigError(f"--where {k}={v!r} matches no run of the chosen experiments (they have "
                              f"{', '.join(sorted(values))})")
    return [r for r in listed if not is_complete(r) and (seeds is None or r.cfg.seed in seeds)
            and all(_same(r.cfg.to_dict()[k], v) for k, v in where or [])]


def _same(setting: Any, value: Any) -> bool:
    """Equal, and a truth value never equal to a number (YAML's 'true' is not agents=1)."""
    return isinstance(setting, bool) == isinstance(value, bool) and setting == value


def print_plan(chosen: list[Experiment], runs: dict[str, list[Run]], todo: list[Run], jobs: int,
               dry_run: bool, workers: int | None = None) -> None:
    """Per experiment: runs, how many are left, single-core cost; then the whole set's wall time
    (each run's agents spread over its workers, as if they parallelised fully: an optimistic bound).

    A shared run is counted under the first chosen experiment listing it, so the lines add up.
    """
    cost = {r.path: left_s(r) for r in todo}  # each reads the run's metrics.csv: once
    w = run_workers(jobs, workers)
    counted: set[Path] = set()
    for exp in chosen:
        paths = {r.path for r in runs[exp.name]}
        left = [r for r in todo if r.path in paths - counted]
        counted |= paths
        shared = sum(r.shared for r in runs[exp.name])
        print(f"{exp.name}: {len(runs[exp.name])} runs ({shared} shared with an earlier experiment), "
              f"{len(left)} left to run, est. {clock(sum(cost[r.path] for r in left))} single-core")
        if dry_run:
            for r in left:
                print(f"    {clock(cost[r.path])}  {' '.join(command(r, config_file(r.path), w))}")
    costs = [cost[r.path] for r in todo]
    spread = [min(w, r.cfg.server.selected_count(r.cfg.agents)) for r in todo]  # a run's agents over its workers
    print(f"total: {len(todo)} runs to run, est. {clock(sum(costs))} single-core, "
          f"{clock(makespan_s([c / k for c, k in zip(costs, spread)], jobs))} wall at --jobs {jobs}", flush=True)
    every = unique_runs(runs, list(runs))  # every experiment's: an algorithm's rate travels across tasks
    rates, unusable = measured_rates(every)
    for line in at_measured_rates(todo, costs, spread, rates, unusable, jobs, measured_rates(every, True)[0]):
        print(line, flush=True)


def at_measured_rates(todo: list[Run], costs: list[float], spread: list[int],
                      rates: dict[str, tuple[float, int]], unusable: int, jobs: int,
                      so_far: dict[str, tuple[float, int]] | None = None) -> list[str]:
    """The plan's time left at the complete runs' measured rates. A group with no complete run
    keeps the model, which every measured group has exceeded so far, so that figure is bounded
    again with each such group between the lowest and the highest rate its algorithm was measured
    at on other tasks (an algorithm's overhead over the model travels; FedPPO's dearer rate need
    not bound an NPG group), or of every measured group if its algorithm has none; the range
    widened to take the group's own runs under way (``so_far``), whose rate may still drift."""
    if not rates or not todo:
        return []
    ratio = {g: x for g, (x, _) in rates.items()}
    groups = [cost_group(r.cfg) for r in todo]

    def wall(unmeasured_at: dict[str, float]) -> float:
        return makespan_s([c * ratio.get(g, unmeasured_at.get(g, 1.0)) / k
                           for g, c, k in zip(groups, costs, spread)], jobs)
    scaled = sum(c * ratio.get(g, 1.0) for g, c in zip(groups, costs))
    unmeasured = sum(c for g, c in zip(groups, costs) if g not in ratio) / sum(costs)
    lines = ["measured, complete runs' core time against the model: " + ", ".join(
        f"{g} {x:.2f}x ({n} run{'s' if n > 1 else ''})" for g, (x, n) in sorted(rates.items()))
        + (f"; {unusable} complete run(s) without a usable wall_time_s or launches left out" if unusable else ""),
        f"  at those rates: {clock(scaled)} single-core, {clock(wall({}))} wall at --jobs {jobs}; "
        f"{unmeasured:.0%} of the estimate is of groups with no complete run (the model's kept)"]
    if unmeasured > 0:
        bounds = {g: _algorithm_range(g, ratio) for g in sorted(set(groups) - ratio.keys())}
        now = {g: so_far[g] for g in bounds if g in (so_far or {})}
        bounds = {g: (min(lo, now[g][0]), max(hi, now[g][0]), own) if g in now else (lo, hi, own)
                  for g, (lo, hi, own) in bounds.items()}
        lines.append("  with those groups at their algorithm's measured range (" + ", ".join(
            f"{g} {lo:.2f}x" + (f"-{hi:.2f}x" if hi > lo else "") + ("" if own else ", every group's: none of its own")
            + (f", {now[g][0]:.2f}x so far on its {now[g][1]} run{'s' if now[g][1] > 1 else ''} under way"
               if g in now else "")
            for g, (lo, hi, own) in bounds.items()) + "): "
            f"{clock(wall({g: lo for g, (lo, _, _) in bounds.items()}))}-"
            f"{clock(wall({g: hi for g, (_, hi, _) in bounds.items()}))} wall at --jobs {jobs}")
    return lines


def _algorithm_range(group: str, ratio: dict[str, float]) -> tuple[float, float, bool]:
    """The lowest and highest measured rate of ``group``'s algorithm on other tasks, and True;
    of every measured group, and False, if that algorithm has none."""
    same = [x for g, x in ratio.items() if g.split(" ", 1)[1] == group.split(" ", 1)[1]]
    return (min(same), max(same), True) if same else (min(ratio.values()), max(ratio.values()), False)


def main(argv: list[str] | None = None) -> int:
    args = parser().parse_args(argv)
    try:
        if args.jobs < 1 or (args.workers is not None and args.workers < 1):
            raise ConfigError(f"--jobs and --workers must be at least 1, got {args.jobs}, {args.workers}")
        overrides = overrides_of(args)
        experiments = load_experiments(args.experiments)
        chosen = select(experiments, args.set, args.only)
        out = Path(args.out or default_out(args.budget, overrides))
        runs = plan(experiments, args.budget, overrides, out)
        root = out / budget_dir(args.budget, overrides)
        todo = to_run(chosen, runs, args.seeds, args.where)
        print_plan(chosen, runs, todo, args.jobs, args.dry_run, args.workers)
        if args.dry_run:
            return 0
        with exclusive(root / ".lock", f"another run.py is working in {root}"), \
                stop_on_signals():  # kill (SIGTERM) stops its runs too, as Ctrl-C does
            return _run(chosen, runs, todo, args.jobs, root, args.workers)
    except ConfigError as err:
        print(f"run.py: error: {err}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("run.py: interrupted; run it again to resume", file=sys.stderr)
        return 130


def _run(chosen: list[Experiment], runs: dict[str, list[Run]], todo: list[Run], jobs: int, root: Path,
         workers: int | None = None) -> int:
    """Link shared runs, run ``todo``, summarize each experiment as its last run ends."""
    link_entries([r for e in chosen for r in runs[e.name]])
    pending = {e.name: {r.path for r in runs[e.name]} & {r.path for r in todo} for e in chosen}

    def report(exp: Experiment) -> None:
        s = summarize(exp, runs[exp.name], root.name, root / exp.name)
        print(f"{exp.name}: {s['runs_complete']}/{s['runs_planned']} runs complete, "
              f"wrote {root / exp.name / 'summary.md'}", flush=True)

    def finished(run: Run) -> None:
        export_final(run)
        for exp in chosen:
            if run.path in pending[exp.name]:
                pending[exp.name].discard(run.path)
                if not pending[exp.name]:
                    report(exp)

    for run in unique_runs(runs, [e.name for e in chosen]):
        export_final(run)  # a run that ended under an older run.py, or before its export
    for exp in chosen:
        if not pending[exp.name]:
            report(exp)  # nothing left to run: the summary is refreshed
    failed = execute(todo, jobs, root, finished, workers)
    if failed:
        print(f"run.py: {len(failed)} run(s) failed: " + ", ".join(str(r.path) for r in failed), file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
