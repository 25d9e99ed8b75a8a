"""config.yaml of a run directory (DESIGN.md section 5); metrics and checkpoints are the
server's (fednpg_server_node.run_log), shared by the simulator and the ROS server node."""
from __future__ import annotations

import re
from collections.abc import Callable
from contextlib import AbstractContextManager
from pathlib import Path

import yaml

from fednpg_server_node.checkpoint import CheckpointError
from fednpg_server_node.run_log import complete_rows
from msgs_adapter.checks import ConfigError
from msgs_adapter.dir_lock import exclusive
from msgs_adapter.mcap_io import log_home
from msgs_adapter.signing import Verifier

from .config import RunConfig, from_saved, load_yaml, versions


def run_dir_lock(out: Path) -> AbstractContextManager[int]:
    """Hold the run directory ``out`` (creating it): two simulators or launchers in one
    directory, say a runner started twice, would interleave two runs' metrics and resume points."""
    return exclusive(out / ".lock", f"{out} is in use by another fednpg process (it holds {out / '.lock'}): "
                                    f"wait for it to end or stop it")


def write_config(out: Path, cfg: RunConfig, extra: dict | None = None) -> None:
    """Create the run directory with its config.yaml; refuse to overwrite an earlier run."""
    if (out / "metrics.csv").exists():
        raise ConfigError(f"{out} already holds a run (metrics.csv): choose another --out or remove it")
    out.mkdir(parents=True, exist_ok=True)
    doc = {"settings": cfg.to_dict(), "versions": versions(), **(extra or {})}
    (out / "config.yaml").write_text(yaml.safe_dump(doc, sort_keys=False))


# What decides a run's numbers: a resume under another of these is not known to be bit for bit.
NUMERIC_DEPENDENCIES = ("cpu", "cpu_id", "cpu_kernels", "torch", "gymnasium", "mujoco", "mujoco-core", "numpy")


def version_drift(run: str | Path) -> list[str]:
    """``mujoco 4.0.1 -> 4.1.0`` for each numeric dependency that differs from the run's start."""
    then = load_yaml(Path(run) / "config.yaml").get("versions") or {}
    now = versions()
    return [f"{p} {then[p]} -> {now.get(p, 'missing')}" for p in NUMERIC_DEPENDENCIES
            if p in then and then[p] != now.get(p)]


def extend_settings(out: Path, cfg: RunConfig) -> None:
    """A resumed run given another --iterations: its config.yaml says so. Called with the run's
    lock held, so a refused second process changes nothing."""
    if read_config(out).iterations != cfg.iterations:
        rewrite_settings(out, cfg)


def rewrite_settings(out: Path, cfg: RunConfig) -> None:
    """Replace a run's settings (a resumed run extended to more rounds), keeping the rest."""
    _update_config(out, lambda doc: doc.update(settings=cfg.to_dict()))


def note_launch(out: Path, start_round: int, workers: int) -> None:
    """Add to config.yaml's ``launches`` the round a session of the run starts from and its agent
    worker processes: with metrics.csv's wall times, what the run cost in core time."""
    def add(doc: dict) -> None:
        launches = doc.get("launches") or []
        if not isinstance(launches, list):
            raise ConfigError(f"{out / 'config.yaml'}: launches must be a list of {{round, workers}}, "
                              f"got {type(launches).__name__}")
        doc["launches"] = [*launches, {"round": int(start_round), "workers": int(workers)}]
    _update_config(out, add)


def _update_config(out: Path, change: Callable[[dict], None]) -> None:
    """Change config.yaml's document in place, written whole or not at all."""
    path = out / "config.yaml"
    doc = load_yaml(path)
    change(doc)
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(yaml.safe_dump(doc, sort_keys=False))
    tmp.replace(path)


def run_id(run: str | Path) -> str:
    """The run id in a run's config.yaml ("" for a simulator run, or one from before run ids)."""
    path = Path(run) / "config.yaml"
    doc = load_yaml(path) if path.is_file() else {}
    return str(doc.get("run_id", ""))


def read_config(run: str | Path) -> RunConfig:
    path = Path(run) / "config.yaml"
    if not path.is_file():
        raise ConfigError(f"{run} is not a run directory (no config.yaml)")
    doc = load_yaml(path)
    if not isinstance(doc.get("settings"), dict):
        raise ConfigError(f"{path} is not a run's config.yaml (no settings)")
    return from_saved(doc["settings"])


def server_checkpoint(run: str | Path, rnd: int | None = None) -> Path:
    """The run's server checkpoint of round ``rnd``, by default its newest."""
    found = {int(m[1]): p for p in (Path(run) / "checkpoints").glob("round_*.npz")
             if (m := re.fullmatch(r"round_(\d+)\.npz", p.name))}
    if not found:
        raise CheckpointError(f"{run} has no checkpoints (checkpoints/round_*.npz)")
    if rnd is None:
        return found[max(found)]
    if rnd not in found:
        raise CheckpointError(f"{run} has no checkpoint of round {rnd}; it has round(s) {_spans(sorted(found))}")
    return found[rnd]


def export_dir(run: str | Path, rnd: int) -> Path:
    """Where ``fednpg export`` puts round ``rnd``'s policy by default (run.py: each complete run's last)."""
    return Path(run) / "export" / f"round_{rnd:06d}"


def exported_rounds(run: str | Path) -> list[int]:
    """The rounds with an export (its policy.json) under ``RUN/export``, ascending."""
    found = []
    for p in (Path(run) / "export").glob("round_*/policy.json"):
        m = re.fullmatch(r"round_(\d+)", p.parent.name)
        if m and export_dir(run, int(m[1])) == p.parent:
            found.append(int(m[1]))
    return sorted(found)


def _spans(nums: list[int]) -> str:
    """``1-3, 5``: every round of a run that kept all its checkpoints fits one line."""
    spans: list[list[int]] = []
    for n in nums:
        if spans and n == spans[-1][1] + 1:
            spans[-1][1] = n
        else:
            spans.append([n, n])
    return ", ".join(f"{a}-{b}" if b > a else f"{a}" for a, b in spans)


def rounds_done(run: str | Path) -> int:
    """The last round of metrics.csv's complete rows, 0 without any."""
    rows = complete_rows(Path(run) / "metrics.csv")[1]
    return int(rows[-1]["round"]) if rows else 0


def load_verifier(log: str | Path, keys: str | None) -> Verifier | None:
    """The fleet's public keys: ``keys``, or the run directory's ``keys/``; with the run's id, so
    a message of another run signed with the same keys is named as such."""
    path = Path(keys) if keys else log_home(log) / "keys"
    if not keys and not path.is_dir():
        return None
    return Verifier.load(path, run=run_id(log_home(log)))
