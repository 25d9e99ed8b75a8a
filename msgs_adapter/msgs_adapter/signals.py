"""Stop signals noted rather than acted on, so that a process stops where it chooses: a node
between callbacks, the recorder after its drain, the simulator after a round's files. Python's
default SIGINT handler raises KeyboardInterrupt wherever the process is, a file half-written
included; SIGTERM's default kills it without its ``finally`` blocks."""
from __future__ import annotations

import signal
import time
from typing import Any

STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM)


ASKED_AGAIN_S = 1.0  # a second signal this long after the first is someone asking again


def note_stops(signals: tuple[int, ...] = STOP_SIGNALS, escalate: bool = True) -> tuple[list[int], dict[int, Any]]:
    """Handlers that append each of ``signals`` to the list returned, with the handlers they
    replaced. With ``escalate`` a signal ASKED_AGAIN_S or more after the first raises
    KeyboardInterrupt there and then, so a process stuck in a long step still stops when asked
    twice; one sooner is the same stop delivered twice (Ctrl-C reaches a whole process group,
    and a parent then passes it on; a service manager signals every process, then the
    launcher does) and only noted. Main thread only (Python's rule)."""
    noted: list[int] = []
    first = [0.0]  # when the first came

    def note(signum: int, _frame: object) -> None:
        if not noted:
            first[0] = time.monotonic()
        noted.append(signum)
        if escalate and time.monotonic() - first[0] >= ASKED_AGAIN_S:
            raise KeyboardInterrupt(signal.Signals(signum).name)
    return noted, {sig: signal.signal(sig, note) for sig in signals}


def restore(previous: dict[int, Any]) -> None:
    """Put back the handlers ``note_stops`` replaced."""
    for sig, handler in previous.items():
        signal.signal(sig, handler)
