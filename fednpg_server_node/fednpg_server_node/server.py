"""The federation server as a transport-free state machine.

A driver (the in-process simulator, or the ROS server node) calls ``open_round()`` and
sends the broadcast it returns, feeds every arriving Envelope to ``offer()``, and calls
``close_phase()`` once ``phase_complete()`` or its deadline passes. ``close_phase()``
returns the next broadcast of the same round (distributed CG) or the RoundResult.
"""
from __future__ import annotations

import math
from collections import Counter
from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from msgs_adapter.envelope import Envelope, make

from .aggregation import Step, admm_direction, dense_direction, fedavg_delta, trust_region_step
from .cg import CGIteration
from .config import ServerConfig

# The kind every algorithm's agents send in the first phase of a round.
UPLINK_KIND = {"admm": "update", "fednpg": "hessian", "fednpg-cg": "grad", "fedppo": "delta"}


@dataclass
class RoundResult:
    round: int
    theta: np.ndarray
    y: np.ndarray
    participants: list[int]
    alpha: float
    step_norm: float
    skipped: str
    uplink_bytes: dict[int, int]       # payload bytes each participant sent this round
    downlink_bytes: int                # payload bytes of this round's broadcasts
    mean_return: float                 # over all episodes completed in the round's batches
    episodes: int
    env_steps: int
    kl: float                          # agents' measured KL for the step that led here
    cg_iterations: int = 0


@dataclass
class ServerState:
    """Everything needed to resume a federation exactly (see checkpoint.py).

    ``y_agents`` holds the latest y_i the server averaged from each agent (ADMM): y is their
    mean over every agent heard from so far, selected this round or not, which keeps
    sum_i lambda_i = 0 under agent selection (docs/algorithm.md). ``used`` are the agents
    whose messages formed the last round's result; the next broadcast names them, so an
    agent knows whether the server holds its new y_i.
    """

    theta: np.ndarray
    y: np.ndarray
    round: int
    rng_state: dict
    rejected: Counter = field(default_factory=Counter)
    y_agents: dict[int, np.ndarray] = field(default_factory=dict)
    used: list[int] = field(default_factory=list)


class FedServer:
    def __init__(self, cfg: ServerConfig, agent_ids: list[int], state: ServerState,
                 log: Callable[[str], None] = lambda _: None):
        if not agent_ids:
            raise ValueError("the server needs at least one agent id")
        self.cfg, self.agent_ids, self.log = cfg, sorted(agent_ids), log
        self.state = state
        self.rng = np.random.default_rng()
        self.rng.bit_generator.state = state.rng_state
        self.d = int(state.theta.size)
        self._reset_round()

    @classmethod
    def fresh(cls, cfg: ServerConfig, agent_ids: list[int], theta0: np.ndarray, **kw) -> "FedServer":
        rng = np.random.default_rng(cfg.seed)
        st = ServerState(np.asarray(theta0, dtype=np.float64).copy(), np.zeros(theta0.size), 0,
                         rng.bit_generator.state)
        return cls(cfg, agent_ids, st, **kw)

    # ---- round life cycle -------------------------------------------------------------
    def _reset_round(self) -> None:
        self.round_open = False
        self.selected: list[int] = []
        self.expect_kind, self.expect_it = "", None
        self.received: dict[int, Envelope] = {}
        self.first: dict[int, Envelope] = {}
        self.broadcast: Envelope | None = None
        self.downlink = 0
        self.uplink: Counter = Counter()
        self.cg: CGIteration | None = None

    def open_round(self) -> Envelope:
        """Select this round's agents and return the global broadcast (theta, y)."""
        self._reset_round()
        rnd = self.state.round + 1
        n = len(self.agent_ids)
        k = self.cfg.selected_count(n)
        if k < n:
            pick = self.rng.choice(n, size=k, replace=False)
            self.selected = sorted(self.agent_ids[i] for i in pick)
        else:
            self.selected = list(self.agent_ids)
        self.round_open = True
        self.expect_kind = UPLINK_KIND[self.cfg.algo]
        used = {"used": ",".join(map(str, self.state.used))} if self.state.used else {}
        msg = make("global", self.cfg.algo, rnd, [self.state.theta, self.state.y],
                   agents=",".join(map(str, self.selected)), **used)
        return self._send(msg)

    def _send(self, msg: Envelope) -> Envelope:
        self.broadcast = msg
        self.downlink += msg.payload_bytes
        return msg

    @property
    def current_round(self) -> int:
        return self.state.round + 1 if self.round_open else self.state.round

    def offer(self, msg: Envelope) -> str | None:
        """Take an agent's message; return None if accepted, else the one-line reason."""
        reason = self._check(msg)
        if reason is not None:
            return self.reject(reason.split(":")[0], reason)
        self.received[msg.agent] = msg
        self.uplink[msg.agent] += msg.payload_bytes
        return None

    def reject(self, category: str, reason: str) -> str:
        """Count and log a rejection (also used by drivers for messages that fail decoding)."""
        self.state.rejected[category] += 1
        self.log(f"rejected: {reason}")
        return reason

    def _check(self, msg: Envelope) -> str | None:
        who = f"agent {msg.agent} round {msg.round} kind={msg.kind}"
        if msg.agent not in self.agent_ids:
            return f"unknown agent: {who} is not in {self.agent_ids}"
        if msg.algo != self.cfg.algo:
            return f"wrong algo: {who} algo={msg.algo}, server runs {self.cfg.algo}"
        if not self.round_open or msg.round != self.current_round:
            return f"stale: {who}, server is at round {self.current_round}"
        if msg.agent not in self._phase_agents():
            return f"not selected: {who} was not asked this round"
        if msg.kind != self.expect_kind or (self.expect_it is not None and msg.extra.get("it") != self.expect_it):
            return f"wrong phase: {who} it={msg.extra.get('it')}, expected kind={self.expect_kind} it={self.expect_it}"
        if msg.d != self.d:
            return f"wrong size: {who} d={msg.d}, theta has d={self.d}"
        if msg.agent in self.received:
            return f"duplicate: {who} already answered this phase"
        return None

    def _phase_agents(self) -> list[int]:
        """Who must answer now: the selected agents, or in CG phases those who sent g_i."""
        return sorted(self.first) if self.cg is not None else self.selected

    def missing(self) -> list[int]:
        return [a for a in self._phase_agents() if a not in self.received]

    def phase_complete(self) -> bool:
        return self.round_open and not self.missing()

    def close_phase(self) -> Envelope | RoundResult | None:
        """Aggregate what arrived. None: quorum not met, re-send ``self.broadcast``."""
        if self.cg is None and len(self.received) < min(self.cfg.min_agents, len(self.selected)):
            self.log(f"round {self.current_round}: {len(self.received)} of {len(self.selected)} agents "
                     f"answered, quorum is {self.cfg.min_agents}: re-broadcasting")
            self.downlink += self.broadcast.payload_bytes
            return None
        if self.missing():
            self.log(f"round {self.current_round}: no answer from agent(s) {self.missing()}, going on without")
        if self.cfg.algo == "fednpg-cg":
            return self._cg_phase()
        return self._finish(self._aggregate())

    def _aggregate(self) -> tuple[np.ndarray, Step]:
        rows = [self.received[a].rows for a in sorted(self.received)]
        theta, algo, cfg = self.state.theta, self.cfg.algo, self.cfg
        if algo == "fedppo":
            return self.state.y, fedavg_delta(theta, [r[0] for r in rows])
        if algo == "admm":
            cache = self.state.y_agents
            cache.update((a, self.received[a].rows[0]) for a in sorted(self.received))
            y, g_sum = admm_direction([cache[a] for a in sorted(cache)]), np.sum([r[1] for r in rows], axis=0)
        else:  # fednpg
            y, g_sum = dense_direction([r[0] for r in rows], [r[1:] for r in rows]), np.sum([r[0] for r in rows], axis=0)
        return y, trust_region_step(theta, y, g_sum, len(rows), cfg.delta, cfg.eta)

    def _cg_phase(self) -> Envelope | RoundResult:
        if self.cg is None:  # the g_i have arrived: start CG on mean(H_i) x = mean(g_i)
            self.first = dict(self.received)
            g_mean = np.mean([m.rows[0] for m in self.first.values()], axis=0)
            self.cg = CGIteration(g_mean, iters=self.cfg.cg_iters, tol=self.cfg.cg_tol)
        else:
            if self.missing():
                self.log(f"round {self.current_round}: CG stopped at iteration {self.cg.iterations}: "
                         f"the operator changed when agent(s) {self.missing()} dropped out")
                return self._finish_cg()
            self.cg.feed(np.mean([self.received[a].rows[0] for a in sorted(self.first)], axis=0))
        p = self.cg.direction()
        if p is None:
            return self._finish_cg()
        self.received = {}
        self.expect_kind, self.expect_it = "fvp", str(self.cg.iterations)
        return self._send(make("cgvec", self.cfg.algo, self.current_round, p, it=self.cg.iterations))

    def _finish_cg(self) -> RoundResult:
        assert self.cg is not None
        y = self.cg.x
        g_sum = np.sum([m.rows[0] for m in self.first.values()], axis=0)
        step = trust_region_step(self.state.theta, y, g_sum, len(self.first), self.cfg.delta, self.cfg.eta)
        self.received = self.first  # metrics (returns, steps) come from the first phase
        return self._finish((y, step), self.cg.iterations)

    def _finish(self, result: tuple[np.ndarray, Step], cg_iterations: int = 0) -> RoundResult:
        y, step = result
        if step.skipped:
            self.log(f"round {self.current_round}: no step: {step.skipped}")
        msgs = [self.received[a] for a in sorted(self.received)]  # arrival order must not matter
        eps = sum(int(m.extra.get("eps", 0)) for m in msgs)
        ret_sum = sum(float(m.extra["ret"]) * int(m.extra["eps"]) for m in msgs if "ret" in m.extra)
        kls = [float(m.extra["kl"]) for m in msgs if "kl" in m.extra]
        res = RoundResult(
            round=self.current_round, theta=step.theta, y=y, participants=sorted(self.received),
            alpha=step.alpha, step_norm=step.norm(self.state.theta), skipped=step.skipped,
            uplink_bytes={a: self.uplink[a] for a in sorted(self.received)}, downlink_bytes=self.downlink,
            mean_return=ret_sum / eps if eps else math.nan, episodes=eps,
            env_steps=sum(int(m.extra.get("steps", 0)) for m in msgs),
            kl=float(np.mean(kls)) if kls else math.nan, cg_iterations=cg_iterations)
        self.state.theta, self.state.y, self.state.used = step.theta, y, res.participants
        self.state.round = res.round
        self.state.rng_state = self.rng.bit_generator.state
        self._reset_round()
        return res
