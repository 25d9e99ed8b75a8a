"""What one algorithm's server half returns at the end of each phase; the registry is in
``__init__``. The server core (``server.py``) owns selection, validation, quorum and
metrics; the step rule (``step_rule.py``) turns a Direction into the step on theta."""
from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numpy as np

from msgs_adapter.envelope import Envelope

from ..aggregation import Step
from ..config import ServerConfig


@dataclass
class Ask:
    """Another phase of the round: broadcast ``msg``; ``agents`` answer with ``reply_kind``."""

    msg: Envelope
    reply_kind: str
    agents: list[int]
    width: int                 # row width of the replies
    it: str | None = None


@dataclass
class Direction:
    """A search direction y for the step rule, with Algorithm 1's step-length ingredients."""

    y: np.ndarray
    g_sum: np.ndarray          # sum of this round's g_i
    n: int                     # how many g_i
    cg_iterations: int = 0
    agents: list[int] | None = None   # who the step rule asks (default: the round's participants)


Outcome = Ask | Direction | Step


class ServerStrategy:
    uplink_kind = ""

    def __init__(self, cfg: ServerConfig, log: Callable[[str], None]):
        self.cfg, self.log = cfg, log

    def first(self, state, received: dict[int, Envelope]) -> Outcome:
        """The first phase's messages (one per participant, in any order) have been taken."""
        raise NotImplementedError

    def next(self, state, received: dict[int, Envelope], missing: list[int]) -> Outcome:
        """A later phase this strategy asked for has closed."""
        raise NotImplementedError(f"{self.cfg.algo} has no later phases")

    def global_extra(self, state) -> dict[str, str]:
        """Label keys of the global broadcast that this algorithm adds."""
        return {}

    def on_broadcast(self, state) -> None:
        """A global broadcast of ``state.y`` is about to go out (agents take their dual step)."""

    def agent_state(self, state, agent: int):
        """What an agent that missed broadcasts must take over: (y_i, lambda_i), () if the
        agent is not in the consensus yet, or None if this algorithm keeps no such state."""
        return None
