"""Stop signals held through a write and raised after it: a KeyboardInterrupt inside zipfile
left np.savez's archive half-open and the run ended in a ValueError traceback (seen when the
runner was killed while a resume point was being written)."""
from __future__ import annotations

import os
import signal
import time

import pytest

from fednpg.stopping import stop_on_signals, uninterrupted
from msgs_adapter import signals


def _kill(sig: int) -> None:
    os.kill(os.getpid(), sig)


def test_a_stop_signal_within_a_write_takes_effect_after_it():
    written = []
    with stop_on_signals():
        interrupt = signal.getsignal(signal.SIGTERM)
        with pytest.raises(KeyboardInterrupt, match="SIGTERM"):
            with uninterrupted():
                _kill(signal.SIGTERM)
                with uninterrupted():  # nested: held to the outer block's end
                    written.append("inner")
                written.append("whole")
        assert [signal.getsignal(s) for s in (signal.SIGINT, signal.SIGTERM)] == [interrupt, interrupt]
        with uninterrupted():  # no signal: nothing raised
            written.append("again")
    assert written == ["inner", "whole", "again"]


def test_asked_again_it_stops_at_once_and_a_broken_pipe_after_a_stop_is_the_stop(monkeypatch):
    """Asked twice, a stuck write still stops; the same stop delivered twice at once (Ctrl-C
    reaches the runner and its run, and the runner passes it on) is one stop. A write that
    fails after the stop (its worker processes got the signal too) ends as the stop."""
    monkeypatch.setattr(signals, "ASKED_AGAIN_S", 0.05)
    written = []
    with stop_on_signals():
        with pytest.raises(KeyboardInterrupt, match="SIGINT"):
            with uninterrupted():
                _kill(signal.SIGTERM)
                time.sleep(0.1)
                _kill(signal.SIGINT)
                written.append("never")
        with pytest.raises(KeyboardInterrupt, match="SIGINT"):
            with uninterrupted():
                _kill(signal.SIGINT)
                _kill(signal.SIGTERM)  # at once: the same stop
                written.append("whole")
        with pytest.raises(KeyboardInterrupt, match="SIGTERM") as stop:
            with uninterrupted():
                _kill(signal.SIGTERM)
                raise EOFError("worker gone")
        assert isinstance(stop.value.__cause__, EOFError)
        with pytest.raises(OSError, match="No space"):  # a fault of its own is not hidden by a stop
            with uninterrupted():
                _kill(signal.SIGTERM)
                raise OSError(28, "No space left on device")
    assert written == ["whole"]


def test_a_signal_ignored_before_stays_ignored():
    """A SIGINT ignored (a shell's background job) is not held, nor raised, nor counted: the
    SIGTERM after it is a first signal, raised after the block."""
    written = []
    with stop_on_signals():
        signal.signal(signal.SIGINT, signal.SIG_IGN)
        with pytest.raises(KeyboardInterrupt, match="SIGTERM"):
            with uninterrupted():
                _kill(signal.SIGINT)
                _kill(signal.SIGTERM)
                written.append("whole")
        assert signal.getsignal(signal.SIGINT) is signal.SIG_IGN
    assert written == ["whole"]
