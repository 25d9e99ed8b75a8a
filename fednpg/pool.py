"""The simulator's agents, in this process or spread over worker processes.

Each agent's local step depends only on its own state and the broadcast, and every
process runs one torch and one BLAS thread, so where an agent runs cannot change a bit
of what it computes: the replies are handed to the server in agent order either way, and
``tests/test_simulate.py`` holds the parallel run to the serial one. Workers are spawned
(not forked: torch and MuJoCo hold threads and state a fork would copy half-way).
"""
from __future__ import annotations

import multiprocessing as mp
import os
import signal
import traceback
from typing import Any

from fednpg_agent_node.agent import FedAgent, limit_threads
from fednpg_agent_node.config import AgentConfig
from fednpg_agent_node.state_io import StateError
from msgs_adapter.checks import ConfigError
from msgs_adapter.envelope import Envelope, EnvelopeError

# errors a user can cause (a bad setting, a state file that does not fit): raised in the
# parent as themselves, one line; anything else is a bug, its traceback on the worker's stderr
USER_ERRORS = (ConfigError, StateError, EnvelopeError)


def usable_cpus() -> int:
    return len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)


def worker_count(option: str | int, agents: int) -> int:
    """``auto``: one worker per usable core, at most one per agent; 1 runs in this process."""
    if option == "auto":
        return max(1, min(agents, usable_cpus()))
    try:
        n = int(option)
    except (TypeError, ValueError):
        n = 0
    if n < 1:
        raise ConfigError(f"workers must be 'auto' or a positive integer, got {option!r}")
    return min(n, agents)


class _Agents:
    """Some agents of the federation, and the operations the pool asks of them."""

    def __init__(self, cfg: AgentConfig, ids: list[int], seed: int):
        self.agents = [FedAgent(i, cfg, seed) for i in ids]

    def handle(self, msg: Envelope) -> list[Envelope]:
        return [r for r in (a.handle(msg) for a in self.agents) if r is not None]

    def states(self) -> dict[int, dict]:
        return {a.id: a.state() for a in self.agents}

    def restore(self, states: dict[int, dict]) -> None:
        for a in self.agents:
            a.restore(states[a.id])


def _failure(err: Exception) -> tuple[str, Exception]:
    if isinstance(err, USER_ERRORS):
        return "error", type(err)(str(err))
    traceback.print_exc()
    return "error", RuntimeError(f"{type(err).__name__}: {err}")


def _serve(conn, cfg: AgentConfig, ids: list[int], seed: int) -> None:
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # a terminal's Ctrl-C reaches the group: the parent closes us
    limit_threads(1)
    try:
        agents = _Agents(cfg, ids, seed)
        conn.send(("ok", None))
    except Exception as err:  # noqa: BLE001 - reported to the parent
        conn.send(_failure(err))
        return
    while True:
        try:
            op, arg = conn.recv()
        except EOFError:
            return  # the parent is gone (killed): nothing to answer
        if op == "close":
            return
        try:
            conn.send(("ok", getattr(agents, op)(arg) if arg is not None else getattr(agents, op)()))
        except Exception as err:  # noqa: BLE001 - reported to the parent
            conn.send(_failure(err))


class AgentPool:
    """``agents`` are the FedAgent objects when they run in this process (``workers`` = 1)."""

    def __init__(self, cfg: AgentConfig, ids: list[int], seed: int, workers: int = 1):
        self.ids = sorted(ids)
        self._local: _Agents | None = None
        self._conns: list[Any] = []
        self._procs: list[mp.Process] = []
        if workers <= 1:
            self._local = _Agents(cfg, self.ids, seed)
            self.agents = self._local.agents
            return
        self.agents: list[FedAgent] = []
        ctx = mp.get_context("spawn")
        for w in range(workers):
            parent, child = ctx.Pipe()
            p = ctx.Process(target=_serve, args=(child, cfg, self.ids[w::workers], seed), daemon=True,
                            name=f"fednpg-agents-{w}")
            p.start()
            child.close()  # the worker's end: so a worker that dies shows as EOF, never a hang
            self._conns.append(parent)
            self._procs.append(p)
        try:
            self._gather()
        except BaseException:
            self.close()
            raise

    def _ask(self, op: str, args: list | None = None) -> list:
        if self._local is not None:
            fn = getattr(self._local, op)
            return [fn(args[0]) if args else fn()]
        for i, conn in enumerate(self._conns):
            conn.send((op, args[i] if args else None))
        return self._gather()

    def _gather(self) -> list:
        out = []
        for conn, p in zip(self._conns, self._procs):
            try:
                status, value = conn.recv()
            except EOFError:
                raise RuntimeError(f"agent worker {p.name} died (exit code {p.exitcode})") from None
            if status == "error":
                if isinstance(value, USER_ERRORS):
                    raise value
                raise RuntimeError(f"agent worker {p.name}: {value}")
            out.append(value)
        return out

    def handle(self, msg: Envelope) -> list[Envelope]:
        """Every agent's reply to a broadcast, in agent order."""
        replies = [r for part in self._ask("handle", [msg] * max(1, len(self._conns))) for r in part]
        return sorted(replies, key=lambda r: r.agent)

    def states(self) -> dict[int, dict]:
        return {i: s for part in self._ask("states") for i, s in part.items()}

    def restore(self, states: dict[int, dict]) -> None:
        if self._local is not None:
            self._local.restore(states)
            return
        ids = [self.ids[w::len(self._conns)] for w in range(len(self._conns))]
        self._ask("restore", [{i: states[i] for i in part} for part in ids])

    def close(self) -> None:
        for conn in self._conns:
            try:
                conn.send(("close", None))
            except (BrokenPipeError, OSError):
                pass
        for p in self._procs:
            p.join(timeout=10)
            if p.is_alive():
                p.kill()
        self._conns, self._procs = [], []

    def __enter__(self) -> "AgentPool":
        return self

    def __exit__(self, *exc) -> None:
        self.close()
