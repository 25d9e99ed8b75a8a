"""Runs staged in git outlive their machine: a fresh clone resumes them bit for bit."""
from __future__ import annotations

import csv
import shutil
import subprocess
import sys
from pathlib import Path

from fednpg.cli import main
from fednpg.config import from_dict
from fednpg.runs import rewrite_settings
from fednpg.simulate import simulate

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "scripts" / "experiments"))
import run as xr  # noqa: E402
import stage_results  # noqa: E402

REPO = Path(__file__).resolve().parents[1]
SMALL = {"env": "Swimmer-v4", "agents": 2, "steps": 300, "hidden": [16, 16], "keep_checkpoints": 2,
         "checkpoint_every": 2}


def git(repo: Path, *args: str) -> str:
    return subprocess.run(["git", "-c", "user.name=t", "-c", "user.email=t@t", *args], cwd=repo, check=True,
                          capture_output=True, text=True).stdout


def rows(run: Path) -> list[dict]:
    with open(run / "metrics.csv") as f:
        return [{k: v for k, v in r.items() if k != "wall_time_s"} for r in csv.DictReader(f)]


def checkpoints_tracked(repo: Path, run: str) -> set[str]:
    return {Path(f).parent.name for f in git(repo, "ls-files", "--", f"results/horizon/exp/{run}/checkpoints").split()}


def test_a_fresh_clone_resumes_the_staged_runs_where_they_stood(tmp_path):
    repo = tmp_path / "repo"
    runs = repo / "results" / "horizon" / "exp"
    git(tmp_path, "init", "-q", str(repo))
    (repo / "results").mkdir()
    shutil.copy(REPO / "results" / ".gitignore", repo / "results" / ".gitignore")
    simulate(from_dict({**SMALL, "iterations": 8}), tmp_path / "straight", progress=False)
    simulate(from_dict({**SMALL, "iterations": 4}), runs / "done", progress=False)
    simulate(from_dict({**SMALL, "iterations": 4}), runs / "going", progress=False)
    rewrite_settings(runs / "going", from_dict({**SMALL, "iterations": 8}))  # 4 of 8 rounds: still going

    assert stage_results.main(["--out", str(repo / "results")]) == 0
    assert checkpoints_tracked(repo, "done") == set()
    assert checkpoints_tracked(repo, "going") == {"round_000004"}
    git(repo, "commit", "-q", "-m", "4 of 8")

    # on: two rounds more, then staged again; the older point leaves the index, not the disk
    assert main(["simulate", "--resume", "--out", str(runs / "going"), "--iterations", "6", "--quiet"]) == 0
    rewrite_settings(runs / "going", from_dict({**SMALL, "iterations": 8}))
    assert stage_results.main(["--out", str(repo / "results")]) == 0
    assert checkpoints_tracked(repo, "going") == {"round_000006"}
    assert (runs / "going" / "checkpoints" / "resume" / "round_000004").is_dir()
    git(repo, "commit", "-q", "-m", "6 of 8")

    clone = tmp_path / "clone"
    git(tmp_path, "clone", "-q", str(repo), str(clone))
    going = clone / "results" / "horizon" / "exp" / "going"
    assert not (going / "checkpoints" / "round_000006.npz").exists()  # server checkpoints stay behind
    assert main(["simulate", "--resume", "--out", str(going), "--quiet"]) == 0
    assert rows(going) == rows(tmp_path / "straight")


def test_only_the_horizon_budget_unchanged_goes_to_the_tracked_tree():
    assert xr.default_out("horizon") == "results"
    assert xr.default_out("horizon", {"iterations": 2}) == "runs/experiments"  # a smoke run is never tracked
    assert xr.default_out("cpu") == "runs/experiments"
