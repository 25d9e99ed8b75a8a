"""One writer per directory: an flock, which the kernel frees when its holder dies (SIGKILL
included), so a crash never leaves a stale lock to clear by hand, and a second process into
the same run (a node started twice by hand, a runner started twice) is refused before it
writes anything."""
from __future__ import annotations

import fcntl
import os
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import IO

from .checks import ConfigError


def hold(lock_path: Path, busy: str) -> IO[str]:
    """An open file holding an flock on ``lock_path`` while it stays open (here or in a child
    it is passed to), or ConfigError(``busy``) if another process holds it. A node keeps it
    for its life; the kernel closes it at exit. Its directory is created if need be. Opened
    without following a symlink and without truncating, owner-only: a planted link cannot make
    it empty another file."""
    lock_path.parent.mkdir(parents=True, exist_ok=True)
    try:
        fd = os.open(lock_path, os.O_RDWR | os.O_CREAT | os.O_NOFOLLOW | os.O_CLOEXEC, 0o600)
    except OSError as err:
        raise ConfigError(f"cannot open the lock file {lock_path}: {err.strerror}") from None
    lock = os.fdopen(fd, "r+")
    try:
        fcntl.flock(lock, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        lock.close()
        raise ConfigError(busy) from None
    return lock


@contextmanager
def exclusive(lock_path: Path, busy: str) -> Iterator[int]:
    """``hold`` for a block; yields the lock's file descriptor (to pass to children)."""
    with hold(lock_path, busy) as lock:
        yield lock.fileno()
