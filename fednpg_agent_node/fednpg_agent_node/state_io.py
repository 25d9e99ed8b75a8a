"""An agent's learner state on disk, so a stopped run resumes bit for bit.

Each component gives its state as a nested dict whose leaves are numpy arrays or JSON
values (RNG states, counters, None); ``save`` writes it as one .npz (arrays by their
``a/b/c`` path, everything else as one JSON member), through a temp file and a rename,
so a crash never leaves half a file. No pickle, except MuJoCo's own pickling of the env's
MjData inside it (``rollout.Sampler.state``): load only checkpoints you wrote.
"""
from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

import numpy as np

META = "__json__"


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
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    arrays: dict[str, np.ndarray] = {}
    meta: dict[str, Any] = {}
    _flatten(state, "", arrays, meta)
    tmp = path.with_name(path.name + ".tmp")
    with open(tmp, "wb") as f:
        np.savez(f, **arrays, **{META: np.frombuffer(json.dumps(meta).encode(), dtype=np.uint8)})
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)
    return path


def load(path: str | Path) -> dict[str, Any]:
    try:
        with np.load(path) as z:
            tree: dict[str, Any] = {}
            for key, value in json.loads(z[META].tobytes().decode()).items():
                _set(tree, key, value)
            for key in z.files:
                if key != META:
                    _set(tree, key, z[key])
    except (OSError, KeyError, ValueError, TypeError) as err:
        raise StateError(f"cannot read agent state {path}: {err!r}") from None
    return tree
