"""Server checkpoints: one .npz per round, written atomically so a crash never loses the last one."""
from __future__ import annotations

import json
import os
import zipfile
import zlib
from collections import Counter
from pathlib import Path

import numpy as np

from msgs_adapter.moments import Moments

from .server import ServerState


ABANDONED = "abandoned"  # where set_aside moves the rounds of a branch a restart left


class CheckpointError(ValueError):
    """A checkpoint that cannot be used; the message is one line."""


def atomic_savez(path: str | Path, arrays: dict[str, np.ndarray], info: dict, compress: bool = False) -> Path:
    """``arrays`` and ``info`` (as JSON, member ``info``) in one .npz, written to a temp file,
    synced and renamed: a crash leaves the old file or the new one, never half of one.
    ``compress`` only where it pays: float64 vectors barely shrink (a server checkpoint, every
    round, 4%), an agent's state, mostly MuJoCo data, 2.4x; np.load reads both kinds."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    with open(tmp, "wb") as f:
        (np.savez_compressed if compress else np.savez)(f, **arrays, info=np.frombuffer(json.dumps(info).encode(), dtype=np.uint8))
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)
    fd = os.open(path.parent, os.O_RDONLY)  # the rename itself survives a power cut
    try:
        os.fsync(fd)
    finally:
        os.close(fd)
    return path


def save(path: str | Path, state: ServerState, meta: dict | None = None) -> Path:
    """Write ``state`` (and free-form ``meta``) to ``path`` atomically."""
    ids, lam_ids = sorted(state.y_agents), sorted(state.lam_agents)
    info = {"round": state.round, "rng_state": state.rng_state, "rejected": dict(state.rejected),
            "used": state.used, "y_agent_ids": ids, "lam_agent_ids": lam_ids, "meta": meta or {}}
    y_agents = np.array([state.y_agents[a] for a in ids]).reshape(len(ids), state.theta.size)
    lam_agents = np.array([state.lam_agents[a] for a in lam_ids]).reshape(len(lam_ids), state.theta.size)
    obs = state.obs.vector() if state.obs is not None else np.zeros(0)
    return atomic_savez(path, {"theta": state.theta, "y": state.y, "y_agents": y_agents, "lam_agents": lam_agents,
                               "obs": obs}, info)


def load(path: str | Path) -> tuple[ServerState, dict]:
    """Read a checkpoint back: (state, meta). Raises CheckpointError with a one-line reason."""
    try:
        with np.load(path) as z:
            theta, y = z["theta"].astype(np.float64), z["y"].astype(np.float64)
            y_agents = z["y_agents"].astype(np.float64)
            info = json.loads(z["info"].tobytes().decode())
            ids, used = [int(a) for a in info["y_agent_ids"]], [int(a) for a in info["used"]]
            obs = Moments.from_vector(z["obs"]) if "obs" in z and z["obs"].size else None
            # checkpoints from before the server mirrored lambda_i have none
            lam_ids = [int(a) for a in info.get("lam_agent_ids", [])]
            lam_agents = z["lam_agents"].astype(np.float64) if lam_ids else np.zeros((0, theta.size))
    except (OSError, EOFError, zipfile.BadZipFile, zlib.error, NotImplementedError, KeyError, ValueError,
            TypeError) as err:
        raise CheckpointError(f"cannot read checkpoint {path}: {err!r}") from None
    if (theta.shape != y.shape or theta.ndim != 1 or not np.isfinite(theta).all()
            or y_agents.shape != (len(ids), theta.size) or lam_agents.shape != (len(lam_ids), theta.size)):
        raise CheckpointError(f"checkpoint {path} is corrupt: theta {theta.shape}, y {y.shape}, "
                              f"y_agents {y_agents.shape} for {len(ids)} agent(s), "
                              f"lam_agents {lam_agents.shape} for {len(lam_ids)}")
    state = ServerState(theta, y, int(info["round"]), info["rng_state"], Counter(info["rejected"]),
                        dict(zip(ids, y_agents)), used, obs, dict(zip(lam_ids, lam_agents)))
    return state, info["meta"]


def latest(directory: str | Path) -> Path | None:
    """The newest ``round_*.npz`` in a checkpoint directory, if any."""
    found = sorted(Path(directory).glob("round_*.npz"))
    return found[-1] if found else None


def rounds(directory: str | Path) -> list[tuple[int, Path]]:
    """The ``round_K.npz`` files of a directory with their round K, oldest first."""
    found = []
    for path in Path(directory).glob("round_*.npz"):
        tag = path.stem.split("_")[-1]
        if tag.isdigit():
            found.append((int(tag), path))
    return sorted(found)


def set_aside(directory: str | Path, after: int) -> list[Path]:
    """Move the ``round_K.npz`` of rounds after ``after`` into ``directory/abandoned/``. A
    restart from an older state starts another branch: kept in place, the abandoned branch's
    higher rounds had each new file pruned as soon as it was written, and a crash then resumed
    the abandoned branch. Moved, not deleted: they may be the state someone wanted after all."""
    moved = []
    for rnd, path in rounds(directory):
        if rnd > after:
            dest = path.parent / ABANDONED / path.name
            dest.parent.mkdir(exist_ok=True)
            os.replace(path, dest)
            moved.append(dest)
    return moved


def path_for(directory: str | Path, rnd: int) -> Path:
    return Path(directory) / f"round_{rnd:06d}.npz"
