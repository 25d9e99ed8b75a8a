"""The federation server as a transport-free state machine.

A driver (the in-process simulator, or the ROS server node) calls ``open_round()`` and
sends the broadcast it returns, feeds every arriving Envelope to ``offer()``, and calls
``close_phase()`` once ``phase_complete()`` or its deadline passes. ``close_phase()``
returns the next broadcast of the same round (a distributed-CG vector, a line-search
probe or trial) or the RoundResult. The algorithm's strategy (``strategies/``) and the
step rule (``step_rule.py``) decide what each phase's replies become.
"""
from __future__ import annotations

import dataclasses
import math
import time
from collections import Counter
from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from msgs_adapter.checks import ConfigError
from msgs_adapter.envelope import Envelope, expected_rows, make, phase_id
from msgs_adapter.moments import Moments
from msgs_adapter.throttle import RateLimitedLog

from .aggregation import Step
from .config import ServerConfig
from .step_rule import STEP_RULES
from .strategies import SERVER_STRATEGIES, Ask, Direction, Outcome

REJECT_LOG_INTERVAL_S = 5.0
RESYNC_INTERVAL_S = 1.0  # an agent's resync is answered at most once per this many seconds
LABEL_ROOM = 64 * 1024  # CDR header, layout and label of any honest message
MAX_BATCH = 10_000_000  # env steps one agent can claim for one round's batch
# Label values the server reads from a round's first-phase messages, and how they must parse.
NUMERIC_EXTRAS: dict[str, type] = {"eps": int, "steps": int, "ret": float, "kl": float, "ev": float, "sat": float}


def _implausible(msg: Envelope) -> str | None:
    """Line-search replies no honest agent can send: a curvature y^T (H_i + damping) y or a
    KL that is not positive would let one agent talk the server into any step length."""
    if msg.kind == "curv" and not msg.rows[0, 0] > 0.0:
        return f"curvature {msg.rows[0, 0]:.3g} is not positive"
    if msg.kind == "lsgain" and (msg.rows[1] < 0.0).any():
        return "a KL is negative"
    return None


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
    kl: float                          # measured mean KL of the step of round ``kl_round``
    kl_round: int                      # this round (line search) or the one before (paper step)
    cg_iterations: int = 0
    gain: float = math.nan             # the step's surrogate gain (line search)
    ls_tries: int = 0
    ls_fraction: float = math.nan
    explained_variance: float = math.nan   # participants' critics, before this batch's fit
    saturation: float = math.nan           # share of tanh-saturated action means (tanh output)


@dataclass
class ServerState:
    """Everything needed to resume a federation exactly (see checkpoint.py).

    ``y_agents`` holds the latest y_i the server averaged from each agent (ADMM): y is their
    mean over every agent heard from so far, selected this round or not, which keeps
    sum_i lambda_i = 0 under agent selection (docs/algorithm.md). ``used`` are the agents
    whose messages formed the last round's result; the next broadcast names them, so an
    agent knows whether the server holds its new y_i. ``obs`` are the observation moments
    merged from every batch so far (``obs_norm``); the next broadcast carries them.
    ``lam_agents`` mirrors each agent's lambda_i (ADMM): the server takes every agent's dual
    step at every broadcast with the same operands, bit for bit, so it can hand an agent
    that missed broadcasts the lambda_i it would hold (``resync``).
    """

    theta: np.ndarray
    y: np.ndarray
    round: int
    rng_state: dict
    rejected: Counter = field(default_factory=Counter)
    y_agents: dict[int, np.ndarray] = field(default_factory=dict)
    used: list[int] = field(default_factory=list)
    obs: Moments | None = None
    lam_agents: dict[int, np.ndarray] = field(default_factory=dict)


class FedServer:
    def __init__(self, cfg: ServerConfig, agent_ids: list[int], state: ServerState,
                 log: Callable[[str], None] = lambda _: None):
        if not agent_ids:
            raise ValueError("the server needs at least one agent id")
        self.cfg, self.agent_ids, self.log = cfg, sorted(agent_ids), log
        if cfg.obs_norm and state.obs is None:
            raise ConfigError("obs_norm is on, but the server state has no observation moments "
                              "(an initial checkpoint written without obs_norm?)")
        self.strategy = SERVER_STRATEGIES[cfg.algo](cfg, log)
        self.step_rule = STEP_RULES[cfg.step](cfg)
        self.state = state
        self.rng = np.random.default_rng()
        self.rng.bit_generator.state = state.rng_state
        self.d = int(state.theta.size)
        self._reject_log = RateLimitedLog(lambda line: self.log(line), REJECT_LOG_INTERVAL_S)
        self._reset_round()

    @classmethod
    def fresh(cls, cfg: ServerConfig, agent_ids: list[int], theta0: np.ndarray, obs_dim: int | None = None,
              **kw) -> "FedServer":
        """Round 0; ``obs_dim`` is needed with ``obs_norm`` (the model-agnostic server cannot know it)."""
        rng = np.random.default_rng(cfg.seed)
        if cfg.obs_norm and obs_dim is None:
            raise ValueError("obs_norm needs the observation dimension")
        st = ServerState(np.asarray(theta0, dtype=np.float64).copy(), np.zeros(theta0.size), 0,
                         rng.bit_generator.state, obs=Moments.empty((obs_dim,)) if cfg.obs_norm else None)
        return cls(cfg, agent_ids, st, **kw)

    # ---- round life cycle -------------------------------------------------------------
    def _reset_round(self) -> None:
        self.round_open = False
        self.selected: list[int] = []
        self.ask: Ask | None = None        # the later phase under way; None: the first uplink
        self.expect_kind, self.expect_it, self.expect_width = "", None, self.d
        self.received: dict[int, Envelope] = {}
        self.first: dict[int, Envelope] = {}
        self.direction: Direction | None = None
        self.broadcast: Envelope | None = None
        self.downlink = 0
        self.uplink: Counter = Counter()
        self._duals: dict[int, float] = {}  # when each agent's resync was last answered this round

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
        self.expect_kind = self.strategy.uplink_kind
        self.strategy.on_broadcast(self.state)
        return self._send(self._global(rnd, self.selected))

    def resync(self, msg: Envelope) -> Envelope | str:
        """An agent that missed broadcasts asks for its state: the ``dual`` broadcast to it, or
        the reason (counted) why not. Only for the open round: the state is the one its
        broadcast left."""
        who = f"agent {msg.agent} round {msg.round} kind={msg.kind}"
        reason = self._addressed(msg, who)
        if reason is not None:
            return self.reject(reason.split(":")[0], reason)
        last = self._duals.get(msg.agent)
        if last is not None and time.monotonic() - last < RESYNC_INTERVAL_S:  # a replayed request must not flood
            return self.reject("duplicate", f"duplicate: {who}: answered {time.monotonic() - last:.1f} s ago")
        rows = self.strategy.agent_state(self.state, msg.agent)
        if rows is None:
            return self.reject("wrong algo", f"wrong algo: {who}: the server keeps no lambda_i of this agent "
                                             f"({self.cfg.algo}, or a checkpoint from before lambda_i was mirrored)")
        member = bool(rows)
        zeros = np.zeros(self.d)
        out = make("dual", self.cfg.algo, msg.round, list(rows) if member else [zeros, zeros],
                   to=str(msg.agent), member=str(int(member)))
        self.downlink += out.payload_bytes
        self._duals[msg.agent] = time.monotonic()
        self.log(f"round {msg.round}: agent {msg.agent} missed broadcasts since round {int(msg.rows[0][0])}: "
                 f"sent it {'its y_i and lambda_i' if member else 'that it is not in the consensus yet'}")
        return out

    def closing(self) -> Envelope:
        """The final broadcast (``done=1``): the last theta, y and moments, and the agents stop."""
        return self._global(self.state.round + 1, self.agent_ids, done=1)

    def _global(self, rnd: int, agents: list[int], **extra) -> Envelope:
        """theta, y and the merged moments, naming the agents asked and those whose replies formed y."""
        obs = self.state.obs.vector() if self.state.obs is not None else None
        used = {"used": ",".join(map(str, self.state.used))} if self.state.used else {}
        return make("global", self.cfg.algo, rnd, [self.state.theta, self.state.y], stats=obs,
                    agents=",".join(map(str, agents)), **used, **self.strategy.global_extra(self.state), **extra)

    def resend(self) -> Envelope:
        """The phase's broadcast once more (counted as downlink): for agents that missed it."""
        self.downlink += self.broadcast.payload_bytes
        return self.broadcast

    def follow(self, recorded: Envelope) -> None:
        """Take a recorded broadcast's phase id as this phase's (``fednpg replay``): a log's
        replies answer the broadcast that was sent, which a replay recomputes otherwise after a
        divergence or when the log starts late. A log from before phase ids has none."""
        extra = {k: v for k, v in self.broadcast.extra.items() if k != "ph"}
        self.broadcast = dataclasses.replace(self.broadcast, extra={
            **extra, **({"ph": recorded.extra["ph"]} if "ph" in recorded.extra else {})})

    def _send(self, msg: Envelope) -> Envelope:
        """A phase's broadcast, with its phase id (``ph=``), which every reply must echo."""
        before = "" if msg.kind == "global" else self.broadcast.extra.get("ph", "")
        msg = msg.with_labels(ph=phase_id(msg, before))
        self.broadcast = msg
        self.downlink += msg.payload_bytes
        return msg

    @property
    def max_message_bytes(self) -> int:
        """The largest message an honest agent sends: this algorithm's biggest kind, a stats
        block and room for the label. The node refuses anything larger before decoding it."""
        return 8 * (expected_rows(self.strategy.uplink_kind, self.d) + 1) * self.d + LABEL_ROOM

    @property
    def current_round(self) -> int:
        return self.state.round + 1 if self.round_open else self.state.round

    def offer(self, msg: Envelope) -> str | None:
        """Take an agent's message; return None if accepted, else the one-line reason. An
        identical copy of a message already taken (an agent answers a re-sent broadcast again,
        from its cache) is taken once and not counted as a rejection."""
        if is_resend(self.received.get(msg.agent), msg):
            return None
        reason = self._check(msg)
        if reason is not None:
            return self.reject(reason.split(":")[0], reason)
        self.received[msg.agent] = msg
        self.uplink[msg.agent] += msg.payload_bytes
        return None

    def reject(self, category: str, reason: str) -> str:
        """Count and log a rejection (also used by drivers for messages that fail decoding).

        Every rejection is counted; a flood is logged as one line per category per
        REJECT_LOG_INTERVAL_S, saying how many it stands for, never a line per message
        (the rest are said at the round's end).
        """
        self.state.rejected[category] += 1
        self._reject_log.say(category, f"rejected: {reason}")
        return reason

    def refuses(self, agent: int, d: int, algo: str | None = None, rho: float | None = None) -> str | None:
        """Why a registration cannot join this federation (its agent is told), or None. ``algo``
        and ``rho`` when the agent gives them: ADMM's mirror of lambda_i needs the agents' rho."""
        if agent not in self.agent_ids:
            return f"unknown agent: agent {agent} is not in {self.agent_ids}"
        if d != self.d:
            return (f"wrong size: agent {agent}'s policy has d={d}, the server's d={self.d} "
                    f"(another env_id or hidden?)")
        if algo is not None and algo != self.cfg.algo:
            return f"wrong algo: agent {agent} runs {algo}, the server {self.cfg.algo}"
        if rho is not None and self.cfg.algo == "admm" and rho != self.cfg.rho:
            return f"wrong rho: agent {agent} has rho={rho:g}, the server rho={self.cfg.rho:g} (set both the same)"
        return None

    def _addressed(self, msg: Envelope, who: str) -> str | None:
        """Why a message is not for this federation's open round (any kind an agent sends)."""
        if msg.agent not in self.agent_ids:
            return f"unknown agent: {who} is not in {self.agent_ids}"
        if msg.algo != self.cfg.algo:
            return f"wrong algo: {who} algo={msg.algo}, server runs {self.cfg.algo}"
        if not self.round_open or msg.round != self.current_round:
            return f"stale: {who}, server is at round {self.current_round}"
        return None

    def _check(self, msg: Envelope) -> str | None:
        who = f"agent {msg.agent} round {msg.round} kind={msg.kind}"
        reason = self._addressed(msg, who)
        if reason is not None:
            return reason
        if msg.agent not in self._phase_agents():
            return f"not selected: {who} was not asked this round"
        if msg.kind != self.expect_kind or (self.expect_it is not None and msg.extra.get("it") != self.expect_it):
            return f"wrong phase: {who} it={msg.extra.get('it')}, expected kind={self.expect_kind} it={self.expect_it}"
        if msg.d != self.expect_width:
            return f"wrong size: {who} d={msg.d}, this phase takes d={self.expect_width}"
        ph, ans = self.broadcast.extra.get("ph"), msg.extra.get("ans")  # no ph: a replayed log from before them
        if ph is not None and ans is None:
            return f"malformed: {who} names no broadcast it answers (no ans=: an agent older than phase ids?)"
        if ph is not None and ans != ph:  # a reply to a dead server's phase of a re-opened round, or a replay
            return f"stale: {who} answers broadcast ans={ans[:16]}, not this phase's ph={ph}"
        if msg.agent in self.received:
            return f"duplicate: {who} already answered this phase"
        for key, parse in NUMERIC_EXTRAS.items():
            if key in msg.extra and not _parses(msg.extra[key], parse):
                return f"malformed: {who} label {key}={msg.extra[key][:20]!r} is not a finite {parse.__name__}"
        bad = _implausible(msg)
        return f"malformed: {who}: {bad}" if bad else self._check_stats(msg, who)

    def _check_stats(self, msg: Envelope, who: str) -> str | None:
        """A round's first replies carry their batch's observation moments iff the server
        normalises; the count must be the batch's size, so no agent outweighs its samples."""
        want = self.state.obs is not None and self.ask is None
        got = msg.moments
        if not want:
            return None if got is None else f"wrong size: {who} carries stats={msg.stats.size}, none expected"
        width = self.state.obs.vector().size
        if got is None or msg.stats.size != width:
            return f"wrong size: {who} stats={msg.stats.size}, observation moments take {width}"
        if str(int(got.count)) != msg.extra.get("steps") or got.count > MAX_BATCH:
            return f"malformed: {who} moments of {got.count:g} observations, the batch has steps={msg.extra.get('steps')}"
        if not np.isfinite(self.state.obs.merge(got).vector()).all():  # would poison every later round
            return f"malformed: {who} moments would make the merged observation statistics non-finite"
        return None

    def _phase_agents(self) -> list[int]:
        """Who must answer now: the selected agents, or those a later phase asked."""
        return self.ask.agents if self.ask is not None else self.selected

    def missing(self) -> list[int]:
        return [a for a in self._phase_agents() if a not in self.received]

    def phase_complete(self) -> bool:
        return self.round_open and not self.missing()

    @property
    def quorum(self) -> int:
        """First replies a round needs: min_agents, or every selected agent if fewer are selected."""
        return min(self.cfg.min_agents, len(self.selected))

    def quorum_text(self) -> str:
        q = self.quorum
        return f"{q}" + (f" (min_agents {self.cfg.min_agents}, {len(self.selected)} selected)"
                         if q < self.cfg.min_agents else "")

    def close_phase(self) -> Envelope | RoundResult | None:
        """Aggregate what arrived. None: quorum not met, re-send ``self.broadcast``."""
        if self.ask is None and len(self.received) < self.quorum:
            self.log(f"round {self.current_round}: {len(self.received)} of {len(self.selected)} agents "
                     f"answered, quorum is {self.quorum_text()}: re-broadcasting")
            self.resend()
            return None
        if self.missing():
            self.log(f"round {self.current_round}: no answer from agent(s) {self.missing()} "
                     f"({self.expect_kind}), going on without")
        if self.ask is None:
            self.first = self._screened(dict(self.received))
            out: Outcome = self.strategy.first(self.state, self.first)
        elif self.direction is None:  # the strategy's own phases (CG) until it gives a direction
            out = self.strategy.next(self.state, self.received, self.missing())
        else:
            out = self.step_rule.next(self.received)
        if isinstance(out, Direction) and not np.isfinite(out.y).all():
            out = Step(self.state.theta.copy(), 0.0, "the direction y is not finite (singular H, or an overflow)")
        elif isinstance(out, Direction):
            self.direction = out
            asked = out.agents if out.agents is not None else sorted(self.first)
            out = self.step_rule.begin(self.state.theta, out, asked, self.current_round)
        if isinstance(out, Ask):
            self.ask, self.received = out, {}
            self.expect_kind, self.expect_it, self.expect_width = out.reply_kind, out.it, out.width
            return self._send(out.msg)
        return self._finish(out)

    def _screened(self, first: dict[int, Envelope]) -> dict[int, Envelope]:
        """The norm screen (``screen``): an authenticated robot can still be compromised or
        broken, so a first reply with a part longer than ``screen`` x the round's median of that
        part is counted, logged and left out, as if it were late. The parts: row 0 (y_i,
        delta_i or g_i) and the other rows together (ADMM's g_i, which sets the step length
        under Algorithm 1's rule; FedNPG's H_i)."""
        if not self.cfg.screen or len(first) < 3:
            return first
        parts = {a: (float(np.linalg.norm(m.rows[0])), float(np.linalg.norm(m.rows[1:]))) for a, m in first.items()}
        for part, name in enumerate(("row 0", "rows 1+")):
            limit = self.cfg.screen * float(np.median([p[part] for p in parts.values()]))
            for a in sorted(first):
                if parts[a][part] > limit:
                    self.reject("screened", f"screened: agent {a} round {first[a].round}: ||{first[a].kind} {name}|| "
                                            f"{parts[a][part]:.3g} > {self.cfg.screen:g} x the round's median ({limit:.3g})")
                    del first[a]
        return first

    def _finish(self, step: Step) -> RoundResult:
        self._reject_log.flush("rejected: ")
        if step.skipped:
            self.log(f"round {self.current_round}: no step: {step.skipped}")
        msgs = [self.first[a] for a in sorted(self.first)]  # arrival order must not matter
        eps = sum(int(m.extra.get("eps", 0)) for m in msgs)
        ret_sum = sum(float(m.extra["ret"]) * int(m.extra.get("eps", 0)) for m in msgs if "ret" in m.extra)
        measured = math.isfinite(step.kl)  # the line search measured this step; else the agents' report
        kl = step.kl if measured else _mean(msgs, "kl")
        y = self.direction.y if self.direction is not None else self.state.y
        res = RoundResult(
            round=self.current_round, theta=step.theta, y=y, participants=sorted(self.first),
            alpha=step.alpha, step_norm=step.norm(self.state.theta), skipped=step.skipped,
            uplink_bytes={a: self.uplink[a] for a in sorted(self.first)}, downlink_bytes=self.downlink,
            mean_return=ret_sum / eps if eps else math.nan, episodes=eps,
            env_steps=sum(int(m.extra.get("steps", 0)) for m in msgs),
            kl=kl, kl_round=self.current_round - (0 if measured else 1),
            cg_iterations=self.direction.cg_iterations if self.direction is not None else 0,
            gain=step.gain, ls_tries=step.tries, ls_fraction=step.fraction,
            explained_variance=_mean(msgs, "ev"), saturation=_mean(msgs, "sat"))
        self.state.theta, self.state.y, self.state.used = step.theta, y, res.participants
        for m in msgs if self.state.obs is not None else []:
            self.state.obs = self.state.obs.merge(m.moments)
        self.state.round = res.round
        self.state.rng_state = self.rng.bit_generator.state
        self._reset_round()
        return res


def is_resend(first: Envelope | None, msg: Envelope) -> bool:
    """``msg`` is a byte-identical copy of ``first`` (label, rows and stats)."""
    return (first is not None and first.label() == msg.label() and np.array_equal(first.rows, msg.rows)
            and np.array_equal(first.stats, msg.stats))


def _mean(msgs: list[Envelope], key: str) -> float:
    vals = [float(m.extra[key]) for m in msgs if key in m.extra]
    return float(np.mean(vals)) if vals else math.nan


def _parses(text: str, parse: type) -> bool:
    try:
        return math.isfinite(parse(text))
    except (ValueError, OverflowError):
        return False
