"""A rogue node on a fleet's domain that holds no private key of the fleet, and every attack it
can make from there (issue #11, "How it is shown").

It has a key of its own, it may know the fleet's public keys (``keys/*.pub``: it uses them to
tell the genuine messages it hears from its own), and it records whatever crosses the wire. So
besides junk and forgeries it replays the run's own signed messages: a real global, update,
probe, trial, registration, and edited copies of them. Each global of a new round sets off one
flood of every attack, counted by name in ``sent``; a test asserts what the fleet made of it.
Before round 1 it has the server's waiting status to replay and edit (``forged_waiting``).
"""
from __future__ import annotations

import dataclasses
import json
import re
import time
from collections import Counter
from collections.abc import Callable
from pathlib import Path

import numpy as np
from cryptography.hazmat.primitives.asymmetric.ed25519 import Ed25519PrivateKey
from rclpy.publisher import Publisher
from std_msgs.msg import Float64MultiArray, String

from msgs_adapter import qos
from msgs_adapter.codec import from_msg, to_msg
from msgs_adapter.envelope import Envelope, EnvelopeError, checksum, make
from msgs_adapter.registration import PROTOCOL, SENT, WAIT
from msgs_adapter.signing import RUN, SIG, Signer, Verifier
from msgs_adapter.status import MAX_STATUS_CHARS, WAITING, parse_status

from rosutil import Probe

ROGUE_TOPIC = "/rogue/fednpg/agent_0/update"  # where a hijacked registration would point the server
OTHER_RUN = "0123456789abcdef"
OVERSIZE = 60                                 # rows this many d wide: past the server's size cap, well formed


def _label(m: Float64MultiArray, edit: Callable[[str], str]) -> Float64MultiArray:
    m.layout.dim[0].label = edit(m.layout.dim[0].label)
    return m


def _cut(m: Float64MultiArray) -> Float64MultiArray:
    m.data = m.data[:-1]
    return m


def _set(m: Float64MultiArray, i: int, value: float) -> Float64MultiArray:
    m.data[i] = value
    return m


def _one_dim(m: Float64MultiArray) -> Float64MultiArray:
    m.layout.dim = [m.layout.dim[0]]
    return m


def _more_rows(m: Float64MultiArray) -> Float64MultiArray:
    m.layout.dim[0].size += 1
    m.layout.dim[0].stride += m.layout.dim[1].size
    return m


def _strides(m: Float64MultiArray) -> Float64MultiArray:
    m.layout.dim[1].stride = 1
    return m


def _offset(m: Float64MultiArray) -> Float64MultiArray:
    m.layout.data_offset = 5
    return m


def _key(key: str, value: str) -> Callable[[str], str]:
    return lambda label: re.sub(rf"\b{key}=\S+", f"{key}={value}", label)


# Float64MultiArray-level breakage, each refused before its signature is even looked at
BREAKAGE: dict[str, Callable[[Float64MultiArray], Float64MultiArray]] = {
    "payload cut short": _cut,
    "NaN": lambda m: _set(m, 3, float("nan")),
    "inf": lambda m: _set(m, 0, float("inf")),
    "payload altered under its crc": lambda m: _set(m, 1, m.data[1] + 1.0),
    "one dim": _one_dim,
    "dims disagree with the label": _more_rows,
    "strides not row-major": _strides,
    "data_offset": _offset,
    "old protocol version": lambda m: _label(m, lambda s: s.replace("fednpg/1", "fednpg/0")),
    "empty label": lambda m: _label(m, lambda s: ""),
    "label key twice": lambda m: _label(m, lambda s: s + " round=1"),
    "round not an integer": lambda m: _label(m, _key("round", "1.5")),
    "negative round": lambda m: _label(m, _key("round", "-1")),
    "d=0": lambda m: _label(m, _key("d", "0")),
    "unknown kind": lambda m: _label(m, _key("kind", "steal")),
    "label without d": lambda m: _label(m, lambda s: re.sub(r" d=\S+", "", s)),
}


def edited(env: Envelope, rows: list[np.ndarray] | None = None, rnd: int | None = None,
           **label: object) -> Envelope:
    """``env`` with other rows, round or label keys (``done=1``, ``run=...``), its crc made to fit
    again and its signature kept: what a recorder of the wire can do without a key."""
    new_rows = env.rows if rows is None else np.vstack(rows)
    extra = {**env.extra, **{k: str(v) for k, v in label.items()},
             "crc": checksum(np.concatenate([new_rows.ravel(), env.stats]))}
    return dataclasses.replace(env, rows=new_rows, round=env.round if rnd is None else rnd, extra=extra)


def unsigned(env: Envelope) -> Envelope:
    return dataclasses.replace(env, extra={k: v for k, v in env.extra.items() if k != SIG})


class Rogue:
    """The attacker: a node of ``probe`` with its own Ed25519 key and the fleet's public keys in
    ``keys_dir``; ``d`` is the policy's size (public: in every registration)."""

    def __init__(self, probe: Probe, keys_dir: Path, d: int):
        self.node, self.d = probe.node, d
        self.key = Signer(Ed25519PrivateKey.generate(), "rogue")
        self.genuine = Verifier.load(keys_dir)  # no run id: it tells the fleet's messages from its own
        self.sent: Counter = Counter()
        self.captured: dict[str, tuple[str, Envelope]] = {}  # signature -> (topic, the signed message)
        self.registrations: dict[int, dict] = {}             # agent -> its real, signed registration
        self.status: dict | None = None                      # the server's latest signed status
        self.waiting: dict | None = None                     # ... of those saying it waits for its quorum
        self.flooded: set[int] = set()                       # rounds whose global set off a flood
        self.own_subscribers = 0  # the most readers its own topic had: a hijacked slot would make it 1
        self.unmatched: set[str] = set()  # topics a flood went to before every reader had matched
        self.pubs: dict[str, Publisher] = {}
        self._publisher(qos.GLOBAL_TOPIC)  # now: DDS takes a while to match a new writer
        self.own = self._publisher(ROGUE_TOPIC)
        self.reg = self.node.create_publisher(String, qos.REGISTER_TOPIC, qos.registration())
        self.fake_status = self.node.create_publisher(String, qos.STATUS_TOPIC, qos.registration())
        self.node.create_subscription(Float64MultiArray, qos.GLOBAL_TOPIC,
                                      lambda m: self._heard(qos.GLOBAL_TOPIC, m), qos.large_vectors())
        self.node.create_subscription(String, qos.REGISTER_TOPIC, self._on_register, qos.registration())
        self.node.create_subscription(String, qos.STATUS_TOPIC, self._on_status, qos.registration())

    def _publisher(self, topic: str) -> Publisher:
        if topic not in self.pubs:
            self.pubs[topic] = self.node.create_publisher(Float64MultiArray, topic, qos.large_vectors())
        return self.pubs[topic]

    def send(self, attack: str, topic: str, msg: Float64MultiArray | Envelope) -> None:
        self._publisher(topic).publish(to_msg(msg) if isinstance(msg, Envelope) else msg)
        self.sent[attack] += 1

    def _register(self, attack: str, info: dict | str) -> None:
        self.reg.publish(String(data=info if isinstance(info, str) else json.dumps(info)))
        self.sent[attack] += 1

    # ---- before the fleet starts ------------------------------------------------------
    def bogus_registrations(self) -> None:
        """Registrations waiting on the transient-local topic for the server: a hijack of agent
        0's slot for the rogue's topic, unsigned and under its own key, and junk."""
        hijack = {"agent": 0, "d": self.d, "update_topic": ROGUE_TOPIC, "nonce": "0123456789abcdef",
                  "protocol": PROTOCOL}
        self._register("registration: hijack, unsigned", hijack)
        self._register("registration: hijack, own key", self.key.sign_fields(hijack))
        self._register("registration: unknown agent", {**hijack, "agent": 7})
        self._register("registration: not JSON", "{not json")
        self._register("registration: a JSON list", "[0, 1]")
        self._register("registration: bad topic name", {**hijack, "update_topic": "bad topic!!"})
        self._register("registration: agent not an integer", {**hijack, "agent": "x"})
        self._register("registration: no d", {"agent": 0, "update_topic": ROGUE_TOPIC})

    # ---- what it hears ----------------------------------------------------------------
    def _on_register(self, msg: String) -> None:
        try:
            info = json.loads(msg.data)
            agent = int(info["agent"])
        except (ValueError, KeyError, TypeError):
            return
        if agent in self.registrations or self.genuine.check_registration(info) is not None:
            return  # its own junk, or an agent it knows already
        self.registrations[agent] = info
        topic = str(info["update_topic"])
        self._publisher(topic)
        self.node.create_subscription(Float64MultiArray, topic, lambda m: self._heard(topic, m), qos.large_vectors())
        self._register("registration: replayed verbatim", info)
        self._register("registration: replayed, its topic edited", {**info, "update_topic": ROGUE_TOPIC})
        self._register("registration: replayed, its nonce edited", {**info, "nonce": "0" * 16})

    def _on_status(self, msg: String) -> None:
        info = parse_status(msg.data)  # its own junk too
        if info is not None and self.genuine.check_fields(info, "server", "status") is None:
            self.status = info
            if isinstance(info.get(WAITING), dict):
                self.waiting = info

    def _heard(self, topic: str, msg: Float64MultiArray) -> None:
        """Keep every genuine message once; an update is replayed at once (a duplicate, or of a
        phase that is over), a new round's global sets off the flood."""
        try:
            env = from_msg(msg)
        except EnvelopeError:
            return
        sig = env.extra.get(SIG)
        if sig is None or sig in self.captured or self.genuine.check(env) is not None:
            return
        env = dataclasses.replace(env, rows=env.rows.copy(), stats=env.stats.copy())  # not views of msg.data
        self.captured[sig] = (topic, env)
        self.own_subscribers = max(self.own_subscribers, self.own.get_subscription_count())
        if topic != qos.GLOBAL_TOPIC:
            self.send("replay of this round's update", topic, env)
        elif env.kind == "global" and env.round not in self.flooded and env.extra.get("done") != "1":
            self.flooded.add(env.round)
            self.flood(env)

    # ---- the flood --------------------------------------------------------------------
    def flood(self, g: Envelope) -> None:
        """Every attack, once, on the round ``g`` opens."""
        self._await_readers()
        self._replays(g.round)
        self._forged_broadcasts(g)
        for agent, info in sorted(self.registrations.items()):
            self._forged_updates(g, agent, str(info["update_topic"]))
            self._forged_refusals(agent, str(info.get("nonce")))
        self._forged_updates(g, 0, ROGUE_TOPIC)
        for topic in [qos.GLOBAL_TOPIC, ROGUE_TOPIC, *(str(i["update_topic"]) for i in self.registrations.values())]:
            self._breakage(g, topic)

    def _await_readers(self, timeout_s: float = 10.0) -> None:
        """Until the rogue's writers have matched every reader it attacks: each agent's on the
        global topic, the server's on each update topic (and its own reader of each). A round
        can be over before DDS has matched a new writer, and a VOLATILE sample published
        before the match is lost to that reader: the first flood once reached no agent."""
        want = {qos.GLOBAL_TOPIC: 1 + len(self.registrations),
                **{str(info["update_topic"]): 2 for info in self.registrations.values()}}
        end = time.monotonic() + timeout_s
        while time.monotonic() < end and any(self.pubs[t].get_subscription_count() < n for t, n in want.items()):
            time.sleep(0.01)  # matching happens in DDS's threads, not in this executor
        self.unmatched |= {t for t, n in want.items() if self.pubs[t].get_subscription_count() < n}

    def _replays(self, rnd: int) -> None:
        """Every signed message of the run's earlier rounds, unchanged; and the newest broadcast
        and update with ``run=`` edited, as if of another training run with the same keys."""
        old = [(topic, env) for topic, env in self.captured.values() if env.round < rnd]
        for topic, env in old:
            self.send(f"replay of an earlier {'broadcast' if topic == qos.GLOBAL_TOPIC else 'update'}", topic, env)
        newest = {topic == qos.GLOBAL_TOPIC: (topic, env) for topic, env in old}
        for topic, env in newest.values():
            self.send("replay with run= edited", topic, edited(env, **{RUN: OTHER_RUN}))

    def _variants(self, fake: Envelope) -> dict[str, Envelope]:
        """An ``edited`` message as it is (a real signature that no longer fits), unsigned, and
        under the rogue's own key."""
        return {"a real signature": fake, "unsigned": unsigned(fake), "own key": self.key.sign(fake)}

    def _forged_broadcasts(self, g: Envelope) -> None:
        """The server's next global before it is due, theta + 0.5; and a done=1 that would stop
        every agent."""
        ahead = edited(g, rows=[g.rows[0] + 0.5, g.rows[1]], rnd=g.round + 1)
        for how, env in self._variants(ahead).items():
            self.send(f"global one round ahead, {how}", qos.GLOBAL_TOPIC, env)
        for how, env in self._variants(edited(g, rnd=g.round + 1, done=1)).items():
            self.send(f"done=1, {how}", qos.GLOBAL_TOPIC, env)

    def _forged_updates(self, g: Envelope, agent: int, topic: str) -> None:
        """An update of this round in ``agent``'s name on ``topic``, entries of 1e3 (an honest
        y_i's stay under 1 here)."""
        big = np.full(self.d, 1e3)
        fake = make("update", g.algo, g.round, [big, big], agent=agent, eps=0, steps=300)
        self.send("update in an agent's name, unsigned", topic, fake)
        self.send("update in an agent's name, own key", topic, self.key.sign(fake))
        real = next((e for t, e in reversed(self.captured.values()) if e.agent == agent and e.kind == "update"), None)
        if real is not None:  # last round's, moved to this one: the signature no longer fits
            self.send("update in an agent's name, a real signature", topic,
                      edited(real, rows=[1e3 * real.rows[0], real.rows[1]], rnd=g.round))
        self.send("oversized update", topic, make("update", g.algo, g.round, [np.tile(big, OVERSIZE)] * 2,
                                                  agent=agent))

    def _forged_refusals(self, agent: int, nonce: str) -> None:
        """A refusal of ``agent``'s registration (its nonce is on the wire) that would make it exit."""
        refused = {"round": 0, "registered": [], "rejected": {},
                   "refused": {"agent": agent, "nonce": nonce, "reason": "rogue"}}
        texts = [refused, self.key.sign_fields(refused)]
        if self.status is not None:  # the server's real status with a refusal added
            texts.append({**self.status, "refused": refused["refused"]})
        for info in texts:
            self.fake_status.publish(String(data=json.dumps(info)))
            self.sent["refusal of an agent"] += 1

    def forged_waiting(self, insider: Signer) -> None:
        """The server's last waiting status as it is, and with a later clock and a 10^5 s wait:
        taken, either would keep a robot waiting for a server that is gone. The later one is
        also signed by ``insider``, a key of the fleet that is not the server's (a robot's). And
        junk: past the size cap, and nested past the parser's depth."""
        real = self.waiting
        labels = {**real[WAITING], SENT: str(int(real[WAITING][SENT]) + 10**12), WAIT: "100000"}
        later = {**real, WAITING: labels}
        bare = {k: v for k, v in later.items() if k not in (SIG, RUN)}
        texts = {"replayed verbatim": json.dumps(real), "later, a real signature": json.dumps(later),
                 "later, unsigned": json.dumps(bare), "later, own key": json.dumps(self.key.sign_fields(bare)),
                 "later, a robot's key": json.dumps(insider.sign_fields(bare)),
                 "past the size cap": json.dumps({**later, "pad": "x" * MAX_STATUS_CHARS}),
                 "nested past the parser's depth": "[" * 100_000 + "]" * 100_000}
        for how, text in texts.items():
            self.fake_status.publish(String(data=text))
            self.sent[f"waiting status: {how}"] += 1

    def _breakage(self, g: Envelope, topic: str) -> None:
        """Each of BREAKAGE on a message fit for ``topic``: a global, or an update."""
        ones = np.ones(self.d)
        base = g if topic == qos.GLOBAL_TOPIC else make("update", g.algo, g.round, [ones, ones], agent=0,
                                                         eps=0, steps=300)
        for name, brk in BREAKAGE.items():
            self.send(f"malformed: {name}", topic, brk(to_msg(base)))
