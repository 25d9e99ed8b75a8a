"""Long work that stops cleanly when asked, and children that never outlive it.

SIGINT and SIGTERM both become KeyboardInterrupt. Explicitly both: a POSIX shell starts
background jobs with SIGINT ignored, and a service manager (or ``kill``) stops with SIGTERM,
whose default action kills the process without its ``finally`` blocks, leaving its children
(ROS nodes, simulator runs) orphaned. A parent killed by SIGKILL runs no ``finally`` at all:
``die_with_parent`` covers that.
"""
from __future__ import annotations

import ctypes
import os
import signal
from collections.abc import Iterator
from contextlib import contextmanager

SIGNALS = (signal.SIGINT, signal.SIGTERM)


def _interrupt(signum: int, _frame: object) -> None:
    raise KeyboardInterrupt(signal.Signals(signum).name)


@contextmanager
def stop_on_signals() -> Iterator[None]:
    """Within the block, SIGINT and SIGTERM raise KeyboardInterrupt; the old handlers after it."""
    previous = {sig: signal.signal(sig, _interrupt) for sig in SIGNALS}
    try:
        yield
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)


PR_SET_PDEATHSIG = 1


def die_with_parent(parent: int) -> None:
    """A ``preexec_fn``: in the child, before exec, SIGTERM when ``parent`` dies, even by SIGKILL
    (Linux's parent-death signal); the children here stop cleanly on SIGTERM."""
    try:
        ctypes.CDLL(None, use_errno=True).prctl(PR_SET_PDEATHSIG, signal.SIGTERM)
    except (OSError, AttributeError):
        return  # not Linux: the parent's own teardown still stops them
    if os.getppid() != parent:  # it died before the signal was armed
        os._exit(1)
