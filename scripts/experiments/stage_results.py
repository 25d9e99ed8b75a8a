"""Stage a budget's runs in git, so that they outlive the machine they ran on.

    python scripts/experiments/stage_results.py [--budget horizon] [--out results]

Why: a session's machine keeps only what has landed on main, and the horizon set takes
several sessions; the runs' directories were once lost with a machine. This stages every
run's config.yaml and metrics.csv, each experiment's summaries, plots, configs and logs
(``git add``, under results/.gitignore), and, for a run still going, its newest resume
point and no other checkpoint: a complete run needs none, and one in progress needs only
the point it will continue from (about 5 MB in git for eight Swimmer agents). A fresh
checkout then resumes each run where the commit left it, bit for bit.

It stages; the commit is yours. It may run while run.py works: the point is chosen before
metrics.csv is added, and metrics.csv only grows, so the staged pair always resumes (the
rows past the point are run again, as after a kill).
"""
from __future__ import annotations

import subprocess
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
import run as xr  # noqa: E402  (the runner next to this script: budgets and default directories)

from fednpg.runs import read_config, rounds_done  # noqa: E402
from fednpg.simulate import latest_resume_point  # noqa: E402
from msgs_adapter.checks import ConfigError  # noqa: E402

ATTEMPTS = 3  # a point the runner replaces while it is being added is chosen again


def git(*args: str, cwd: Path) -> str:
    done = subprocess.run(["git", *args], cwd=cwd, capture_output=True, text=True)
    if done.returncode != 0:
        last = (done.stderr.strip().splitlines() or ["no message"])[-1]
        raise ConfigError(f"git {' '.join(args[:2])} failed: {last}")
    return done.stdout


def run_dirs(root: Path) -> list[Path]:
    """The run directories of every experiment, each once (a shared run's links are skipped)."""
    return sorted(p.parent for p in root.glob("*/*/config.yaml") if not p.parent.is_symlink())


def point_to_keep(run: Path) -> Path | None:
    """The resume point a fresh checkout continues from; none for a complete run."""
    if rounds_done(run) >= read_config(run).iterations:
        return None
    return latest_resume_point(run)


def stage_run(run: Path, top: Path) -> Path | None:
    """Track ``run``'s point to keep and untrack its other checkpoints; the point kept."""
    for _ in range(ATTEMPTS):
        point = point_to_keep(run)
        tracked = git("ls-files", "-z", "--", str(run / "checkpoints"), cwd=top).split("\0")
        stale = [f for f in tracked if f and (point is None or Path(top, f).parent != point)]
        if stale:
            git("rm", "-q", "--cached", "--", *stale, cwd=top)
        if point is None:
            return None
        try:
            git("add", "-f", "--", str(point), cwd=top)
            return point
        except ConfigError:
            if point.is_dir():
                raise
    raise ConfigError(f"{run}: its resume point kept changing while it was staged; run again")


def stage(root: Path) -> list[tuple[Path, Path | None]]:
    """Stage every run under ``root`` (its points first, then everything .gitignore admits)."""
    top = Path(git("rev-parse", "--show-toplevel", cwd=root).strip())
    kept = [(run, stage_run(run, top)) for run in run_dirs(root)]
    git("add", "-A", "--", str(root), cwd=top)
    return kept


def main(argv: list[str] | None = None) -> int:
    p = xr.OneLineParser(prog="stage_results.py", description=__doc__.splitlines()[0])
    p.add_argument("--budget", default="horizon", choices=xr.BUDGETS)
    p.add_argument("--out", help="root of the run directories (default: the budget's, as run.py's)")
    args = p.parse_args(argv)
    root = Path(args.out or xr.default_out(args.budget)) / args.budget
    try:
        if not root.is_dir():
            raise ConfigError(f"no runs under {root}")
        kept = stage(root)
    except ConfigError as err:
        print(f"stage_results.py: error: {err}", file=sys.stderr)
        return 2
    going = [(r, p) for r, p in kept if rounds_done(r) < read_config(r).iterations]
    print(f"staged {len(kept)} run(s) under {root}: {len(kept) - len(going)} complete, {len(going)} still going")
    for run, point in going:
        where = f"resumes from {point.name}" if point else "has no resume point yet: starts again from round 0"
        print(f"    {run.relative_to(root)} {where}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
