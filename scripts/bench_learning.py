"""Our single-agent learner beside sb3-contrib TRPO (the paper's own base), in one run.

    python scripts/bench_learning.py [--tasks Swimmer-v4,Hopper-v4] [--seeds 0,1,2]
        [--timesteps 1000000] [--learners admm,fednpg-cg,sb3-trpo,admm+rawobs] [--jobs 2]
        [--agents 1] [--out runs/bench_learning] [--set KEY=VALUE ...] [--report-only]

Same MLP (the paper's, ReLU), T and gamma on both sides; everything else at each side's
defaults (ours: docs/algorithm.md; sb3-contrib 2.9.2: cg_damping 0.1, 15 CG steps, line
search 0.8 x 10 at target_kl 0.01, critic 10 epochs of 128 at 1e-3, GAE 0.95). sb3-contrib
lives in its own venv (``.venv-bench``, made on first use), never in the project's.

- ``--agents N`` runs ours as a federation of N agents and sb3-contrib with N envs per
  update, so both sides learn from N x T samples a round (use its own ``--out``).
- Each run is a subprocess into OUT/TASK/LEARNER/seedK with a metrics.csv of one row per
  update (the mean return of the episodes completed in that batch, on both sides).
  A finished run leaves ``done``; a rerun skips it and continues an unfinished one from its
  last resume point (ours bit for bit, sb3-contrib's with new episodes:
  scripts/bench_sb3_trpo.py), or restarts it if it stopped before its first.
- Runs start seed by seed (all of seed 0 first), longest first, ``--jobs`` at a time, each
  with one torch thread.
- The report (OUT/summary.md, summary.json, OUT/TASK.png) gives per learner the final
  reward (per seed the mean over the last 10% of rounds; mean +- std over seeds), env
  steps/s end to end, and for ours the share of rounds whose measured KL per step was
  <= 1.5 delta, the line search's tries, the critic's explained variance and ||theta||.
"""
from __future__ import annotations

import argparse
import json
import math
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from fednpg.diagnostics import final, step_diagnostics
from fednpg.plot import band, read_metrics, reward_curve
from fednpg.simulate import latest_resume_point
from fednpg_agent_node.config import task_defaults

ROOT = Path(__file__).resolve().parents[1]
BENCH_VENV = ROOT / ".venv-bench"
SB3 = ["torch==2.13.0", "sb3-contrib==2.9.2", "gymnasium[mujoco]"]
OURS = ("admm", "fednpg-cg")
# LEARNER+VARIANT: one of ours with settings on top, e.g. admm+rawobs (no observation normalisation)
VARIANTS = {"rawobs": ["obs_norm=false"]}
DELTA = 0.01


def ensure_bench_venv() -> Path:
    py = BENCH_VENV / "bin" / "python"
    if not (BENCH_VENV / ".installed").is_file():
        subprocess.run([os.environ.get("PYTHON", "python3.11"), "-m", "venv", str(BENCH_VENV)], check=True)
        for pkgs in (["--upgrade", "pip"], SB3[:1], SB3[1:]):
            subprocess.run([str(py), "-m", "pip", "install", "-q", *pkgs], check=True)
        (BENCH_VENV / ".installed").write_text(" ".join(SB3))
    return py


def resumable(run: Path, learner: str) -> bool:
    """The stopped run has a resume point: sb3-contrib's saved model, or our checkpoints."""
    return (run / "model.zip").is_file() if learner == "sb3-trpo" else latest_resume_point(run) is not None


def command(task: str, learner: str, seed: int, timesteps: int, run: Path, sets: list[str],
            agents: int = 1, resume: bool = False) -> list[str]:
    t = task_defaults(task)
    if learner == "sb3-trpo":
        return [str(BENCH_VENV / "bin" / "python"), str(ROOT / "scripts" / "bench_sb3_trpo.py"), "--env", task,
                "--seed", str(seed), "--timesteps", str(timesteps), "--steps", str(t["steps"]),
                "--hidden", ",".join(map(str, t["hidden"])), "--envs", str(agents), "--out", str(run),
                *(["--resume"] if resume else [])]
    rounds = math.ceil(timesteps / (t["steps"] * agents))
    if resume:  # its config.yaml holds the rest
        return [sys.executable, "-m", "fednpg.cli", "simulate", "--out", str(run), "--resume",
                "--iterations", str(rounds), "--quiet"]
    algo, *variants = learner.split("+")
    sets = [*sets, *(kv for v in variants for kv in VARIANTS[v])]
    return [sys.executable, "-m", "fednpg.cli", "simulate", "--env", task, "--agents", str(agents), "--algo", algo,
            "--iterations", str(rounds), "--seed", str(seed), "--out", str(run), "--quiet",
            *[arg for kv in sets for arg in ("--set", kv)]]


def run_all(plan: list[tuple[str, str, int]], timesteps: int, out: Path, jobs: int, sets: list[str],
            agents: int = 1) -> None:
    todo = []
    for task, learner, seed in plan:
        run = out / task / learner / f"seed{seed}"
        if (run / "done").is_file():
            continue
        resume = run.exists() and resumable(run, learner)
        if run.exists() and not resume:
            shutil.rmtree(run)  # stopped before its first resume point: start again
        todo.append((task, learner, seed, run, resume))
    running: list[tuple[subprocess.Popen, Path, str, float]] = []
    env = {**os.environ, "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}
    while todo or running:
        while todo and len(running) < jobs:
            task, learner, seed, run, resume = todo.pop(0)
            run.parent.mkdir(parents=True, exist_ok=True)
            log = open(run.parent / f"seed{seed}.log", "a" if resume else "w")
            proc = subprocess.Popen(command(task, learner, seed, timesteps, run, sets, agents, resume), stdout=log,
                                    stderr=subprocess.STDOUT, env=env, cwd=ROOT)
            running.append((proc, run, f"{task} {learner} seed {seed}", time.time()))
            print(f"started {running[-1][2]}", flush=True)
        time.sleep(2)
        for item in list(running):
            proc, run, name, t0 = item
            if proc.poll() is None:
                continue
            running.remove(item)
            if proc.returncode == 0:
                (run / "done").write_text(f"{time.time() - t0:.1f}\n")
                print(f"finished {name} in {time.time() - t0:.0f} s", flush=True)
            else:
                print(f"FAILED {name} (exit {proc.returncode}), see {run.parent}/seed*.log; the next run resumes "
                      f"it from its last resume point (delete {run} to start it from zero)", flush=True)


def finished(out: Path, task: str, learner: str, seeds: list[int]) -> list[Path]:
    """The run directories of these seeds that ran to the end."""
    return [r for r in (out / task / learner / f"seed{s}" for s in seeds) if (r / "done").is_file()]


def metrics(runs: list[Path], timesteps: int) -> list[dict[str, np.ndarray]]:
    """Each run's rounds until it has ``timesteps`` env steps (the round that reaches them
    included, as both sides run it): a longer run of the same configuration (a horizon run
    linked in as ours) is read at the benchmark's budget."""
    ms = [read_metrics(r) for r in runs]
    return [{k: v[:int(np.searchsorted(m["env_steps"], timesteps)) + 1] for k, v in m.items()} for m in ms]


def summarise(out: Path, tasks: list[str], learners: list[str], seeds: list[int], timesteps: int) -> dict:
    report: dict = {}
    for task in tasks:
        report[task] = {}
        for learner in learners:
            runs = finished(out, task, learner, seeds)
            if not runs:
                continue
            ms = metrics(runs, timesteps)
            entry = {"seeds": len(runs), "final": [final(m["mean_return"]) for m in ms],
                     "steps_per_s": [float(m["env_steps"][-1] / m["wall_time_s"][-1]) for m in ms],
                     "env_steps": int(ms[0]["env_steps"][-1])}
            entry.update(step_diagnostics(ms, DELTA))
            report[task][learner] = entry
    return report


def write_report(out: Path, report: dict) -> str:
    lines = ["| task | learner | seeds | env steps | final reward (mean +- std) | per seed | env steps/s | "
             "KL <= 1.5 delta | max KL | line-search tries | no step | critic EV (last 10%) | final norm theta |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for task, learners in report.items():
        for learner, e in learners.items():
            f = np.array(e["final"])
            sd = f.std(ddof=1) if len(f) > 1 else 0.0
            ours = "kl_max" in e
            extra = (f"{100 * e['kl_within_1.5delta']:.1f}% | {e['kl_max']:.3g} | {e['ls_tries_mean']:.2f} | "
                     f"{100 * e['no_step_share']:.1f}% | {e['explained_variance_final']:.2f} | "
                     f"{e['theta_norm_final']:.1f}" if ours else "- | - | - | - | - | -")
            lines.append(f"| {task} | {learner} | {e['seeds']} | {e['env_steps']:,} | {f.mean():.1f} +- {sd:.1f} | "
                         f"{', '.join(f'{x:.1f}' for x in f)} | {np.mean(e['steps_per_s']):,.0f} | {extra} |")
    text = "\n".join(lines)
    (out / "summary.md").write_text(text + "\n")
    (out / "summary.json").write_text(json.dumps(report, indent=1))
    return text


def plot(out: Path, tasks: list[str], learners: list[str], seeds: list[int], timesteps: int) -> list[Path]:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    paths = []
    for task in tasks:
        fig, axes = plt.subplots(1, 4, figsize=(19, 4))
        for learner in learners:
            runs = finished(out, task, learner, seeds)
            if not runs:
                continue
            ms = metrics(runs, timesteps)
            mean, lo, hi = band([reward_curve(m) for m in ms])
            x = ms[0]["env_steps"][:len(mean)]
            line, = axes[0].plot(x, mean, label=f"{learner} ({len(runs)} seeds)")
            axes[0].fill_between(x, lo, hi, color=line.get_color(), alpha=0.2)
            if "kl" in ms[0]:
                for m in ms:
                    axes[1].plot(m["env_steps"], m["kl"], color=line.get_color(), lw=0.5, alpha=0.6)
                    axes[2].plot(m["env_steps"], m["explained_variance"], color=line.get_color(), lw=0.5, alpha=0.6)
                    axes[3].plot(m["env_steps"], m["theta_norm"], color=line.get_color(), lw=1)
        axes[0].set(xlabel="env steps", ylabel="mean episode return (20-round mean)",
                    title=f"{task}: return (95% t-band over seeds)")
        axes[1].axhline(1.5 * DELTA, color="k", ls=":", lw=1)
        axes[1].set(xlabel="env steps", ylabel="measured KL of the step", yscale="log", title="KL per step (ours)")
        axes[2].set(xlabel="env steps", ylabel="explained variance", ylim=(-1, 1), title="critic (ours)")
        axes[3].set(xlabel="env steps", ylabel="||theta||", title="weight norm (ours)")
        for ax in axes:
            ax.grid(alpha=0.3)
        axes[0].legend(fontsize=8)
        fig.tight_layout()
        path = out / f"{task}.png"
        fig.savefig(path, dpi=110)
        plt.close(fig)
        paths.append(path)
    return paths


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--tasks", default="Swimmer-v4,Hopper-v4")
    p.add_argument("--seeds", default="0,1,2")
    p.add_argument("--timesteps", type=int, default=1_000_000)
    p.add_argument("--learners", default="admm,fednpg-cg,sb3-trpo")
    p.add_argument("--jobs", type=int, default=2)
    p.add_argument("--agents", type=int, default=1, help="N: a federation of N agents, sb3-contrib with N envs")
    p.add_argument("--out", default="runs/bench_learning")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="a setting for our learners (fednpg simulate --set); use its own --out")
    p.add_argument("--report-only", action="store_true")
    a = p.parse_args(argv)
    tasks, learners = a.tasks.split(","), a.learners.split(",")
    seeds = [int(s) for s in a.seeds.split(",")]
    unknown = sorted(lr for lr in learners if lr != "sb3-trpo" and (lr.split("+")[0] not in OURS or any(
        v not in VARIANTS for v in lr.split("+")[1:])))
    if unknown or min(a.jobs, a.timesteps, a.agents) < 1:
        print(f"bench_learning: error: learners are {', '.join((*OURS, 'sb3-trpo'))}, ours optionally with "
              f"+{' +'.join(VARIANTS)}; jobs, timesteps and agents "
              f"must be positive (got {unknown or ''} {a.jobs} {a.timesteps} {a.agents})", file=sys.stderr)
        return 2
    out = Path(a.out)
    if not a.report_only:
        if "sb3-trpo" in learners:
            ensure_bench_venv()
        # seed by seed, the sb3 runs (the slowest) first within a seed
        plan = [(t, lr, s) for s in seeds for lr in sorted(learners, key=lambda x: x != "sb3-trpo") for t in tasks]
        run_all(plan, a.timesteps, out, a.jobs, a.set, a.agents)
    report = summarise(out, tasks, learners, seeds, a.timesteps)
    print(write_report(out, report))
    for path in plot(out, tasks, learners, seeds, a.timesteps):
        print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
