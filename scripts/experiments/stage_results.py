"""Stage a budget's runs in git, so that they outlive the machine they ran on.

    python scripts/experiments/stage_results.py [--budget horizon] [--out results]

Why: a session's machine keeps only what has landed on main, and the horizon set takes
several sessions; the runs' directories were once lost with a machine. This stages every
run's config.yaml, metrics.csv and log and each experiment's summaries, plots and configs
(under results/.gitignore), and, for a run still going, its newest resume point and no other
checkpoint: one in progress needs only the point it will continue from (about 4.5 MB for
eight Swimmer agents, and each commit of a new one stays in the history: stage running runs
at a session's end), and a complete run none. A fresh checkout then resumes each run
where the commit left it. A run whose point is over POINT_LIMIT_MIB (Humanoid's, 354 MB) is
held back, nothing of it (nor its log) staged: such runs must end within the session they start in.

Commit results through this script only. The runner deletes a point once two newer ones
exist, so a plain ``git add -A`` would commit a run's metrics without the point it resumes
from; the points staged here are marked skip-worktree, which keeps such a deletion out of
the index. The script may run while run.py works: each run's point is chosen and staged
before its metrics.csv, a resume drops the rows past its point, and the index is checked
afterwards (the point whole, and not past the staged metrics.csv).
"""
from __future__ import annotations

import subprocess
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
import run as xr  # noqa: E402  (the runner next to this script: budgets and default directories)

from fednpg.runs import read_config, rounds_done  # noqa: E402
from fednpg.simulate import latest_resume_point, point_round  # noqa: E402
from fednpg_server_node.run_log import parse_rows  # noqa: E402
from msgs_adapter.checks import ConfigError  # noqa: E402

ATTEMPTS = 3  # a point the runner replaces while it is being staged is chosen again
# A resume point larger than this is not committed: each commit of one stays in the history for
# good, and a submission's diff is capped at 256 MiB. Eight Swimmer agents' point is 4.5 MB;
# eight Humanoid agents' is 354 MB, so Humanoid's runs must end within the session they start in.
POINT_LIMIT_MIB = 64


class TooLarge(ConfigError):
    """A run still going whose resume point is too large to commit: it is held back, not failed."""


class Git:
    """git in the repository holding ``where``, paths given absolute and taken literally."""

    def __init__(self, where: Path):
        self.top = Path(self("rev-parse", "--show-toplevel", cwd=where).strip()).resolve()

    def __call__(self, *args: str, cwd: Path | None = None, check: bool = True) -> str:
        done = subprocess.run(["git", "--literal-pathspecs", *args], cwd=cwd or self.top, capture_output=True,
                              text=True)
        if check and done.returncode != 0:
            lines = done.stderr.strip().splitlines() or ["no message"]
            why = next((x for x in lines if x.startswith(("fatal:", "error:"))), lines[0])
            raise ConfigError(f"git {args[0]} failed: {why}")
        return done.stdout

    def tracked(self, path: Path) -> list[Path]:
        return [self.top / f for f in self("ls-files", "-z", "--", str(path)).split("\0") if f]

    def ignored(self, path: Path) -> bool:
        return subprocess.run(["git", "check-ignore", "-q", "--", str(path)], cwd=self.top).returncode == 0

    def staged_text(self, path: Path) -> str:
        return self("show", f":{path.relative_to(self.top)}", check=False)


def run_dirs(root: Path) -> list[Path]:
    """The run directories of every experiment, each once (a shared run's links are skipped)."""
    return sorted(p.parent for p in root.glob("*/*/config.yaml") if not p.parent.is_symlink())


def point_files(point: Path, agents: int) -> set[Path]:
    return {point / "server.npz", *(point / f"agent_{i}.npz" for i in range(agents))}


def index_problem(git: Git, run: Path, point: Path | None, agents: int) -> str | None:
    """Why the index would not resume ``run`` from ``point`` (None: it would)."""
    tracked = set(git.tracked(run / "checkpoints"))
    if point is None:
        return f"checkpoints still tracked: {sorted(tracked)[0]}" if tracked else None
    if tracked != point_files(point, agents):
        return f"the index holds {len(tracked)} checkpoint file(s), not the {agents + 1} of {point.name}"
    rows = parse_rows(git.staged_text(run / "metrics.csv"))[1]
    staged = int(rows[-1]["round"]) if rows else 0
    if point_round(point) > staged:
        return f"{point.name} is past the staged metrics.csv (round {staged})"
    return None


def stage_run(git: Git, run: Path) -> Path | None:
    """Track ``run``'s files and the one point it resumes from; the point (None: complete or none yet)."""
    cfg = read_config(run)
    for _ in range(ATTEMPTS):
        point = None if rounds_done(run) >= cfg.iterations else latest_resume_point(run)
        keep = point_files(point, cfg.agents) if point else set()
        size = sum(f.stat().st_size for f in keep if f.is_file()) / 2**20
        if size > POINT_LIMIT_MIB:
            raise TooLarge(f"its resume point {point.name} is {size:.0f} MiB, over the {POINT_LIMIT_MIB} MiB a "
                           f"commit may carry: let it end within a session")
        tracked = set(git.tracked(run / "checkpoints"))
        stale = sorted(tracked - keep)
        if stale:
            git("rm", "-q", "--cached", "--sparse", "--", *map(str, stale))
        new = sorted(str(f) for f in keep - tracked if f.is_file())  # what stays tracked is all in keep
        if new:
            git("add", "-f", "--", *new)
            git("update-index", "--skip-worktree", "--", *new)  # the runner's deletion stays out of the index
        git("add", "-A", "--", str(run))  # metrics.csv after the point: the pair resumes
        problem = index_problem(git, run, point, cfg.agents)
        if problem is None:
            return point
    raise ConfigError(f"{problem}, {ATTEMPTS} times; its last commit's state is kept in the index")


def stage(root: Path) -> tuple[list[tuple[Path, Path | None]], list[str], list[str]]:
    """Stage every run under ``root``, then the experiments' own files; (run, point) staged, the runs
    skipped (a failure), and the runs held back (a point too large to commit)."""
    git = Git(root)
    if git.ignored(root):
        raise ConfigError(f"{root} is ignored by git: only a tracked tree (results/) is staged")
    kept, skipped, held = [], {}, {}
    for run in run_dirs(root):
        try:
            kept.append((run, stage_run(git, run)))
        except TooLarge as err:
            held[run] = f"{run.relative_to(root)}: {err}"
        except ConfigError as err:  # e.g. a config.yaml half-written by a run starting now
            skipped[run] = f"{run.relative_to(root)}: {err}"
    git("add", "-A", "--", str(root))  # the points are skip-worktree: a rotated one stays staged
    for run in [*skipped, *held]:  # back to its last commit's state, which resumes; its log too
        git("reset", "-q", "--", str(run), str(xr.log_file(run)), check=False)
    return kept, list(skipped.values()), list(held.values())


def main(argv: list[str] | None = None) -> int:
    p = xr.OneLineParser(prog="stage_results.py", description=__doc__.splitlines()[0])
    p.add_argument("--budget", default="horizon", choices=xr.BUDGETS)
    p.add_argument("--out", help="root of the run directories (default: the budget's, as run.py's)")
    args = p.parse_args(argv)
    root = (Path(args.out or xr.default_out(args.budget)) / args.budget).resolve()
    try:
        if not root.is_dir():
            raise ConfigError(f"no runs under {root}")
        kept, skipped, held = stage(root)
        going = [(r, pt) for r, pt in kept if rounds_done(r) < read_config(r).iterations]
    except ConfigError as err:
        print(f"stage_results.py: error: {err}", file=sys.stderr)
        return 2
    print(f"staged {len(kept)} run(s) under {root}: {len(kept) - len(going)} complete, {len(going)} still going")
    for run, point in going:
        where = f"resumes from {point.name}" if point else "has no resume point yet: starts again from round 0"
        print(f"    {run.relative_to(root)} {where}")
    for line in held:
        print(f"    not staged, held back: {line}")
    for line in skipped:
        print(f"stage_results.py: not staged: {line}", file=sys.stderr)
    return 1 if skipped else 0


if __name__ == "__main__":
    sys.exit(main())
