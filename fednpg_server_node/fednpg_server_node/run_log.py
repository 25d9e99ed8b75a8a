"""What a federation leaves per round: a metrics.csv row, a checkpoint, a progress line.

Shared by the in-process simulator and the ROS server node, so both write the same files.
"""
from __future__ import annotations

import csv
import io
import math
import sys
import time
from pathlib import Path
from typing import IO

import numpy as np

from msgs_adapter.dir_lock import hold

from . import checkpoint
from .server import FedServer, RoundResult

COLUMNS = ["round", "wall_time_s", "env_steps", "mean_return", "episodes", "participants",
           "uplink_bytes_per_agent", "downlink_bytes", "step_norm", "alpha", "kl", "kl_round", "gain",
           "ls_tries", "ls_fraction", "explained_variance", "theta_norm", "policy_std", "saturation",
           "cg_iterations", "rejected", "skipped"]


def complete_rows(path: str | Path) -> tuple[list[str], list[dict]]:
    """metrics.csv's header and complete rows ([] and [] if there is none): a process killed
    mid-write leaves a torn last line, which does not count."""
    try:
        text = Path(path).read_text()
    except FileNotFoundError:
        return [], []
    return parse_rows(text)


def parse_rows(text: str) -> tuple[list[str], list[dict]]:
    """``complete_rows`` of metrics.csv's text (as git holds it, for one)."""
    reader = csv.DictReader(io.StringIO(text[:text.rfind("\n") + 1]))
    rows = [r for r in reader if None not in r.values() and None not in r]
    return list(reader.fieldnames or []), rows


SERVER_LOCK = ".server.lock"


def server_lock(run_dir: Path) -> IO[str]:
    """Held by the one process that writes ``run_dir``'s metrics.csv and checkpoints: a server
    node, or the simulator (the server of its in-process federation). A second would rewrite
    metrics.csv under the first, whose rows would then go to an unlinked file."""
    return hold(run_dir / SERVER_LOCK, f"{run_dir} has another server writing its metrics and checkpoints (it "
                                       f"holds {run_dir / SERVER_LOCK}): stop it, or give this one another run "
                                       f"directory")


class RunRecorder:
    """Appends one metrics row per round and keeps the newest server checkpoints.

    ``kl`` is the mean KL of the step of round ``kl_round``, measured on the batches that
    step was computed from: this round's under the line search; under the paper's step the
    next broadcast's participants measure it, so it is the previous round's (and only
    agents that took part in that round report it).
    """

    def __init__(self, out: str | Path, keep_checkpoints: int, meta: dict, append: bool = False,
                 upto: int | None = None):
        """``append``: continue an earlier run's metrics.csv, keeping its rows up to round
        ``upto`` (those after it are run again from the resume point, and their checkpoints
        are set aside: ``checkpoint.set_aside``)."""
        self.out = Path(out)
        self.keep, self.meta = keep_checkpoints, meta
        self.act_dim = int(meta.get("act_dim", 0))  # 0: a checkpoint from before it was recorded
        (self.out / "checkpoints").mkdir(parents=True, exist_ok=True)
        if append and upto is not None:
            checkpoint.set_aside(self.out / "checkpoints", upto)
        path = self.out / "metrics.csv"
        previous = []
        if append:
            previous = [r for r in complete_rows(path)[1] if upto is None or int(r["round"]) <= upto]
        if previous:  # rewritten under today's columns, without a torn line or the rows to run again
            tmp = path.with_name(path.name + ".tmp")
            with open(tmp, "w", newline="") as f:
                w = csv.DictWriter(f, COLUMNS, restval="", extrasaction="ignore")
                w.writeheader()
                w.writerows(previous)
            tmp.replace(path)
        self._file = open(path, "a" if previous else "w", newline="")
        self._csv = csv.writer(self._file)
        if not previous:
            self._csv.writerow(COLUMNS)
            self._file.flush()
        self.t0 = time.perf_counter() - (float(previous[-1]["wall_time_s"]) if previous else 0.0)
        self.total_steps = int(previous[-1]["env_steps"]) if previous else 0

    def record(self, res: RoundResult, server: FedServer) -> dict:
        self.total_steps += res.env_steps
        up = sum(res.uplink_bytes.values()) / max(len(res.uplink_bytes), 1)
        row = {
            "round": res.round, "wall_time_s": round(time.perf_counter() - self.t0, 3),
            "env_steps": self.total_steps, "mean_return": _num(res.mean_return), "episodes": res.episodes,
            "participants": len(res.participants), "uplink_bytes_per_agent": int(up),
            "downlink_bytes": res.downlink_bytes, "step_norm": repr(res.step_norm), "alpha": repr(res.alpha),
            "kl": _num(res.kl), "kl_round": res.kl_round if math.isfinite(res.kl) else "",
            "gain": _num(res.gain), "ls_tries": res.ls_tries, "ls_fraction": _num(res.ls_fraction),
            "explained_variance": _num(res.explained_variance), "theta_norm": repr(float(np.linalg.norm(res.theta))),
            "policy_std": repr(float(np.exp(res.theta[-self.act_dim:]).mean())) if self.act_dim else "",
            "saturation": _num(res.saturation), "cg_iterations": res.cg_iterations,
            "rejected": sum(server.state.rejected.values()), "skipped": res.skipped,
        }
        self._csv.writerow([row[c] for c in COLUMNS])
        self._file.flush()
        ckdir = self.out / "checkpoints"
        checkpoint.save(checkpoint.path_for(ckdir, res.round), server.state, self.meta)
        if self.keep:
            for old in sorted(ckdir.glob("round_*.npz"))[:-self.keep]:
                old.unlink()
        return row

    def close(self) -> None:
        self._file.close()


def _num(x: float) -> str:
    return "" if math.isnan(x) else repr(x)


class Progress:
    """One line per round on stderr: round, return, bytes, time per round, time left.

    ``start`` is the round a resumed run continues from: the time per round is of the rounds
    run since."""

    def __init__(self, total: int, stream=None, start: int = 0):
        self.total, self.stream, self.start = total, stream or sys.stderr, start
        self.t0 = time.perf_counter()

    def show(self, row: dict) -> None:
        print(self.line(row), file=self.stream, flush=True)

    def line(self, row: dict) -> str:
        k = int(row["round"])
        el = time.perf_counter() - self.t0
        done = max(k - self.start, 1)
        left = el / done * (self.total - k)
        ret = row["mean_return"]
        ret_s = f"{float(ret):9.2f}" if ret != "" else "      n/a"
        return (f"round {k:>4}/{self.total}  return {ret_s}  uplink {_bytes(float(row['uplink_bytes_per_agent']))}/agent"
                f"  {el / done:6.2f} s/round  left {_clock(left)}")


def _bytes(n: float) -> str:
    for unit in ("B", "kB", "MB", "GB"):
        if abs(n) < 1000 or unit == "GB":
            return f"{n:7.1f} {unit}"
        n /= 1000.0
    return f"{n} B"


def _clock(s: float) -> str:
    s = int(s)
    return f"{s // 3600}:{s % 3600 // 60:02d}:{s % 60:02d}"
