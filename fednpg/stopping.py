"""Long work that stops cleanly when asked, and children that never outlive it.

SIGINT and SIGTERM both become KeyboardInterrupt. Explicitly both: a POSIX shell starts
background jobs with SIGINT ignored, and a service manager (or ``kill``) stops with SIGTERM,
whose default action kills the process without its ``finally`` blocks, leaving its children
(ROS nodes, simulator runs) orphaned. A parent killed by SIGKILL runs no ``finally`` at all:
``die_with_parent`` covers that. And a KeyboardInterrupt raised in the middle of writing a
file can leave the writer broken (zipfile then raises its own ValueError, with a traceback):
``uninterrupted`` holds the signal until the write is whole.
"""
from __future__ import annotations

import ctypes
import os
import signal
import threading
from collections.abc import Iterator
from contextlib import contextmanager

from msgs_adapter.signals import STOP_SIGNALS, note_stops, restore


def _interrupt(signum: int, _frame: object) -> None:
    raise KeyboardInterrupt(signal.Signals(signum).name)


@contextmanager
def stop_on_signals() -> Iterator[None]:
    """Within the block, SIGINT and SIGTERM raise KeyboardInterrupt; the old handlers after it."""
    previous = {sig: signal.signal(sig, _interrupt) for sig in STOP_SIGNALS}
    try:
        yield
    finally:
        restore(previous)


@contextmanager
def uninterrupted() -> Iterator[None]:
    """Within the block SIGINT and SIGTERM wait, unless ignored; after it, the first one caught
    is raised again, to the handler it would have met (KeyboardInterrupt under
    ``stop_on_signals``). Asked again within it (``note_stops``) it stops at once; a broken
    pipe to the worker processes after a stop (they got it too) is reported as the stop. Only
    the main thread can swap handlers, and only Python-installed ones are swapped: elsewhere
    the block runs unguarded.
    (A ROS node needs none: it stops between callbacks, node_main.)"""
    handlers = {sig: signal.getsignal(sig) for sig in STOP_SIGNALS}
    if threading.current_thread() is not threading.main_thread() or None in handlers.values():
        yield
        return
    held, previous = note_stops(tuple(sig for sig, h in handlers.items() if h is not signal.SIG_IGN))
    try:
        yield
    except (EOFError, BrokenPipeError, ConnectionResetError) as err:
        if held:
            raise KeyboardInterrupt(signal.Signals(held[0]).name) from err
        raise
    finally:
        restore(previous)
    if held:
        signal.raise_signal(held[0])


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
