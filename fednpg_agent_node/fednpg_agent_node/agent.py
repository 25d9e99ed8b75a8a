"""One federated agent: answers the server's broadcasts with its local step.

The simulator and the ROS agent node both drive this object with Envelopes, so the
mathematics (and the random streams) are the same in both. What differs between
algorithms is the strategy's (``strategies/``); the rollout is the collector's, and the
line-search phases (``probe``, ``trial``) are answered here alike for every NPG algorithm.
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import Callable

import numpy as np
import torch
from threadpoolctl import threadpool_limits

from msgs_adapter.envelope import MAX_TRIALS, Envelope, EnvelopeError, make, phase_id
from msgs_adapter.moments import Moments

from .collect import Collector
from .config import AgentConfig
from .local_problem import LocalProblem
from .policy import GaussianPolicy, PolicySpec
from .rollout import ObsNormalizer, make_env
from .state_io import StateError
from .strategies import AGENT_STRATEGIES


def agent_seed(seed: int, agent_id: int) -> int:
    """Independent, reproducible stream per agent (same in every process)."""
    return int(np.random.SeedSequence([seed, agent_id]).generate_state(1)[0])


def policy_spec(env_id: str, hidden: tuple[int, ...], output: str = "linear") -> PolicySpec:
    env, _ = make_env(env_id, 0)
    spec = PolicySpec(int(env.observation_space.shape[0]), int(env.action_space.shape[0]), tuple(hidden),
                      output=output)
    env.close()
    return spec


@dataclass
class RoundReport:
    """What the agent did in its last local step (for metrics topics and progress)."""

    round: int
    episode_returns: list[float]
    env_steps: int
    timings: dict[str, float] = field(default_factory=dict)
    cg_iterations: int = 0
    explained_variance: float = math.nan


class FedAgent:
    def __init__(self, agent_id: int, cfg: AgentConfig, seed: int, log: Callable[[str], None] = lambda _: None):
        self.id, self.cfg, self.log = agent_id, cfg, log
        s = agent_seed(seed, agent_id)
        self.spec = policy_spec(cfg.env_id, cfg.hidden, cfg.mean_output)
        self.policy = GaussianPolicy(self.spec)
        self.collector = Collector(cfg, self.policy, s)
        self.strategy = AGENT_STRATEGIES[cfg.algo](cfg, self.policy, s, log)
        self.problem: LocalProblem | None = None
        self._direction: np.ndarray | None = None  # this round's probe: the line the trials are on
        self._probe: str | None = None  # that probe's phase id: a trial must follow it
        self.round = -1          # the round of this agent's last local step
        self.heard = -1          # the newest global broadcast it has taken
        self.report: RoundReport | None = None
        self._replies: dict[tuple, Envelope | None] = {}  # this round's replies, by ``_key``
        self._held: Envelope | None = None  # a global answered once the server's dual state is in
        self.changed = False

    @property
    def d(self) -> int:
        return self.spec.d

    def _identity(self) -> list:
        return [self.id, self.cfg.env_id, self.cfg.algo, self.d]

    def state(self) -> dict:
        """Everything that carries into the next round, taken between rounds (``state_io``):
        the env's episode, the critic and its optimiser, the algorithm's state (lambda_i,
        y_i), the random streams, and the last batch (the next broadcast's KL is measured on it)."""
        p = self.problem
        batch = None if p is None else {"theta": p.theta, "obs": p.obs.numpy(), "act": p.act.numpy(),
                                        "adv": p.adv.numpy()}
        return {"identity": self._identity(), "round": self.round, "heard": self.heard,
                "collector": self.collector.state(),
                "strategy": self.strategy.state(), "batch": batch, "direction": self._direction,
                "probe": self._probe}

    def restore(self, st: dict) -> None:
        """Continue from ``state()``; StateError (one line) if it is another agent's or unusable."""
        if st.get("identity") != self._identity():
            raise StateError(f"agent state is of (agent, env, algo, d) = {st.get('identity')}, "
                             f"this agent is {self._identity()}")
        try:
            self.collector.restore(st["collector"])
            self.strategy.restore(st["strategy"])
            b = st["batch"]
            self.problem = None if b is None else LocalProblem(self.policy, b["theta"], b["obs"], b["act"], b["adv"],
                                                               self.cfg.damping)
            self._direction, self._probe = st["direction"], st.get("probe")  # none before phase ids
            self.round, self.heard = int(st["round"]), int(st["heard"]) if "heard" in st else _legacy_heard(st)
            self._replies, self.report = {}, None
            self._held = None
        except (KeyError, TypeError, ValueError) as err:
            raise StateError(f"agent {self.id}: state does not fit: {err!r}") from None

    def handle(self, msg: Envelope) -> Envelope | None:
        """Reply to a broadcast, or None when this agent is not asked.

        A repeated broadcast of this round (the server re-sends when its quorum was not met,
        or re-opens the round after a restart) gets the same reply again: the local step,
        and the ADMM state, advance once per round. An older global (a replay of a recorded,
        validly signed one) is refused: it would take the dual step twice.
        """
        key = _key(msg)
        self.changed = False  # set when this message moved the agent's state (worth saving)
        if key in self._replies:
            return self._replies[key]
        if msg.kind == "global" and msg.round <= self.heard:
            raise EnvelopeError(f"global of round {msg.round}, but this agent has taken round {self.heard}'s "
                                f"(an old or replayed broadcast)")
        reply = _answering(self._reply(msg), msg)
        self.changed = (reply is not None or msg.kind == "global"
                        or (msg.kind == "dual" and msg.extra.get("to") == str(self.id)))  # taken over
        if msg.kind == "global":
            self._replies, self.heard = {}, msg.round
        self._replies[key] = reply
        return reply

    def _reply(self, msg: Envelope) -> Envelope | None:
        if msg.kind == "global":
            if msg.d != self.d:
                raise EnvelopeError(f"broadcast has d={msg.d}, this agent's policy has d={self.d}")
            moments = msg.moments
            if moments is not None and moments.mean.size != self.spec.obs_dim:
                raise EnvelopeError(f"broadcast has moments of {moments.mean.size} observation dims, "
                                    f"this agent's env has {self.spec.obs_dim}")
            if self.strategy.needs_resync(self.id, msg):
                self._held = msg
                self.log(f"agent {self.id}: round {msg.round}'s broadcast (the last one it took: round "
                         f"{self.heard}'s) shows missed dual steps or another y_i than its own: asking the "
                         f"server for the y_i and lambda_i it holds")
                return make("resync", self.cfg.algo, msg.round, np.array([float(self.heard)]), agent=self.id)
            self.strategy.observe(self.id, msg)
            return self._answer_global(msg)
        if msg.kind == "dual":
            return self._take_over(msg)
        if not self._asked(msg):
            return None
        if self.problem is None or msg.round != self.round:
            raise EnvelopeError(f"{msg.kind} for round {msg.round}, but this agent's batch is of round {self.round}")
        if msg.kind == "probe":
            if msg.d != self.d:
                raise EnvelopeError(f"probe has d={msg.d}, this agent's policy has d={self.d}")
            self._direction, self._probe = msg.rows[0].copy(), msg.extra.get("ph")
            return make("curv", self.cfg.algo, msg.round, np.array([self.problem.curvature(self._direction)]),
                        agent=self.id)
        if msg.kind == "trial":
            if self._direction is None or msg.d > MAX_TRIALS:
                raise EnvelopeError(f"trial of round {msg.round} without this round's probe, or with {msg.d} steps")
            if "ph" in msg.extra and msg.extra["ph"] != phase_id(msg, self._probe or ""):
                raise EnvelopeError(f"trial of round {msg.round} is not along the probe this agent measured "
                                    f"(ph={self._probe}): another launch's, or a replay")
            gains, kls = self.problem.line(self._direction, msg.rows[0])
            return make("lsgain", self.cfg.algo, msg.round, [gains, kls], agent=self.id)
        return self.strategy.answer(self.id, msg, self.problem)

    def _answer_global(self, msg: Envelope) -> Envelope | None:
        return self._local_step(msg.round, msg.rows[0], msg.rows[1], msg.moments) if self._asked(msg) else None

    def _take_over(self, msg: Envelope) -> Envelope | None:
        """The server's answer to this agent's resync: take the state, then answer the held global
        (and a re-sent copy of it gets that answer too, from the cache)."""
        if msg.extra.get("to") != str(self.id):
            return None
        held = self._held
        if held is None or msg.round != held.round or msg.d != self.d:
            raise EnvelopeError(f"dual state for round {msg.round}, but this agent asked for none of that round")
        self.strategy.take_over(msg)
        self._held = None
        reply = self._replies[_key(held)] = _answering(self._answer_global(held), held)
        return reply

    def _asked(self, msg: Envelope) -> bool:
        named = msg.extra.get("agents")
        return named is None or str(self.id) in named.split(",")

    def _local_step(self, rnd: int, theta: np.ndarray, y: np.ndarray,
                    moments: Moments | None) -> Envelope:
        """With ``moments`` (the server normalises observations) the policy sees them normalised
        by these, and the reply carries the raw batch's moments for the server to merge."""
        # The KL of the previous step, measured on the batch it was computed from: only that
        # batch's step is the one this broadcast took (not so when this agent sat out rounds).
        # Under the line search the server measured it already (this agent answered a probe).
        kl = (self.problem.kl_to(theta) if self.problem is not None and self.round == rnd - 1
              and self._direction is None else None)
        col = self.collector.collect(theta, ObsNormalizer.of(moments, self.cfg.obs_clip))
        self.problem, self._direction = col.problem, None
        extra: dict = {"eps": len(col.episode_returns), "steps": self.cfg.steps}
        if moments is not None:
            extra["stats"] = col.obs_moments.vector()  # every strategy's make() takes it as the stats block
        if col.episode_returns:
            extra["ret"] = repr(float(np.mean(col.episode_returns)))
        if kl is not None:
            extra["kl"] = repr(kl)
        if math.isfinite(col.explained_variance):
            extra["ev"] = repr(col.explained_variance)
        sat = col.problem.saturation()
        if math.isfinite(sat):
            extra["sat"] = repr(sat)
        t0 = time.perf_counter()
        reply = self.strategy.uplink(self.id, rnd, col.problem, theta, y, extra)
        self.round = rnd
        self.report = RoundReport(rnd, col.episode_returns, self.cfg.steps,
                                  {**col.timings, "solve": time.perf_counter() - t0}, self.strategy.cg_iterations,
                                  col.explained_variance)
        return reply


def limit_threads(n: int = 1) -> None:
    """One torch and one BLAS thread per agent process.

    Several agents per 2-core machine oversubscribe otherwise, and the thread count
    changes the rounding of large matmuls: the simulator and the ROS nodes must use the
    same count to produce the same theta sequence.
    """
    torch.set_num_threads(n)
    threadpool_limits(n)


def _legacy_heard(st: dict) -> int:
    """The newest global a state from before d46aeab (no "heard") had taken. Taken between rounds,
    so at least its round; but an agent left out of its last rounds (agent selection) took their
    globals without a local step, and ADMM's own state says which one it took last."""
    strategy = st["strategy"]
    return max(int(st["round"]), int(strategy.get("heard", -1)) if isinstance(strategy, dict) else -1)


def _key(msg: Envelope) -> tuple:
    """A broadcast's identity for the reply cache: round, kind, CG iteration, addressee, phase id
    (a re-opened round's probe along another y is another broadcast)."""
    return msg.round, msg.kind, msg.extra.get("it"), msg.extra.get("to"), msg.extra.get("ph")


def _answering(reply: Envelope | None, msg: Envelope) -> Envelope | None:
    """``reply`` naming the broadcast it answers (``ans=``, its phase id), if that has one."""
    if reply is None or "ph" not in msg.extra:
        return reply
    return reply.with_labels(ans=msg.extra["ph"])
