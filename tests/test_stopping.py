"""Stop signals held through a write and raised after it: a KeyboardInterrupt inside zipfile
left np.savez's archive half-open and the run ended in a ValueError traceback (seen when the
runner was killed while a resume point was being written)."""
from __future__ import annotations

import os
import signal

import pytest

from fednpg.stopping import stop_on_signals, uninterrupted


def test_a_stop_signal_within_a_write_takes_effect_after_it():
    written = []
    with stop_on_signals():
        interrupt = signal.getsignal(signal.SIGTERM)
        with pytest.raises(KeyboardInterrupt, match="SIGTERM"):
            with uninterrupted():
                os.kill(os.getpid(), signal.SIGTERM)
                with uninterrupted():  # nested: held to the outer block's end
                    os.kill(os.getpid(), signal.SIGINT)  # a second one changes nothing: the first is raised
                written.append("whole")
        assert [signal.getsignal(s) for s in (signal.SIGINT, signal.SIGTERM)] == [interrupt, interrupt]
        with uninterrupted():  # no signal: nothing raised
            written.append("again")
    assert written == ["whole", "again"]


def test_a_signal_ignored_before_stays_ignored_after():
    """A pool worker ignores SIGINT (its parent stops it): the held signal is not made fatal."""
    previous = signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        with uninterrupted():
            os.kill(os.getpid(), signal.SIGINT)
        assert signal.getsignal(signal.SIGINT) is signal.SIG_IGN
    finally:
        signal.signal(signal.SIGINT, previous)
