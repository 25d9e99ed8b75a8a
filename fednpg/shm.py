"""The Fast DDS shared-memory files of the processes a launcher started, and only those.

Fast DDS 2.14 keeps per participant a segment ``/dev/shm/fastrtps_<hex>``, and per port it
listens on ``fastrtps_port<N>`` with the named mutex ``sem.fastrtps_port<N>_mutex``. The
owner holds ``<name>_el`` open as long as it lives (``<name>_sl`` for a port read shared);
a clean exit removes its files, a SIGKILL leaves them. Senders map the segments and ports of
whoever they talk to, so a file mapped by one of ours may be another process's; a lock file
held by one of ours is ours. So the ledger notes, while the children live, which lock files
they hold, and at the end removes those files and what they lock, unless a live process
still maps or holds one of them. Files of every other process stay, stale or not.
(Data-sharing files, ``fast_datasharing_*``, do not arise: Fast DDS shares data that way
only for bounded types, and Float64MultiArray and String are unbounded.)
"""
from __future__ import annotations

import os
import subprocess
import threading

SHM = "/dev/shm/"
PREFIX = "fastrtps_"
LOCKS = ("_el", "_sl")


def fd_targets(pid: int | str) -> list[str]:
    """What process ``pid``'s open file descriptors point at (empty once it is gone)."""
    try:
        fds = os.listdir(f"/proc/{pid}/fd")
    except OSError:
        return []
    targets = []
    for fd in fds:
        try:
            targets.append(os.readlink(f"/proc/{pid}/fd/{fd}"))
        except OSError:
            continue
    return targets


def held_locks(pid: int) -> set[str]:
    """The Fast DDS lock files under /dev/shm that process ``pid`` holds open."""
    names = {t.removeprefix(SHM) for t in fd_targets(pid) if t.startswith(SHM)}
    return {n for n in names if n.startswith(PREFIX) and n.endswith(LOCKS)}


def locked_by(lock: str) -> list[str]:
    """A lock file and the files it stands for: the segment or port, and a port's mutex."""
    base = lock.rsplit("_", 1)[0]
    return [base, lock] + ([f"sem.{base}_mutex"] if base.startswith(f"{PREFIX}port") else [])


def shm_in_use() -> set[str]:
    """Names under /dev/shm that some live process has mapped or open."""
    used: set[str] = set()
    for pid in filter(str.isdigit, os.listdir("/proc")):
        try:
            with open(f"/proc/{pid}/maps") as f:
                used.update(line.rsplit(SHM, 1)[1].strip() for line in f if SHM in line)
        except OSError:
            continue
        used.update(t.removeprefix(SHM) for t in fd_targets(pid) if t.startswith(SHM))
    return {name.removesuffix(" (deleted)") for name in used}


class ShmLedger:
    """Which Fast DDS files the watched processes own, noted every ``interval_s`` while
    they live (a process killed within that time of starting its participant is missed; a
    look costs about a millisecond, and a node can die a few tenths of a second after it
    starts)."""

    def __init__(self, interval_s: float = 0.1):
        self.procs: list[subprocess.Popen] = []
        self.locks: set[str] = set()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, args=(interval_s,), daemon=True)

    def watch(self, proc: subprocess.Popen) -> None:
        self.procs.append(proc)
        if not self._thread.is_alive() and not self._stop.is_set():
            self._thread.start()

    def note(self) -> None:
        for p in self.procs:
            if p.poll() is None:  # not reaped, so its pid is not another process's yet
                self.locks.update(held_locks(p.pid))

    def _run(self, interval_s: float) -> None:
        while not self._stop.wait(interval_s):
            self.note()

    def clean(self) -> list[str]:
        """Once the watched processes are gone: remove the files they owned that no live
        process uses; the names removed."""
        self._stop.set()
        self.note()
        busy, removed = shm_in_use(), []
        for lock in sorted(self.locks):
            files = locked_by(lock)
            if busy.intersection(files):
                continue
            for name in files:
                try:
                    os.unlink(SHM + name)
                    removed.append(name)
                except OSError:
                    pass
        return removed
