"""ROS 2 node ``fednpg_server``: a thin adapter between DDS topics and FedServer.

Parameters in, topics out; every decision (selection, validation, aggregation, the
step) is FedServer's. Agents announce themselves on the registration topic with the
resolved name of their update topic, so they may live in any namespace.
"""
from __future__ import annotations

import dataclasses
import functools
import sys
import time
from collections import Counter
from pathlib import Path

from msgs_adapter.dds_env import apply_large_message_profile

apply_large_message_profile()  # before rclpy loads the RMW: large-message Fast DDS profile

import rclpy  # noqa: E402
from rclpy.exceptions import InvalidTopicNameException  # noqa: E402
from rclpy.node import Node  # noqa: E402
from rclpy.parameter import Parameter  # noqa: E402
from rclpy.validate_full_topic_name import validate_full_topic_name  # noqa: E402
from std_msgs.msg import Float64MultiArray, String  # noqa: E402

from msgs_adapter import qos, registration  # noqa: E402
from msgs_adapter.checks import ConfigError, ParamDoc, positive  # noqa: E402
from msgs_adapter.codec import from_cdr, to_msg  # noqa: E402
from msgs_adapter.envelope import EnvelopeError  # noqa: E402
from msgs_adapter.node_main import SHARED_PARAMS, guarded, keys, run_node, subscriber_nodes  # noqa: E402
from msgs_adapter.params import declare, refuse_changes  # noqa: E402
from msgs_adapter.signing import SERVER, principal  # noqa: E402
from msgs_adapter.status import status  # noqa: E402
from msgs_adapter.telemetry import OK, ROUND_NUMBERS, WARN, Telemetry  # noqa: E402
from msgs_adapter.throttle import RateLimitedLog  # noqa: E402

from . import checkpoint  # noqa: E402
from .live import live_view  # noqa: E402
from .config import SERVER_DOCS, ServerConfig  # noqa: E402
from .run_log import Progress, RunRecorder, server_lock  # noqa: E402
from .server import FedServer, RoundResult  # noqa: E402

SERVER_FIELDS = [f.name for f in dataclasses.fields(ServerConfig)]  # each one a parameter
WAIT_LOG_S = 10.0  # while the server waits, one line per this many seconds says for what
WAITING_EVERY_S = 10.0  # before its first round, a waiting status this often (a registration new to it: after 1 s)
UNKNOWN_NODE = "_NODE_NAMESPACE_UNKNOWN_/_NODE_NAME_UNKNOWN_"  # a reader rmw's graph cannot name
TELL_UNKNOWN_S = 1.0  # an agent id outside the fleet is told at most once per this many seconds
NODE_PARAMS = {
    "run_dir": ("runs/ros", ParamDoc("run directory: checkpoints/, metrics.csv")),
    "checkpoint": ("", ParamDoc("server state to start from ('': the newest in run_dir/checkpoints)")),
    "agents": (Parameter.Type.INTEGER_ARRAY, ParamDoc("the fleet's agent ids (unset: the checkpoint's)")),
    "iterations": (10, ParamDoc("rounds to run; the server stops the agents after the last")),
    "keep_checkpoints": (5, ParamDoc("newest server checkpoints kept in run_dir/checkpoints (0: all)")),
    "round_timeout_s": (600.0, ParamDoc("deadline of a round's phase from its broadcast, in seconds; "
                                        "changeable at run time, from the next broadcast")),
    "start_timeout_s": (300.0, ParamDoc("the first round waits this long for every agent, then for a quorum; "
                                        "changeable at run time")),
    "quorum_timeout_s": (3600.0, ParamDoc("stop with an error (status 2; the checkpoints stay, so a restart "
                                          "resumes) when a round has waited this long for its quorum of "
                                          "min_agents answers, or the first round this long past "
                                          "start_timeout_s for a quorum of listening agents; 0: wait for ever")),
    "live_port": (0, ParamDoc("port of a Foxglove live view served by this node (0: none)", 0, 65535)),
    "live_host": ("127.0.0.1", ParamDoc("address the live view listens on")),
    **SHARED_PARAMS,
}
# read at every use, so a new value applies at once
LIVE = {name: functools.partial(positive, name) for name in ("round_timeout_s", "start_timeout_s")}


class ServerNode(Node):
    def __init__(self) -> None:
        super().__init__("fednpg_server")
        p = declare(self, {**NODE_PARAMS, **{k: (getattr(ServerConfig(), k), SERVER_DOCS[k]) for k in SERVER_FIELDS}},
                    LIVE)
        refuse_changes(self, LIVE)
        self.cfg = ServerConfig(**{k: p[k] for k in SERVER_FIELDS})
        positive("iterations", p["iterations"], integer=True)
        self.iterations = p["iterations"]
        if p["quorum_timeout_s"] < 0:
            raise ConfigError(f"quorum_timeout_s must be non-negative (0: wait for ever), got {p['quorum_timeout_s']}")
        self.quorum_timeout = p["quorum_timeout_s"]
        self.run_dir = Path(p["run_dir"])
        self.lock = server_lock(self.run_dir)
        self.recorder_node = p["recorder_node"]
        ck = Path(p["checkpoint"]) if p["checkpoint"] else checkpoint.latest(self.run_dir / "checkpoints")
        if ck is None:
            raise ConfigError("no checkpoint: set the 'checkpoint' parameter to an initial state (fednpg run writes one)")
        state, meta = checkpoint.load(ck)
        ids = list(p["agents"] or []) or meta.get("agents") or []
        if not ids:
            raise ConfigError("no agent ids: set the 'agents' parameter, e.g. [0, 1, 2]")
        self.server = FedServer(self.cfg, [int(i) for i in ids], state, log=self.get_logger().warning)
        self.signer, self.verifier = keys(self, SERVER, [principal(a) for a in self.server.agent_ids])
        self.recorder = RunRecorder(self.run_dir, p["keep_checkpoints"], {**meta, "agents": self.server.agent_ids},
                                    append=True, upto=state.round)  # a restart keeps the rows it resumes after
        self.progress = Progress(self.iterations, start=state.round)
        self.get_logger().info(f"{self.cfg.algo}: d={self.server.d}, agents {self.server.agent_ids}, "
                               f"from round {state.round} ({ck})")
        self.pub = self.create_publisher(Float64MultiArray, p["global_topic"], qos.large_vectors())
        self.status = self.create_publisher(String, qos.STATUS_TOPIC, qos.registration())
        self.create_subscription(String, qos.REGISTER_TOPIC, self._on_register, qos.registration())
        self.registry = registration.Registry()  # the registrations of each agent that heard it latest
        self.update_topics: set[str] = set()     # subscribed to
        self.deadline = 0.0
        self.t_start = time.monotonic()
        self.opened = False      # a round was opened by this process: later ones wait for nobody
        self.last_wait_log = self.t_start
        self.done, self.failure = False, None
        self.progress_at = self.t_start  # when a round last opened or a phase closed
        self.health = (OK, f"starting: waiting for {len(self.server.agent_ids)} agents", {})
        self.telemetry = Telemetry(self, lambda: self.health, ROUND_NUMBERS)
        self.live = live_view(p["live_port"], p["live_host"])
        if self.live:
            self.get_logger().info(f"live view on {self.live.url} (Foxglove: open connection, Foxglove WebSocket)")
        self.matched = 0          # readers matched with the global topic, as last seen
        self.resent_for: set[tuple[int, str]] = set()  # (agent, nonce) the open phase's broadcast was re-sent for
        self.outranked: set[tuple[int, str]] = set()   # (agent, nonce) of registrations left unnamed this phase
        self.told_clock: set[tuple[int, str]] = set()  # those of them the phase was re-sent for (its clock)
        self.published_ack = ""   # the registrations the last broadcast named
        self.stamped_at = 0       # the clock (ns) the last broadcast or status carried: each later than the one before
        self.waiting_at, self.waiting_ack = -1e9, ""  # when the last waiting status went out, and what it named
        self.absent: set[int] = set()  # missing agents whose node was no reader at a tick of this phase
        self.told_unknown = -1e9  # when an agent id outside the fleet was last told so
        self.throttled = RateLimitedLog(self.get_logger().info)
        self.create_timer(0.02, self._tick)

    @property
    def timeout(self) -> float:
        """A phase's deadline, read at every broadcast (``ros2 param set`` may change it)."""
        return self.get_parameter("round_timeout_s").value

    @property
    def start_timeout(self) -> float:
        return self.get_parameter("start_timeout_s").value

    # ---- registration ----------------------------------------------------------------
    @guarded
    def _on_register(self, msg: String) -> None:
        try:
            reg, info = registration.parse(msg.data)
            validate_full_topic_name(reg.update_topic)
        except (ValueError, InvalidTopicNameException) as err:
            reason = str(err).splitlines()[0] if str(err) else type(err).__name__
            self.server.reject("malformed", f"malformed: registration {msg.data[:80]!r}: {reason}")
            return
        unknown = reg.agent not in self.server.agent_ids  # no key of this fleet signs it: told all the same
        forged = self.verifier.check_registration(info) if self.verifier and not unknown else None
        if forged:  # a rogue registering first used to hijack the agent's slot
            self.server.reject(forged.split(":")[0], forged)
            return
        refused = self.server.refuses(reg.agent, reg.d, reg.algo, reg.rho) or registration.incompatible(reg)
        if refused:  # signed and bound to its registration's nonce: the agent exits on it (a robot
            # restarted with another params file too, not only at its first registration)
            self.server.reject(refused.split(":")[0], f"registration refused, agent told: {refused}")
            if unknown:  # unverified: a keyless flood of them gets one answer a second (all counted)
                if time.monotonic() - self.told_unknown < TELL_UNKNOWN_S:
                    return
                self.told_unknown = time.monotonic()
            self._publish_status({"agent": reg.agent, "nonce": reg.nonce, "reason": refused})
            return
        fresh = self.registry.offer(reg)
        if fresh == "same":
            return
        if fresh == "outranked":  # its process heard this server earlier than HELD others (or not yet)
            # logged, not counted: it may be an honest restart, which registers again once it hears the clock
            self.throttled.say(f"outranked {reg.agent}", f"registration of agent {reg.agent} (nonce {reg.nonce}) "
                                                         f"not named: {registration.HELD} of its others heard this "
                                                         f"server later (a replay of an earlier process's, or a "
                                                         f"restart that has not heard this server yet)")
            # a broadcast or waiting status tells it this server's clock: a restart then registers again, ranked first
            self.outranked.add((reg.agent, reg.nonce))
            self.waiting_ack = ""
            return
        if reg.update_topic not in self.update_topics:
            self.update_topics.add(reg.update_topic)
            self.create_subscription(Float64MultiArray, reg.update_topic,
                                     functools.partial(self._on_update, topic=reg.update_topic),
                                     qos.large_vectors(), raw=True)  # raw: the size cap comes before decoding
        if fresh == "new":
            self.get_logger().info(f"agent {reg.agent} registered ({reg.update_topic}); "
                                   f"{len(self.registry.by_agent)}/{len(self.server.agent_ids)}")
        elif fresh == "renewed":  # its broadcasts name the new one from now on
            self.throttled.say(f"renewed {reg.agent}", f"agent {reg.agent} registered again ({reg.update_topic}): "
                                                       f"a restart")
        else:  # named too, below the top: a dead process's, which acts on nothing
            self.throttled.say(f"held {reg.agent}", f"agent {reg.agent}: an earlier registration again "
                                                    f"({reg.update_topic}): a replay, or a restart that has not "
                                                    f"heard this server yet")

    @guarded
    def _on_update(self, raw: bytes, topic: str = "") -> None:
        if len(raw) > self.server.max_message_bytes:
            self.server.reject("too large", f"too large: {len(raw):,} B on {topic}, refused unread; the largest "
                                            f"{self.cfg.algo} message at d={self.server.d} is "
                                            f"{self.server.max_message_bytes:,} B")
            self._publish_status()
            return
        try:
            env = from_cdr(raw)
        except EnvelopeError as err:
            self.server.reject("malformed", f"malformed: {err}")
            self._publish_status()
            return
        forged = self.verifier.check(env) if self.verifier else None
        if forged:  # before any other check: the claimed agent= is bound to that agent's key
            self.server.reject(forged.split(":")[0], forged)
            self._publish_status()
            return
        if env.kind == "resync":  # an agent that missed broadcasts: hand it its y_i and lambda_i
            out = self.server.resync(env)
            if isinstance(out, str):
                self._publish_status()
            else:
                self._publish(out)
            return
        if self.server.offer(env) is not None:
            self._publish_status()
        elif self.server.phase_complete():
            self._tick()  # close the phase now, not at the next timer tick

    # ---- the round loop --------------------------------------------------------------
    def _ready(self) -> tuple[bool, str]:
        """(open the round now?, why not). The first round this process opens waits until every
        agent is registered and listening, every reader of the global topic is matched, and the
        ``recorder_node`` (``fednpg run --record``'s recorder) subscribes to it and to every
        agent's update topic, so round 1 is recorded whole; after start_timeout_s a quorum of
        listening agents is enough. Later rounds open at once on whoever is alive: a dead agent,
        a dead recorder or a partition costs at most a deadline, never a stall."""
        if self.opened:
            return True, ""
        ids, listening, rec = self.server.agent_ids, self._listening(), self.recorder_node
        registered, graph = self.registry.by_agent, self._subscriber_nodes()
        matched = self.pub.get_subscription_count()  # the graph shows a reader before this writer matched it
        # the recorder must hear the agents' first replies too, not only the server's first broadcast
        unrecorded = [a for a, r in registered.items() if rec and not subscriber_nodes(self, r.update_topic)[rec]]
        recorded = not rec or (graph[rec] and not unrecorded)
        everyone = (len(registered) == len(ids) and listening == len(registered)
                    and matched >= sum(graph.values()) and recorded)
        late = time.monotonic() - self.t_start > self.start_timeout and listening >= self.cfg.min_agents
        missing = [a for a in ids if a not in registered]
        why = (f"{len(registered)}/{len(ids)} agents registered" + (f" (missing {missing})" if missing else "")
               + f", {listening} listening, {matched}/{sum(graph.values())} readers of {self.pub.topic_name} matched"
               + ("" if not rec or graph[rec] else f", recorder {rec} not listening yet")
               + (f", agent(s) {unrecorded}'s updates not yet recorded" if unrecorded else "")
               + f"; after start_timeout_s={self.start_timeout:g} a quorum of "
               f"{self.cfg.min_agents} listening agents is enough")
        return everyone or late, why

    def _subscriber_nodes(self) -> Counter:
        return subscriber_nodes(self, self.pub.topic_name)

    def _listening(self) -> int:
        """Registered agents whose node subscribes to the global topic (by node name, so a
        recorder or a monitor subscribing too cannot make a missing agent look present)."""
        subs = self._subscriber_nodes()
        wanted = Counter(r.node for r in self.registry.by_agent.values())
        return sum(min(subs[n], k) for n, k in wanted.items() if n) + wanted.get("", 0)

    def _listening_among(self, agents: list[int]) -> set[int]:
        """Those of ``agents`` whose node (as registered) subscribes to the global topic. A reader
        the graph cannot name may be any of the others: after a partition past the DDS lease,
        Fast DDS finds the agent's reader again but rmw's graph no longer knows its node
        (``_NODE_NAME_UNKNOWN_``, seen here), and the re-send must not wait for a round."""
        subs = self._subscriber_nodes()
        nodes = {a: r.node for a, r in self.registry.by_agent.items()}
        named = {a for a in agents if nodes.get(a) and subs[nodes[a]]}
        unnamed = [a for a in agents if a not in named and a in nodes]
        return named | set(unnamed[:subs[UNKNOWN_NODE]])

    def _say_waiting(self, why: str) -> None:
        now = time.monotonic()
        if now - self.last_wait_log >= WAIT_LOG_S:
            self.last_wait_log = now
            self.get_logger().info(f"waiting to {why}")
            self.health = (WARN, f"waiting to {why}", self.health[2])

    @guarded
    def _tick(self) -> None:
        if self.done:
            return
        if not self.server.round_open:
            if self.server.state.round >= self.iterations:
                return self._finish()
            ready, why = self._ready()
            if ready:
                self.opened, self.progress_at = True, time.monotonic()
                self._broadcast(self.server.open_round())
            elif self._stalled(self.start_timeout):
                self._give_up(f"round {self.server.state.round + 1} could not open: {why}")
            else:
                self._say_waiting(f"open round {self.server.state.round + 1}: {why}")
                self._tell_waiting()
            return
        if not (self.server.phase_complete() or time.monotonic() > self.deadline):
            self._resend_to_newcomers()
            self._say_waiting(f"close round {self.server.current_round} ({self.server.expect_kind}): no answer yet "
                              f"from agent(s) {self.server.missing()}, deadline in "
                              f"{self.deadline - time.monotonic():.0f} s")
            return
        out = self.server.close_phase()
        if out is None:  # no quorum: broadcast again, unless it has been missing for too long
            if self._stalled():
                return self._give_up(f"round {self.server.current_round} has {len(self.server.received)} of "
                                     f"{len(self.server.selected)} answers, quorum {self.server.quorum_text()}, no "
                                     f"answer from agent(s) {self.server.missing()}")
            return self._broadcast(self.server.broadcast)
        self.progress_at = time.monotonic()
        if isinstance(out, RoundResult):
            row = self.recorder.record(out, self.server)
            self.get_logger().info(self.progress.line(row))
            self._report(row, out)
            self._publish_status()
            self._tick()  # open the next round now, not at the next timer tick
        else:
            self._broadcast(out)

    def _broadcast(self, env) -> None:
        self._publish(env)
        self.resent_for, self.absent, self.outranked, self.told_clock = set(), set(), set(), set()
        self.deadline = time.monotonic() + self.timeout

    def _publish(self, env) -> None:
        """Every broadcast names the registrations it answers (``registration``), its phase's
        deadline (an agent waits for twice that, if longer than its server_timeout_s) and this
        clock (so a replayed copy is no sign of life), under the signature."""
        self.published_ack = self.registry.ack()
        labels = self._life_labels(self.published_ack, max(self.timeout, self.deadline - time.monotonic()))
        env = env.with_labels(**labels)
        self.pub.publish(to_msg(self.signer.sign(env) if self.signer else env))
        self.matched = self.pub.get_subscription_count()

    def _life_labels(self, ack: str, wait_s: float) -> dict[str, str]:
        self.stamped_at = max(time.time_ns(), self.stamped_at + 1)  # a clock set back or too coarse: still later
        return registration.life_labels(ack, wait_s, self.stamped_at)

    def _tell_waiting(self) -> None:
        """Before its first round nothing else tells the agents this server lives, and its
        quorum may take longer than their server_timeout_s: a waiting status, every
        WAITING_EVERY_S and soon after a registration new to it, names those it holds."""
        since = time.monotonic() - self.waiting_at
        if since < 1.0:  # every tick (50 a second) comes here: the registrations are joined at most once a second
            return
        ack = self.registry.ack()
        if ack and (since >= WAITING_EVERY_S or ack != self.waiting_ack):
            self.waiting_at, self.waiting_ack = time.monotonic(), ack
            self._publish_status(waiting=self._life_labels(ack, WAITING_EVERY_S))

    def _resend_to_newcomers(self) -> None:
        """A missing agent's node is back on the global topic since the phase's broadcast (a
        partition healed), or a registration of it held is not among those the broadcast names
        (a restart, ranked first or not yet: ``registration``), or one it left unnamed must
        hear this server's clock: send it again, naming the registrations now held, once per
        agent registration and phase, same deadline. The broadcast is VOLATILE, so the agent would
        otherwise wait for the next round; the others answer from their cache, and the server
        takes an identical copy once. Another reader (a recorder, anyone) triggers nothing.
        Decided from state at every tick, as DDS shows a reader's match and its node's name in
        either order."""
        count = self.pub.get_subscription_count()
        missing = self.server.missing() if self.server.round_open else []
        listening = self._listening_among(missing) if missing else set()  # no graph query when all answered
        self.absent |= set(missing) - listening  # not a reader at some tick of this phase
        back = {(a, self.registry.by_agent[a].nonce) for a in listening if a in self.absent or count > self.matched}
        back |= {(a, n) for a in listening for n in self.registry.unnamed(a, self.published_ack)}
        back -= self.resent_for
        clock = {(a, n) for a, n in self.outranked if a in listening} - self.told_clock
        if back or clock:
            self.get_logger().info(f"round {self.server.current_round}: agent(s) {sorted({a for a, _ in back | clock})} "
                                   f"listening again or registered again, re-sending the {self.server.broadcast.kind}")
            self.resent_for |= back
            self.told_clock |= clock
            self.absent -= {a for a, _ in back}
            self._publish(self.server.resend())
        self.matched = count

    def _report(self, row: dict, res: RoundResult) -> None:
        """The round's numbers and health: WARN when an agent was left out or a message refused."""
        short = sorted(set(self.server.selected) - set(res.participants))
        rejected = int(row["rejected"]) - int(self.health[2].get("rejected", 0))
        level = WARN if short or rejected else OK
        message = (f"round {row['round']}/{self.iterations}: return {row['mean_return'] or 'n/a'}, "
                   f"{len(res.participants)} agents" + (f", no answer from {short}" if short else "")
                   + (f", {rejected} message(s) refused" if rejected else ""))
        self.health = (level, message, {k: row[k] for k in ROUND_NUMBERS})
        self.telemetry.publish_row(row)
        if self.live:
            self.live.show(row, res, self.server.selected, self.server.agent_ids)

    def _publish_status(self, refused: dict | None = None, waiting: dict[str, str] | None = None) -> None:
        st = self.server.state
        self.status.publish(String(data=status(st.round, sorted(self.registry.by_agent), dict(st.rejected), self.signer,
                                               refused, waiting)))

    def _stalled(self, grace_s: float = 0.0) -> bool:
        """No round opened and no phase closed for quorum_timeout_s (plus ``grace_s``)."""
        return bool(self.quorum_timeout) and time.monotonic() - self.progress_at > grace_s + self.quorum_timeout

    def _give_up(self, why: str) -> None:
        """A fleet that cannot reach its quorum ends the run with the reason (main() prints it,
        status 2), not a re-broadcast for ever; the last complete round's checkpoint stays."""
        self.failure = (f"no quorum for quorum_timeout_s={self.quorum_timeout:g} s: {why}; the checkpoint of round "
                        f"{self.server.state.round} is kept, a restart resumes from it")
        self._stop()

    def _finish(self) -> None:
        """Tell the agents to stop (a final global with done=1), then leave spin()."""
        st = self.server.state
        self._broadcast(self.server.closing())
        self.pub.wait_for_all_acked(rclpy.duration.Duration(seconds=10))
        self.get_logger().info(f"finished {st.round} rounds; rejected {dict(st.rejected) or 'nothing'}")
        self._stop()

    def _stop(self) -> None:
        """Close metrics.csv and the live view, then leave spin()."""
        self.recorder.close()
        if self.live:
            self.live.close()
        self.done = True


def main(argv: list[str] | None = None) -> int:
    return run_node(ServerNode, "fednpg_server", argv, errors=(checkpoint.CheckpointError,))


if __name__ == "__main__":
    sys.exit(main())
