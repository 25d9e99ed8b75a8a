"""ROS 2 node ``fednpg_agent_<id>``: one robot's agent, a thin adapter over FedAgent.

Named after its agent id, so agents side by side in one namespace do not share a node name
(and parameter services).

It registers with the server (agent id, d, and the resolved name of its update topic,
so it may live under a robot namespace), answers every broadcast on the global topic
with the core's local step, and publishes timings and returns on its metrics topic. If the
server refuses its registration (a signed status naming it), it exits with the reason. It
acts only on broadcasts that name this process's registration (``msgs_adapter.registration``),
so nothing signed before it started, such as a first launch's ``done=1``, can steer it.
"""
from __future__ import annotations

import json
import secrets
import sys
import time
from pathlib import Path

from msgs_adapter.dds_env import apply_large_message_profile

apply_large_message_profile()  # before rclpy loads the RMW: large-message Fast DDS profile

import rclpy  # noqa: E402
from rclpy.node import Node  # noqa: E402
from std_msgs.msg import Float64MultiArray, String  # noqa: E402

from msgs_adapter import qos  # noqa: E402
from msgs_adapter.checks import ConfigError  # noqa: E402
from msgs_adapter.codec import from_msg, to_msg  # noqa: E402
from msgs_adapter.dir_lock import hold  # noqa: E402
from msgs_adapter.envelope import EnvelopeError  # noqa: E402
from msgs_adapter.checks import ParamDoc  # noqa: E402
from msgs_adapter.node_main import SHARED_PARAMS, guarded, keys, run_node, subscriber_nodes  # noqa: E402
from msgs_adapter.params import declare, peek, refuse_changes  # noqa: E402
from msgs_adapter.registration import PROTOCOL, SEEN, announced_wait, answers, stamp  # noqa: E402
from msgs_adapter.signing import SERVER, principal  # noqa: E402
from msgs_adapter.status import WAITING, parse_status, refusal, server_clock, waiting_labels  # noqa: E402
from msgs_adapter.telemetry import OK, WARN, Telemetry  # noqa: E402
from msgs_adapter.throttle import RateLimitedLog  # noqa: E402

from .agent import FedAgent, limit_threads  # noqa: E402
from .config import AGENT_DOCS, AgentConfig, parameter_defaults  # noqa: E402
from .state_io import StateRing  # noqa: E402
from .state_io import load as load_state  # noqa: E402

WARN_S = 10.0  # how long a refused broadcast keeps the agent's health at WARN
MATCH_TIMEOUT_S = 10.0  # the longest the first reply waits for its subscribers to match
REREGISTER_S = 2.0  # an agent the server's broadcasts do not name registers again at most this often
ECHO_S = 0.2  # ... but echoing a later server clock than its registration does within this (it then ranks higher)
NODE_PARAMS = {
    "agent_id": (0, ParamDoc("this robot's agent id; its key is agent_<id>.key")),
    "seed": (0, ParamDoc("the federation's seed (this agent's streams derive from it and agent_id)")),
    "env_id": ("Swimmer-v4", AGENT_DOCS["env_id"]),
    "state_dir": ("", ParamDoc("directory where the agent saves its state after every reply, to resume "
                               "('': not saved)")),
    "server_timeout_s": (1800.0, ParamDoc("exit with an error when no broadcast (or, before round 1, waiting "
                                          "status) naming this agent's registration came for this long (its "
                                          "server is gone, or finished before it started), "
                                          "or for twice the phase deadline the last broadcast (or status) "
                                          "announced if longer "
                                          "(round_timeout_s raised at run time); more than the server's "
                                          "start_timeout_s and round_timeout_s; 0: wait for ever")),
    **SHARED_PARAMS,
}


class AgentNode(Node):
    def __init__(self) -> None:
        agent_id = peek("fednpg_agent", "agent_id", 0)
        if agent_id < 0:
            raise ConfigError(f"agent_id must be non-negative, got {agent_id}")
        super().__init__(f"fednpg_agent_{agent_id}")
        p = declare(self, NODE_PARAMS)
        seed = p["seed"]
        if p["agent_id"] != agent_id:  # a params file section for the node's final name alone
            raise ConfigError(f"agent_id names the node, so set it for /** (here {agent_id}), not only for "
                              f"{self.get_fully_qualified_name()} ({p['agent_id']})")
        if seed < 0:
            raise ConfigError(f"seed must be non-negative, got {seed}")
        if p["server_timeout_s"] < 0:
            raise ConfigError(f"server_timeout_s must be non-negative (0: wait for ever), got {p['server_timeout_s']}")
        self.server_timeout_s = p["server_timeout_s"]
        defaults = parameter_defaults(p["env_id"])
        cfg = AgentConfig(env_id=p["env_id"], **declare(self, {k: (v, AGENT_DOCS[k]) for k, v in defaults.items()}))
        refuse_changes(self)
        self.agent = FedAgent(agent_id, cfg, seed, log=self.get_logger().warning)
        self.seed = seed
        self.signer, self.verifier = keys(self, principal(agent_id), [SERVER])
        self.throttled = RateLimitedLog(self.get_logger().warning)
        self.ring = StateRing(Path(p["state_dir"]) / f"agent_{agent_id}") if p["state_dir"] else None
        if self.ring is not None:  # two nodes of one agent would write over each other's resume points
            self.lock = hold(self.ring.dir / ".lock", f"agent {agent_id} has another node writing its state to "
                             f"{self.ring.dir} (it holds .lock there): stop it, or give this one another state_dir")
        self.restored = self.ring is None  # with a ring: restore (or not) at the first broadcast
        self.pub = self.create_publisher(Float64MultiArray, qos.update_topic(agent_id), qos.large_vectors())
        self.metrics = self.create_publisher(String, qos.metrics_topic(agent_id), qos.metrics())
        self.register = self.create_publisher(String, qos.REGISTER_TOPIC, qos.registration())
        self.create_subscription(Float64MultiArray, p["global_topic"],
                                 self._on_global, qos.large_vectors())
        # a refusal, and every broadcast it acts on, must answer this registration, not an older one
        self.nonce = secrets.token_hex(8)
        self.create_subscription(String, qos.STATUS_TOPIC, self._on_status, qos.registration())
        self.reg_info = {"agent": agent_id, "d": self.agent.d, "update_topic": self.pub.topic_name,
                         "metrics_topic": self.metrics.topic_name, "node": self.get_fully_qualified_name(),
                         "nonce": self.nonce, "algo": self.agent.cfg.algo, "rho": self.agent.cfg.rho,
                         "protocol": PROTOCOL}
        self.echoed = self.to_echo = 0  # the server clock the registration echoes, and the one it is to echo
        self.registration = String(data=self._signed(self.reg_info))
        self.register.publish(self.registration)
        self.registered_at = self.heard_at = time.monotonic()
        self.server_wait_s = 0.0  # the wait the server's last broadcast or waiting status announced
        self.server_at = 0        # the latest server clock (at=) a broadcast or waiting status carried
        self.acted_at = 0         # that of the newest broadcast this agent acted on
        self.named = False        # a broadcast or waiting status naming this registration came
        self.done, self.failure = False, None
        if self.server_timeout_s:
            self.create_timer(1.0, self._check_server)
        self.create_timer(ECHO_S, self._echo)
        self.answered: tuple[int, str] | None = None  # (round, kind) of the last reply
        self.ignored, self.ignored_at = 0, -1e9       # broadcasts refused (forged, malformed, old), and when
        self.telemetry = Telemetry(self, self._health, hardware_id=f"agent_{agent_id}")
        self.get_logger().info(f"agent {agent_id}: {self.agent.cfg.env_id} {self.agent.cfg.algo} d={self.agent.d}, "
                               f"publishing on {self.pub.topic_name}")

    def _restore(self, rnd: int) -> None:
        """Continue from the state saved after this agent's last reply before round ``rnd``."""
        self.restored = True
        for saved_round, path in self.ring.before(rnd):
            fresh = FedAgent(self.agent.id, self.agent.cfg, self.seed, log=self.get_logger().warning)
            try:
                fresh.restore(load_state(path))  # into a fresh agent: a failure halfway leaves nothing mixed
            except Exception as err:  # noqa: BLE001 - a bad file must not stop the robot: try an older one
                self.get_logger().error(f"cannot restore {path}: {type(err).__name__}: {err}")
                continue
            self.agent = fresh
            self.get_logger().info(f"agent {self.agent.id}: restored its state after round {saved_round} "
                                   f"({path}); the broadcast is of round {rnd}")
            return
        if self.ring.before(rnd + 1):
            self.get_logger().error(f"agent {self.agent.id}: no usable saved state before round {rnd}: starting "
                                    f"afresh (lambda_i = 0)")

    def _await_listeners(self, timeout_s: float = MATCH_TIMEOUT_S) -> None:
        """Before the first reply: wait until a reader besides the recorder (the server) and the
        ``recorder_node``, if set, subscribe to the update topic, and every reader is matched with
        its publisher. The graph shows a subscription before this writer has matched it, and a
        VOLATILE sample published in between is lost to it: a recording once missed an agent's
        every update of a fast run that way."""
        rec, topic = self.get_parameter("recorder_node").value, self.pub.topic_name

        def ready() -> bool:
            graph = subscriber_nodes(self, topic)
            return (sum(n for name, n in graph.items() if name != rec) >= 1 and (not rec or graph[rec] > 0)
                    and self.pub.get_subscription_count() >= sum(graph.values()))
        end = time.monotonic() + timeout_s
        while not ready() and time.monotonic() < end:
            time.sleep(0.01)  # discovery and matching happen in DDS's threads, not in this executor
        if not ready():
            self.get_logger().warning(f"first reply sent with {self.pub.get_subscription_count()} subscriber(s) "
                                      f"matched{f' and recorder {rec} not among them' if rec else ''} after "
                                      f"{timeout_s:g} s")

    def _health(self) -> tuple[bytes, str, dict]:
        """OK while it answers; WARN for WARN_S after it refused a broadcast (forged, malformed, old)."""
        rep = self.agent.report
        values = {"agent": self.agent.id, "round": self.agent.heard, "ignored_broadcasts": self.ignored,
                  "last_batch_return": sum(rep.episode_returns) / len(rep.episode_returns)
                  if rep is not None and rep.episode_returns else "n/a",
                  "state_saved": self.ring is not None, "server_silent_s": round(time.monotonic() - self.heard_at)}
        what = (f"answered {self.answered[1]} of round {self.answered[0]}" if self.answered
                else "waiting for the server's first broadcast")
        recent = time.monotonic() - self.ignored_at < WARN_S
        return (WARN if recent else OK), what + (f"; {self.ignored} broadcast(s) refused so far" if recent else ""), values

    def _ignore(self, category: str, reason: str) -> None:
        """A refused broadcast: counted for the health report, logged at a limited rate."""
        self.ignored, self.ignored_at = self.ignored + 1, time.monotonic()
        self.throttled.say(category, f"ignored broadcast: {reason}")

    def _register_again(self, at: int | None) -> None:
        """Register once more, after a message of the server's (clock ``at``) that does not
        name this process: a server that lost the registration (a restart that missed it)
        hears it again, at most every REREGISTER_S; one that ranked HELD others above it
        (``registration``) hears it within ECHO_S, echoing the later clock, which outranks them."""
        if at is not None and at > self.to_echo:
            self.to_echo = at  # sent by _echo, once for a burst (a late joiner reads up to 100 old statuses)
        elif time.monotonic() - self.registered_at >= REREGISTER_S:
            self.register.publish(self.registration)
            self.registered_at = time.monotonic()

    def _echo(self) -> None:
        """Register again echoing the newest server clock heard, if later than the one echoed."""
        if self.to_echo > self.echoed:
            self.echoed = self.to_echo
            self.registration = String(data=self._signed({**self.reg_info, SEEN: str(self.echoed)}))
            self.register.publish(self.registration)
            self.registered_at = time.monotonic()

    def _check_server(self) -> None:
        """A robot started after its run finished, or whose server died for good, stops with
        the reason instead of waiting for ever."""
        silent = time.monotonic() - self.heard_at
        if silent > max(self.server_timeout_s, 2 * self.server_wait_s):
            # before its first round a live server says it waits (its status, every 10 s), once it
            # holds this registration: silence then may also mean it never heard it
            first = "" if self.named else ", or it has not heard this agent's registration"
            self.failure, self.done = (f"no broadcast or waiting status naming agent {self.agent.id}'s registration "
                                       f"for {silent:.0f} s "
                                       f"(server_timeout_s={self.server_timeout_s:g}, last phase deadline announced "
                                       f"{self.server_wait_s:g} s): its server is gone or its run has finished"
                                       f"{first}"), True

    def _alive(self, labels: dict[str, str]) -> None:
        """Take a broadcast's or waiting status's labels (naming this registration) as a sign of
        the server's life, unless a replay (an old at=); a signed fleet's server stamps them all."""
        at = stamp(labels)
        fresh = at > self.server_at if at is not None else self.verifier is None
        if fresh:
            if not self.named and at is not None:  # named from its first registration, which echoes no
                self.to_echo = max(self.to_echo, at)  # clock: once, so no earlier launch's registrations outrank it
            self.heard_at, self.server_wait_s, self.named = time.monotonic(), announced_wait(labels), True
            if at is not None:
                self.server_at = at

    @guarded
    def _on_status(self, msg: String) -> None:
        info = parse_status(msg.data)
        if info is None:
            return  # not a status of this protocol: nothing addressed to this agent
        reason, ignored = refusal(info, self.agent.id, self.nonce, self.verifier)
        if ignored:
            self.throttled.say("refusal " + ignored.split(":")[0], f"ignored refusal: {ignored}")  # apart from broadcasts
        if reason:
            self.failure, self.done = f"the server refused agent {self.agent.id}'s registration: {reason}", True
            return
        labels, ignored = waiting_labels(info, self.agent.id, self.nonce, self.verifier)
        if ignored:
            self.throttled.say("waiting " + ignored.split(":")[0], f"ignored waiting status: {ignored}")
        elif labels is not None:
            self._alive(labels)  # the server waits for its quorum to open round 1
        elif WAITING in info:  # a waiting server not naming it: it lost the registration, or ranked others above it
            self._register_again(server_clock(info, self.verifier, above=self.to_echo))

    def close(self) -> None:
        self.pub.wait_for_all_acked(rclpy.duration.Duration(seconds=10))

    @guarded
    def _on_global(self, msg: Float64MultiArray) -> None:
        try:
            env = from_msg(msg)
            forged = self.verifier.check(env) if self.verifier else None
            if forged:  # before anything is acted on: a forged done=1 once stopped every agent
                self._ignore(forged.split(":")[0], forged)
                return
            if not answers(env.extra, self.agent.id, self.nonce):  # signed before this process started: a replay
                self._ignore("unacknowledged", f"unacknowledged: kind={env.kind} round={env.round} does not name "
                                               f"this agent's registration (the server has not heard it yet, or a "
                                               f"replay from before this agent started)")
                self._register_again(stamp(env.extra))
                return
            at = stamp(env.extra)
            if at is not None and at < self.acted_at:  # one server's broadcasts come in order: a replay
                # (a dead server's probe after the live one's would make this agent measure along it)
                self._ignore("replayed", f"replayed: kind={env.kind} round={env.round} is older (at={at}) than the "
                                         f"broadcast this agent last acted on")
                return
            if env.round >= self.agent.heard:  # a replay of an older round (refused below) is no sign of life
                self._alive(env.extra)
            if env.extra.get("done") == "1" and env.round > self.agent.heard:  # an old done is a replay
                self.get_logger().info(f"server finished after round {env.round - 1}: shutting down")
                self.done = True
                return
            if not self.restored:
                self._restore(env.round)
            reply = self.agent.handle(env)
            self.acted_at = max(self.acted_at, at or 0)
        except EnvelopeError as err:
            self._ignore("ignored", str(err))
            return
        if reply is not None:
            if self.answered is None:
                self._await_listeners()
            self.pub.publish(to_msg(self.signer.sign(reply) if self.signer else reply))
            self.answered = (env.round, env.kind)
            self.telemetry.report()
        if self.ring is not None and self.agent.changed:
            # after the reply is out (durability never delays a round); a global this agent was
            # not selected for still moved its dual variable, and its dual message set it; a
            # re-sent copy (answered from the cache) or another agent's dual changed nothing
            self.ring.save(env.round, self.agent.state())
        if reply is None:
            return
        rep = self.agent.report
        if rep is not None and rep.round == env.round and env.kind in ("global", "dual"):
            self.metrics.publish(String(data=self._signed({
                "agent": self.agent.id, "round": rep.round, "returns": rep.episode_returns, "env_steps": rep.env_steps,
                "timings_s": rep.timings, "cg_iterations": rep.cg_iterations})))

    def _signed(self, info: dict) -> str:
        """A JSON message of this agent's (registration, metrics), signed so no one speaks for it."""
        return json.dumps(self.signer.sign_fields(info) if self.signer else info)


def main(argv: list[str] | None = None) -> int:
    limit_threads(1)
    return run_node(AgentNode, "fednpg_agent", argv, poll_s=0.5)


if __name__ == "__main__":
    sys.exit(main())
