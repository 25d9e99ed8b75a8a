"""What one algorithm's agent half must do; the registry is in ``__init__``."""
from __future__ import annotations

from typing import Callable

import numpy as np

from msgs_adapter.envelope import Envelope, EnvelopeError

from ..config import AgentConfig
from ..local_problem import LocalProblem
from ..policy import GaussianPolicy


class AgentStrategy:
    """An algorithm's local step: the first uplink of a round, and any later phase it owns.

    The round's rollout, critic and advantages are done before (``collect.py``), and the
    line-search phases are every NPG algorithm's alike (``agent.py``), so a strategy
    holds only what differs between algorithms.
    """

    uplink_kind = ""

    def __init__(self, cfg: AgentConfig, policy: GaussianPolicy, seed: int, log: Callable[[str], None]):
        self.cfg, self.policy, self.log = cfg, policy, log
        self.cg_iterations = 0

    def state(self) -> dict:
        """What this algorithm carries from round to round (``state_io``)."""
        return {}

    def restore(self, st: dict) -> None:
        pass

    def observe(self, agent: int, msg: Envelope) -> None:
        """Every global broadcast, whether or not this agent is selected (ADMM's dual step)."""

    def needs_resync(self, agent: int, msg: Envelope) -> bool:
        """Must this agent take its state over from the server before it answers this global?"""
        return False

    def take_over(self, msg: Envelope) -> None:
        """The server's ``dual`` message: the state this agent would hold had it missed nothing."""
        raise EnvelopeError(f"algo={self.cfg.algo} agents keep no state the server hands over")

    def uplink(self, agent: int, rnd: int, prob: LocalProblem, theta: np.ndarray, y: np.ndarray,
               extra: dict) -> Envelope:
        """The round's first reply; pass ``extra`` (label values, and the ``stats`` block of
        the batch's observation moments when the server normalises) to ``make`` unchanged."""
        raise NotImplementedError

    def answer(self, agent: int, msg: Envelope, prob: LocalProblem) -> Envelope:
        """A later broadcast of the round (distributed CG's vectors)."""
        raise EnvelopeError(f"algo={self.cfg.algo} agents do not take kind={msg.kind} messages")
