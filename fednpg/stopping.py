"""Long work that stops cleanly when asked: SIGINT and SIGTERM both become KeyboardInterrupt.

Explicitly both: a POSIX shell starts background jobs with SIGINT ignored, and a service
manager (or ``kill``) stops with SIGTERM, whose default action kills the process without
its ``finally`` blocks, leaving its children (ROS nodes, simulator runs) orphaned.
"""
from __future__ import annotations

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
