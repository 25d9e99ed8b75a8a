"""Runs staged in git outlive their machine: a fresh clone resumes them bit for bit."""
from __future__ import annotations

import csv
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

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
    files = git(repo, "ls-files", "--", f"results/horizon/exp/{run}/checkpoints").split()
    return {str(Path(f).relative_to(f"results/horizon/exp/{run}/checkpoints/resume")) for f in files}


def point(rnd: int) -> set[str]:
    return {f"round_{rnd:06d}/{f}" for f in ("server.npz", "agent_0.npz", "agent_1.npz")}


@pytest.fixture
def repo(tmp_path: Path, monkeypatch) -> Path:
    """A repository with the project's results/.gitignore, its runs staged from the repository's root."""
    repo = tmp_path / "repo"
    git(tmp_path, "init", "-q", str(repo))
    (repo / "results").mkdir()
    shutil.copy(REPO / "results" / ".gitignore", repo / "results" / ".gitignore")
    monkeypatch.chdir(repo)  # the documented invocation: relative paths, from the top
    return repo


def test_a_fresh_clone_resumes_the_staged_runs_where_they_stood(tmp_path, repo):
    runs = repo / "results" / "horizon" / "exp"
    simulate(from_dict({**SMALL, "iterations": 10}), tmp_path / "straight", progress=False)
    simulate(from_dict({**SMALL, "iterations": 4}), runs / "done", progress=False)
    simulate(from_dict({**SMALL, "iterations": 4}), runs / "going", progress=False)
    rewrite_settings(runs / "going", from_dict({**SMALL, "iterations": 10}))  # 4 of 10 rounds: still going

    assert stage_results.main([]) == 0
    assert checkpoints_tracked(repo, "done") == set()
    assert checkpoints_tracked(repo, "going") == point(4)
    assert not [f for f in git(repo, "ls-files", "--cached").split() if f.endswith(".lock")]  # locks stay local
    git(repo, "commit", "-q", "-m", "4 of 10")

    # on to round 8; the runner rotates the staged point away, and a plain `git add -A` keeps it
    assert main(["simulate", "--resume", "--out", str(runs / "going"), "--iterations", "8", "--quiet"]) == 0
    rewrite_settings(runs / "going", from_dict({**SMALL, "iterations": 10}))
    assert not (runs / "going" / "checkpoints" / "resume" / "round_000004").exists()
    git(repo, "add", "-A")
    assert checkpoints_tracked(repo, "going") == point(4)
    # a kill before round 8's point: metrics.csv runs two rounds past the newest point
    shutil.rmtree(runs / "going" / "checkpoints" / "resume" / "round_000008")
    assert stage_results.main([]) == 0
    assert checkpoints_tracked(repo, "going") == point(6)
    git(repo, "commit", "-q", "-m", "8 of 10, resumable from 6")

    clone = tmp_path / "clone"
    git(tmp_path, "clone", "-q", str(repo), str(clone))
    going = clone / "results" / "horizon" / "exp" / "going"
    assert len(rows(going)) == 8 and not (going / "checkpoints" / "round_000008.npz").exists()
    assert main(["simulate", "--resume", "--out", str(going), "--quiet"]) == 0
    assert rows(going) == rows(tmp_path / "straight")


def test_a_torn_point_leaves_the_last_commit_staged(repo):
    runs = repo / "results" / "horizon" / "exp"
    simulate(from_dict({**SMALL, "iterations": 4}), runs / "going", progress=False)
    rewrite_settings(runs / "going", from_dict({**SMALL, "iterations": 10}))
    assert stage_results.main([]) == 0
    git(repo, "commit", "-q", "-m", "4 of 10")
    assert main(["simulate", "--resume", "--out", str(runs / "going"), "--iterations", "6", "--quiet"]) == 0
    rewrite_settings(runs / "going", from_dict({**SMALL, "iterations": 10}))
    (runs / "going" / "checkpoints" / "resume" / "round_000006" / "agent_1.npz").unlink()  # mid-rotation
    assert stage_results.main([]) == 1
    assert checkpoints_tracked(repo, "going") == point(4)
    assert git(repo, "diff", "--cached", "--name-only") == ""  # metrics.csv too: the pair resumes


def test_a_point_too_large_to_commit_holds_its_run_back_and_stages_the_rest(repo, capsys, monkeypatch):
    runs = repo / "results" / "horizon" / "exp"
    simulate(from_dict({**SMALL, "iterations": 4}), runs / "done", progress=False)
    simulate(from_dict({**SMALL, "iterations": 4}), runs / "going", progress=False)
    rewrite_settings(runs / "going", from_dict({**SMALL, "iterations": 10}))
    (runs / "logs").mkdir()
    (runs / "logs" / "going.log").write_text("round    4/10\n")  # the runner's progress log, beside the run
    size = sum(f.stat().st_size for f in (runs / "going" / "checkpoints" / "resume" / "round_000004").iterdir())
    monkeypatch.setattr(stage_results, "POINT_LIMIT_MIB", size / 2**20 * 0.9)
    assert stage_results.main([]) == 0  # a held-back run is the rule working, not a failure
    out = capsys.readouterr().out
    assert "not staged, held back: exp/going: its resume point round_000004 is " in out and "let it end" in out
    staged = git(repo, "diff", "--cached", "--name-only").split()
    assert "results/horizon/exp/done/metrics.csv" in staged and not any("going" in f for f in staged), staged
    monkeypatch.setattr(stage_results, "POINT_LIMIT_MIB", size / 2**20 * 1.1)
    assert stage_results.main([]) == 0
    assert checkpoints_tracked(repo, "going") == point(4)


def test_an_untracked_tree_is_refused(repo, capsys):
    (repo / ".gitignore").write_text("runs/\n")
    (repo / "runs" / "experiments" / "cpu").mkdir(parents=True)
    assert stage_results.main(["--budget", "cpu"]) == 2
    assert "is ignored by git" in capsys.readouterr().err


def test_only_the_horizon_budget_unchanged_goes_to_the_tracked_tree():
    assert xr.default_out("horizon") == "results"
    assert xr.default_out("horizon", {"iterations": 2}) == "runs/experiments"  # a smoke run is never tracked
    assert xr.default_out("cpu") == "runs/experiments"
