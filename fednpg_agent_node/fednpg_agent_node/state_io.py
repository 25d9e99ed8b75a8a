"""An agent's learner state on disk, so a stopped run resumes bit for bit.

Each component gives its state as a nested dict whose leaves are numpy arrays or JSON
values (RNG states, counters, None); ``save`` writes it as one .npz (arrays by their
``a/b/c`` path, everything else as one JSON member), through a temp file and a rename,
so a crash never leaves half a file. No pickle, except MuJoCo's own pickling of the env's
MjData inside it (``rollout.Sampler.state``): load only checkpoints you wrote.
"""
from __future__ import annotations

import json
import zipfile
import zlib
from pathlib import Path
from typing import Any

import numpy as np

from fednpg_server_node.checkpoint import atomic_savez, rounds, set_aside

META = "info"  # the JSON member (checkpoint.atomic_savez)
LEGACY_META = "__json__"  # its name before 644cd9a, so states written then still load


class StateError(ValueError):
    """An agent state file that cannot be used; the message is one line."""


def _flatten(obj: Any, path: str, arrays: dict[str, np.ndarray], meta: dict[str, Any]) -> None:
    if isinstance(obj, np.ndarray):
        arrays[path] = obj
    elif isinstance(obj, dict) and obj and all(isinstance(k, str) and "/" not in k for k in obj):
        for k, v in obj.items():
            _flatten(v, f"{path}/{k}" if path else k, arrays, meta)
    else:
        meta[path] = obj


def _set(tree: dict, path: str, value: Any) -> None:
    *parents, leaf = path.split("/")
    for p in parents:
        tree = tree.setdefault(p, {})
    tree[leaf] = value


def save(path: str | Path, state: dict[str, Any]) -> Path:
    arrays: dict[str, np.ndarray] = {}
    meta: dict[str, Any] = {}
    _flatten(state, "", arrays, meta)
    return atomic_savez(path, arrays, meta, compress=True)  # 2.4x: the resume points go to git


def load(path: str | Path) -> dict[str, Any]:
    try:
        with np.load(path) as z:
            tree: dict[str, Any] = {}
            meta = META if META in z.files or LEGACY_META not in z.files else LEGACY_META
            for key, value in json.loads(z[meta].tobytes().decode()).items():
                _set(tree, key, value)
            for key in z.files:
                if key != meta:
                    _set(tree, key, z[key])
    except (OSError, EOFError, zipfile.BadZipFile, zlib.error, NotImplementedError, KeyError, ValueError,
            TypeError) as err:
        raise StateError(f"cannot read agent state {path}: {err!r}") from None
    return tree


class StateRing:
    """A ROS agent's state after its latest reply of each round (``round_K.npz``), newest few
    kept: a restarted agent continues from the newest round before the broadcast it next
    hears, which is the server's own resume point whether it crashed too or not."""

    def __init__(self, directory: str | Path, keep: int = 3):
        self.dir, self.keep = Path(directory), keep

    def save(self, rnd: int, state: dict[str, Any]) -> Path:
        """Rounds after ``rnd`` are another branch (its server restarted from an older state): set aside."""
        set_aside(self.dir, rnd)
        path = save(self.dir / f"round_{rnd:06d}.npz", state)
        for old in sorted(self.dir.glob("round_*.npz"))[:-self.keep]:
            old.unlink(missing_ok=True)
        return path

    def before(self, rnd: int) -> list[tuple[int, Path]]:
        """The saved states of rounds before ``rnd``, newest first (an older one if a newer is bad)."""
        return [(k, p) for k, p in reversed(rounds(self.dir)) if k < rnd]
