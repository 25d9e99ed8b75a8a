"""Registrations and the binding of broadcasts to them (msgs_adapter.registration), and the
server node's side of it driven without DDS: a ServerNode with a fake publisher and graph and
a real FedServer (after the red-team pass over the first version, issue #11)."""
from __future__ import annotations

import json
import types
from collections import Counter

import numpy as np
import pytest

from msgs_adapter.envelope import make
from msgs_adapter.registration import ACK, HELD, PROTOCOL, Registry, answers, parse

from answering import take

NONCES = [f"{i:016x}" for i in range(10)]


def info(agent: int = 1, nonce: str = NONCES[0], **more) -> dict:
    return {"agent": agent, "d": 4, "update_topic": f"/fednpg/agent_{agent}/update", "node": f"/fednpg_agent_{agent}",
            "nonce": nonce, "algo": "admm", "rho": 0.1, "protocol": PROTOCOL, **more}


def reg(agent: int = 1, nonce: str = NONCES[0]):
    return parse(json.dumps(info(agent, nonce)))[0]


def test_a_restart_is_named_at_once_and_a_replayed_older_registration_takes_nothing_away():
    """No clock decides which registration is the newer: a robot whose clock went back is named
    like any other, and a replayed old one only adds a dead process's nonce."""
    r = Registry()
    assert r.offer(reg(1, NONCES[0])) == "new" and r.offer(reg(1, NONCES[0])) == "same"
    assert r.offer(reg(1, NONCES[1])) == "renewed"  # the restart
    assert r.offer(reg(1, NONCES[0])) == "same"     # the old one replayed: both stay named
    assert r.ack() == f"1:{NONCES[0]},1:{NONCES[1]}" and r.unnamed(1, r.ack()) == []
    for n in NONCES[2:2 + HELD]:                     # a flood of old ones pushes the current one out ...
        r.offer(reg(1, n))
    assert f"1:{NONCES[1]}" not in r.ack() and len(r.ack().split(",")) == HELD
    assert r.offer(reg(1, NONCES[1])) == "renewed"  # ... until it registers again (the agent node does)
    assert f"1:{NONCES[1]}" in r.ack()


def seen(agent: int, nonce: str, at: int):
    """A registration of a process that had heard the server's clock ``at``."""
    return parse(json.dumps(info(agent, nonce, seen=str(at))))[0]


def test_replays_of_registrations_that_heard_the_server_earlier_push_none_out():
    """Three replayed old registrations after each of the agent's once kept it unnamed until
    its server_timeout_s (red-team finding): ranked by the server clock each process had heard,
    replays of earlier processes' (or of ones that heard nothing) never outrank the current."""
    r = Registry()
    r.offer(seen(1, NONCES[0], 10))
    r.offer(seen(1, NONCES[1], 20))
    assert r.offer(seen(1, NONCES[2], 30)) == "renewed" and r.by_agent[1].nonce == NONCES[2]
    for _ in range(3):                               # every cycle of the attack: replays, then the agent again
        outcomes = {r.offer(reg(1, n)) for n in NONCES[3:7]} | {r.offer(seen(1, n, 5)) for n in NONCES[7:]}
        assert outcomes == {"outranked"} and r.offer(seen(1, NONCES[2], 30)) == "same"
    assert r.unnamed(1, f"1:{NONCES[2]}") == [NONCES[0], NONCES[1]] and r.by_agent[1].nonce == NONCES[2]
    assert r.offer(reg(1, NONCES[0])) == "same"      # its own older registration: nothing changes
    assert r.offer(seen(1, NONCES[0], 40)) == "renewed"  # that process heard a later clock: first now


def test_a_restart_that_has_heard_nothing_is_held_below_and_first_once_it_has():
    r = Registry()
    r.offer(seen(1, NONCES[0], 10))
    assert r.offer(reg(1, NONCES[1])) == "held" and r.by_agent[1].nonce == NONCES[0]  # named all the same
    assert r.ack() == f"1:{NONCES[1]},1:{NONCES[0]}"
    assert r.offer(seen(1, NONCES[1], 11)) == "renewed" and r.by_agent[1].nonce == NONCES[1]
    r.offer(seen(1, NONCES[2], 12))
    r.offer(seen(1, NONCES[3], 13))
    assert r.offer(reg(1, NONCES[4])) == "outranked" and NONCES[4] not in r.ack()


def test_a_broadcast_answers_only_the_registrations_it_names():
    r = Registry()
    for a in (0, 1):
        r.offer(reg(a, NONCES[a]))
    g = make("global", "admm", 3, [np.zeros(4), np.zeros(4)], **{ACK: r.ack()}).extra
    assert answers(g, 0, NONCES[0]) and answers(g, 1, NONCES[1])
    assert not answers(g, 1, NONCES[0]) and not answers(g, 2, NONCES[2])
    assert not answers(make("global", "admm", 3, [np.zeros(4), np.zeros(4)]).extra, 0, NONCES[0])  # names none


@pytest.mark.parametrize("bad, why", [
    ("[0, 1]", "JSON object"), ("{not json", "Expecting property name"),
    (json.dumps(info(agent="x")), "invalid literal"), (json.dumps({"agent": 1}), "no 'd'"),
    (json.dumps(info(nonce="0:1,2")), "not 16 hex digits"), (json.dumps(info(nonce="a" * 17)), "not 16 hex"),
    (json.dumps(info(rho=[1])), "must be a string or a real number"), (json.dumps(info(rho="nan")), "not finite"),
    (json.dumps(info(pad="x" * 5000)), "more than 4,096: not read"), ("[" * 2000, "nested past the JSON parser"),
    (json.dumps(info(seen=5)), "seen 5 is not a server clock"), (json.dumps(info(seen="1" * 21)), "not a server"),
    (json.dumps(info(seen="-1")), "not a server clock"), (json.dumps(info(protocol="2")), "protocol '2' is not an"),
    (json.dumps(info(protocol=True)), "protocol True is not an integer"),
])
def test_a_malformed_registration_is_one_line(bad, why):
    with pytest.raises(ValueError, match=why) as err:
        parse(bad)
    assert "\n" not in str(err.value)


# ---- the server node's registration logic, without DDS ----------------------------------
class Pub:
    def __init__(self):
        self.sent, self.count, self.topic_name = [], 0, "/fednpg/global"

    def publish(self, msg):
        self.sent.append(msg)

    def get_subscription_count(self):
        return self.count


def server_node(signer=None):
    """A ServerNode of agents 0 and 1 with every ROS call faked: the graph is ``node.graph``."""
    pytest.importorskip("rclpy")
    from fednpg_server_node.config import ServerConfig
    from fednpg_server_node.node import ServerNode
    from fednpg_server_node.server import FedServer
    from msgs_adapter.registration import Registry as Reg

    n = ServerNode.__new__(ServerNode)
    n.log = []
    logger = types.SimpleNamespace(info=n.log.append, warning=n.log.append, error=n.log.append)
    n.get_logger = lambda: logger
    n.get_parameter = lambda name: types.SimpleNamespace(value=600.0)
    n.create_subscription = lambda *a, **k: None
    n.server = FedServer.fresh(ServerConfig(step="paper", obs_norm=False), [0, 1], np.zeros(4), log=n.log.append)
    n.registry, n.update_topics, n.resent_for, n.matched, n.published_ack = Reg(), set(), set(), 0, ""
    n.outranked, n.told_clock = set(), set()
    n.stamped_at, n.waiting_at, n.waiting_ack = 0, -1e9, ""
    n.absent = set()
    n.told_unknown = -1e9
    n.deadline = 0.0
    from msgs_adapter.throttle import RateLimitedLog
    n.throttled = RateLimitedLog(n.log.append)
    n.signer, n.verifier = signer, None
    n.pub, n.status = Pub(), Pub()
    n.graph = Counter()
    n._subscriber_nodes = lambda: n.graph
    return n


def register(n, agent: int, nonce: str, listening: bool = True, **more) -> None:
    from std_msgs.msg import String
    if listening:
        n.graph[f"/fednpg_agent_{agent}"] = 1
        n.pub.count = sum(n.graph.values())
    n._on_register(String(data=json.dumps(info(agent, nonce, **more))))


def named(n, agent: int, nonce: str) -> list[bool]:
    """Which of the server's publications so far the agent process ``nonce`` would act on."""
    from msgs_adapter.codec import from_msg
    return [answers(from_msg(m).extra, agent, nonce) for m in n.pub.sent]


def agent_1_missing():
    """Both agents registered and listening, round 1 broadcast, agent 0 answered; agent 1's
    node then leaves the global topic (it exits, or the DDS lease runs out behind a cut)."""
    n = server_node()
    register(n, 0, NONCES[0])
    register(n, 1, NONCES[1])
    n._broadcast(n.server.open_round())
    assert take(n.server, make("update", "admm", 1, [np.ones(4), np.ones(4)], agent=0, eps=1, ret=1.0,
                               steps=10)) is None
    n.graph["/fednpg_agent_1"], n.pub.count = 0, 1
    n._resend_to_newcomers()
    return n


def test_a_registration_heard_after_the_broadcast_gets_it_re_sent():
    """Agent 1's reader matched before the server heard its registration (the order seen over
    ROS): the next tick re-sends the phase's broadcast naming it, once."""
    n = server_node()
    register(n, 0, NONCES[0])
    n.graph["/fednpg_agent_1"], n.pub.count = 1, 2
    n._broadcast(n.server.open_round())
    n._resend_to_newcomers()             # matched, but not registered yet: nothing to send it
    register(n, 1, NONCES[1])
    for _ in range(3):
        n._resend_to_newcomers()         # the next ticks
    assert named(n, 1, NONCES[1]) == [False, True]


def test_a_restart_whose_node_shows_in_the_graph_late_gets_it_re_sent():
    """The restarted process registers before the graph shows its node: a later tick, once it
    does, re-sends (the triggers are a state, not one-shot events)."""
    n = agent_1_missing()
    register(n, 1, NONCES[2], listening=False)        # the new one: registered, its node not in the graph yet
    n.pub.count = 2
    n._resend_to_newcomers()
    n.graph["/fednpg_agent_1"] = 1
    for _ in range(3):
        n._resend_to_newcomers()
    assert named(n, 1, NONCES[2]) == [False, True] and named(n, 1, NONCES[1]) == [True, True]


def test_a_reader_the_graph_cannot_name_may_be_the_missing_agent():
    """After a partition past the lease rmw's graph showed the agent's reader again, but under
    no node name (``_NODE_NAME_UNKNOWN_``): the re-send goes for the missing agent all the same."""
    from fednpg_server_node.node import UNKNOWN_NODE
    n = agent_1_missing()
    n.graph[UNKNOWN_NODE], n.pub.count = 1, 2
    for _ in range(3):
        n._resend_to_newcomers()
    assert len(n.pub.sent) == 2


def test_a_healed_partition_gets_it_re_sent_whichever_dds_shows_first():
    """After a partition past the lease, DDS showed the agent's reader matching again before
    its node's name (a 40 s cut once cost 3 rounds, not 1, that way): the re-send waits for
    the name, then goes, once."""
    n = agent_1_missing()
    n.pub.count = 2                                   # the heal: its reader matches, no name yet
    n._resend_to_newcomers()
    n.graph["/fednpg_agent_1"] = 1                    # now the name
    for _ in range(3):
        n._resend_to_newcomers()
    assert named(n, 1, NONCES[1]) == [True, True] and len(n.pub.sent) == 2


def test_an_agent_of_another_protocol_is_refused_at_registration_and_told_why():
    """An agent older than phase ids had every reply refused as malformed, one by one, in the
    server's log only (review finding); now its registration is refused and the agent told, in
    a signed status naming its nonce, on which it exits with the reason."""
    from msgs_adapter.status import parse_status

    n = server_node()
    older = {k: v for k, v in info(0, NONCES[0]).items() if k != "protocol"}
    from std_msgs.msg import String
    n._on_register(String(data=json.dumps(older)))
    register(n, 1, NONCES[1], protocol=PROTOCOL + 1)
    told = [parse_status(m.data)["refused"] for m in n.status.sent]
    assert [(t["agent"], t["nonce"]) for t in told] == [(0, NONCES[0]), (1, NONCES[1])]
    assert told[0]["reason"].startswith("wrong protocol: agent 0 speaks no protocol version (older than phase ids)")
    assert f"agent 1 speaks protocol {PROTOCOL + 1}, this server protocol {PROTOCOL}" in told[1]["reason"]
    assert n.registry.ack() == "" and n.server.state.rejected["wrong protocol"] == 2


def test_a_keyless_flood_of_unknown_ids_is_told_once_a_second():
    """An id outside the fleet is told (a signed refusal) although no key of the fleet signs it;
    a flood of them gets one status a second, and every one is counted."""
    from cryptography.hazmat.primitives.asymmetric.ed25519 import Ed25519PrivateKey
    from msgs_adapter.signing import Signer

    n = server_node(Signer(Ed25519PrivateKey.generate(), "server", "run1"))
    for nonce in NONCES:
        register(n, 9, nonce, listening=False)
    assert len(n.status.sent) == 1 and "unknown agent: agent 9" in n.status.sent[0].data
    assert n.server.state.rejected["unknown agent"] == len(NONCES)


# ---- the agent node's wait for its server (server_timeout_s), without DDS -----------------
class FakeAgent:
    """What the agent node asks of its FedAgent here: a global older than the newest taken is refused."""

    def __init__(self, heard: int):
        self.id, self.heard, self.changed, self.report = 0, heard, False, None

    def handle(self, env):
        from msgs_adapter.envelope import EnvelopeError
        if env.kind == "global" and env.round <= self.heard:
            raise EnvelopeError(f"global of round {env.round}, but this agent has taken round {self.heard}'s")
        if env.kind == "global":
            self.heard = env.round
        return None


def agent_node(heard: int, server_timeout_s: float = 100.0):
    """An AgentNode (agent 0, registration NONCES[0]) with every ROS call faked, silent for 50 s."""
    pytest.importorskip("rclpy")
    import time

    from fednpg_agent_node.node import AgentNode
    from msgs_adapter.throttle import RateLimitedLog
    from std_msgs.msg import String

    n = AgentNode.__new__(AgentNode)
    n.log = []
    logger = types.SimpleNamespace(info=n.log.append, warning=n.log.append, error=n.log.append)
    n.get_logger = lambda: logger
    n.verifier, n.nonce, n.agent, n.restored, n.ring = None, NONCES[0], FakeAgent(heard), True, None
    n.ignored, n.ignored_at, n.throttled, n.done, n.failure = 0, -1e9, RateLimitedLog(n.log.append), False, None
    n.register, n.registration, n.registered_at = Pub(), String(data=json.dumps(info(0))), time.monotonic()
    n.reg_info, n.echoed, n.to_echo, n.signer, n.named = info(0), 0, 0, None, False
    n.server_timeout_s = server_timeout_s
    n.heard_at, n.server_wait_s, n.server_at, n.acted_at = time.monotonic() - 50.0, 0.0, 0, 0
    return n


def broadcast(rnd: int, kind: str = "global", **extra):
    from msgs_adapter.codec import to_msg
    rows = [np.zeros(4), np.zeros(4)] if kind == "global" else [np.zeros(4)]
    return to_msg(make(kind, "admm", rnd, rows, **{ACK: f"0:{NONCES[0]}", **extra}))


def test_a_replayed_broadcast_of_an_older_round_keeps_no_dead_server_agent_waiting():
    """A validly signed broadcast recorded while this agent ran names its registration; replayed
    after the server died, one of an older round than the newest the agent took (which it
    refuses) must not count as the server being alive, or the agent would wait for ever."""
    n = agent_node(heard=5)
    before = n.heard_at
    for rnd in (3, 4):
        n._on_global(broadcast(rnd))
        n._on_global(broadcast(rnd, "probe"))
    assert n.heard_at == before and n.ignored == 2
    n._on_global(broadcast(5, "probe"))  # the open round's phase, re-sent: the server is alive
    assert n.heard_at > before


def test_a_replay_of_the_open_phase_keeps_no_dead_server_agent_waiting():
    """A copy of the open phase's broadcast names the agent's registration and its round, like
    the server's own re-send: only the server's clock, signed in it, tells them apart. A replay
    repeats one the agent took already; a re-send is later."""
    from msgs_adapter.codec import from_msg
    from msgs_adapter.registration import stamp
    n = agent_node(heard=5)
    first = n.heard_at
    n._on_global(broadcast(5, "probe", at="1700000000000000001"))
    taken = n.heard_at
    assert taken > first
    for at in ("1700000000000000001", "1700000000000000000", "1" * 10):  # a replay, an earlier one, a short one
        n._on_global(broadcast(5, "probe", at=at))
    assert n.heard_at == taken
    # beyond any clock: would outrank every genuine stamp; not a number int() reads: a traceback
    for at in ("9" * 4400, "²", "-1", "+5"):
        assert stamp(from_msg(broadcast(5, "probe", at=at)).extra) is None
    n.verifier = types.SimpleNamespace(check=lambda env: None)  # a signed fleet: a stamp-less broadcast is old
    n._on_global(broadcast(5, "probe"))
    assert n.heard_at == taken
    n.verifier = None
    n._on_global(broadcast(5, "probe", at="1700000000000000002"))      # the server re-sends: alive
    assert n.heard_at > taken


def test_a_dead_servers_probe_replayed_after_the_live_ones_is_not_acted_on():
    """A server restarted mid-round probes along another y; a replay of the dead server's probe
    (validly signed, naming this agent's registration) would make the agent measure along it and
    refuse the live server's trial. One server's broadcasts arrive in order: an older clock than
    the newest acted on is a replay (review finding)."""
    n = agent_node(heard=5)
    seen = []
    handle = n.agent.handle
    n.agent.handle = lambda env: seen.append(env.extra["at"]) or handle(env)
    n._on_global(broadcast(5, "probe", at="1700000000000000009"))  # the live server's
    n._on_global(broadcast(5, "probe", at="1700000000000000001"))  # the dead one's, replayed
    n._on_global(broadcast(5, "trial", at="1700000000000000010"))
    assert seen == ["1700000000000000009", "1700000000000000010"] and n.ignored == 1
    assert any("replayed: kind=probe round=5 is older" in line for line in n.log)


def test_every_broadcast_carries_a_later_server_clock():
    """Each publish, a re-send of the same phase included, is stamped afresh."""
    from msgs_adapter.codec import from_msg
    from msgs_adapter.registration import stamp
    n = server_node()
    register(n, 0, NONCES[0])
    n._broadcast(n.server.open_round())
    n._publish(n.server.resend())
    first, second = (stamp(from_msg(m).extra) for m in n.pub.sent[-2:])
    assert first is not None and second > first
    n.stamped_at += 10**12                          # the clock was set back by 1000 s mid-run
    n._publish(n.server.resend())
    assert stamp(from_msg(n.pub.sent[-1]).extra) == n.stamped_at > second


def test_every_broadcast_announces_its_phase_deadline_as_ros2_param_set_left_it():
    """round_timeout_s can be raised at run time (ros2 param set): the agents, started with a
    server_timeout_s made for the old value, learn the new deadline from each broadcast."""
    from msgs_adapter.codec import from_msg
    n = server_node()
    register(n, 0, NONCES[0])
    n._broadcast(n.server.open_round())
    assert from_msg(n.pub.sent[-1]).extra["wait"] == "600"
    n.get_parameter = lambda name: types.SimpleNamespace(value=3600.0)
    n._publish(n.server.resend())                   # a re-send in the same phase: the new value
    assert from_msg(n.pub.sent[-1]).extra["wait"] == "3600"
    n._broadcast(n.server.broadcast)
    n.get_parameter = lambda name: types.SimpleNamespace(value=60.0)
    n._publish(n.server.resend())                   # lowered: this phase's deadline still holds
    assert int(from_msg(n.pub.sent[-1]).extra["wait"]) >= 3599


def test_an_agent_waits_for_twice_the_deadline_its_server_announces_if_longer():
    """Launched with server_timeout_s = 100, the agent does not take a server that announced a
    3600 s phase for gone after 150 s of silence; after a 10 s phase it does."""
    import time
    n = agent_node(heard=0)
    n._on_global(broadcast(1, wait="3600"))
    n.heard_at -= 150.0
    n._check_server()
    assert not n.done
    n._on_global(broadcast(1, "probe", wait="10"))
    n.heard_at = time.monotonic() - 150.0
    n._check_server()
    assert n.done and n.failure.startswith("no broadcast or waiting status naming agent 0's registration for 150 s")
    for bad in ("nan", "inf", "-5", "x"):           # a broken label falls back to server_timeout_s
        n = agent_node(heard=0)
        n._on_global(broadcast(1, wait=bad))
        n.heard_at -= 150.0
        n._check_server()
        assert n.done, bad


# ---- before round 1: the server's waiting status as a sign of life -------------------------
def waiting_of(msg) -> dict:
    return json.loads(msg.data)["waiting"]


def test_a_server_waiting_for_its_first_round_says_so_naming_the_registrations_it_holds():
    """Before round 1 a server broadcasts nothing for as long as its quorum takes (start_timeout_s
    + quorum_timeout_s, past an agent's default server_timeout_s): its waiting status, every
    WAITING_EVERY_S and a second after a registration new to it, tells its agents it lives."""
    from fednpg_server_node.node import WAITING_EVERY_S
    from msgs_adapter.registration import announced_wait, stamp
    n = server_node()
    n._tell_waiting()
    assert n.status.sent == []                       # it holds no registration: it would name nobody
    register(n, 0, NONCES[0])
    n._tell_waiting()
    n._tell_waiting()                                # at once again: nothing new to say
    (first,) = [waiting_of(m) for m in n.status.sent]
    assert answers(first, 0, NONCES[0]) and announced_wait(first) == WAITING_EVERY_S and stamp(first) == n.stamped_at
    register(n, 0, NONCES[1])                        # a restart of agent 0: named after a second
    n._tell_waiting()
    assert len(n.status.sent) == 1
    n.waiting_at -= 1.0
    n._tell_waiting()
    assert answers(waiting_of(n.status.sent[-1]), 0, NONCES[1])
    n._tell_waiting()
    n.waiting_at -= WAITING_EVERY_S                  # nothing new, and WAITING_EVERY_S passed
    n._tell_waiting()
    stamps = [stamp(waiting_of(m)) for m in n.status.sent]
    assert len(stamps) == 3 and stamps == sorted(set(stamps))


def test_an_agent_takes_a_waiting_status_naming_it_as_a_sign_of_life_once():
    """A status naming another process's registration, a replay of one taken, a malformed one
    and, in a signed fleet, an unsigned one keep no agent waiting for a dead server."""
    from msgs_adapter.status import status
    from std_msgs.msg import String

    def st(ack: str = f"0:{NONCES[0]}", at: str = "1700000000000000001") -> String:
        return String(data=status(0, [0], {}, None, waiting={"reg": ack, "wait": "10", "at": at}))

    n = agent_node(heard=0)
    before = n.heard_at
    n._on_status(st(ack=f"0:{NONCES[1]},1:{NONCES[0]}"))  # another process of agent 0; agent 1's
    assert n.heard_at == before
    n._on_status(st())
    taken = n.heard_at
    assert taken > before and n.server_wait_s == 10.0 and not n.done
    n._on_status(st())                                   # replayed
    for bad in ('{"waiting": [1]}', '{"waiting": {"reg": 5}}', '{"waiting": "0:%s"}' % NONCES[0], "[]", "x",
                "[" * 100000 + "]" * 100000, '{"refused": "x"}', '{"pad": "%s"}' % ("x" * (1 << 20))):
        n._on_status(String(data=bad))
    assert n.heard_at == taken and not n.done and n.log == []
    n.verifier = types.SimpleNamespace(check_fields=lambda info, who, what: None)  # a signed fleet: genuine
    mine = f"0:{NONCES[0]}"
    for labels in ({"reg": mine, "at": 5, "wait": "10"}, {"reg": mine, "wait": "10"},
                   {"reg": mine, "at": "1" + "0" * 30}):  # no stamp a clock gives: no sign of life
        n._on_status(String(data=json.dumps({"waiting": labels})))
    for i, wait in enumerate(([1], "1" + "0" * 4000, 10 ** 4000, "nan")):  # a wait no one can take: none
        n.server_wait_s = 5.0
        n._on_status(String(data=json.dumps({"waiting": {"reg": mine, "at": f"17000000000000000{10 + i}",
                                                         "wait": wait}})))
        assert n.server_wait_s == 0.0 and n.server_at == int(f"17000000000000000{10 + i}")
    assert n.log == [] and not n.done
    taken = n.heard_at
    n.verifier = types.SimpleNamespace(check_fields=lambda info, who, what: f"forged: {what} not signed by {who}")
    n._on_status(st(at="1700000000000000009"))
    assert n.heard_at == taken and any("ignored waiting status: forged: waiting status" in x for x in n.log)


def test_a_waiting_status_that_has_lost_an_agents_registration_makes_it_register_again():
    """Replayed old registrations can push an agent's nonce out of the server's HELD; a waiting
    server broadcasts nothing that would tell the agent, so its status does."""
    from std_msgs.msg import String
    n = agent_node(heard=0)
    n.registered_at -= 60.0
    n._on_status(String(data=json.dumps({"waiting": {"reg": f"0:{NONCES[1]}", "at": "5", "wait": "10"}})))
    n._echo()                                        # its ECHO_S timer: echoing the status's clock
    assert [json.loads(m.data).get("seen") for m in n.register.sent] == ["5"]
    n._on_status(String(data=json.dumps({"waiting": {"reg": f"0:{NONCES[1]}", "at": "5", "wait": "10"}})))
    assert len(n.register.sent) == 1                 # the same clock, within REREGISTER_S: nothing
    n.registered_at -= 60.0
    n._on_status(String(data=json.dumps({"waiting": {"reg": f"0:{NONCES[1]}", "at": "5", "wait": "10"}})))
    assert len(n.register.sent) == 2                 # ... after it: the same registration again
    n._on_status(String(data=json.dumps({"round": 0, "registered": [0]})))  # no waiting server: nothing
    n.registered_at -= 60.0
    n._on_status(String(data=json.dumps({"round": 0, "registered": [0]})))
    assert len(n.register.sent) == 2


def test_a_signed_waiting_status_is_verified_end_to_end():
    """The server's signature covers the waiting labels: the agent takes the genuine one, and
    one whose stamp was changed in transit is refused."""
    from cryptography.hazmat.primitives.asymmetric.ed25519 import Ed25519PrivateKey
    from msgs_adapter.signing import SERVER, Signer, Verifier
    from std_msgs.msg import String

    key = Ed25519PrivateKey.generate()
    server = server_node(Signer(key, SERVER, "run1"))
    register(server, 0, NONCES[0])
    server._tell_waiting()
    genuine = server.status.sent[-1].data
    agent = agent_node(heard=0)
    agent.verifier = Verifier({SERVER: key.public_key()}, run="run1")
    forged = json.loads(genuine)
    forged["waiting"]["at"] = str(int(forged["waiting"]["at"]) + 10**12)
    before = agent.heard_at
    agent._on_status(String(data=json.dumps(forged)))
    assert agent.heard_at == before
    agent._on_status(String(data=genuine))
    assert agent.heard_at > before and agent.server_at == int(json.loads(genuine)["waiting"]["at"])


def test_the_round_loop_says_it_waits_until_its_first_round_opens_and_never_after():
    import time

    from fednpg_server_node.config import ServerConfig
    n = server_node()
    n.done, n.opened, n.iterations, n.recorder_node, n.quorum_timeout = False, False, 5, "", 0.0
    n.cfg = ServerConfig(min_agents=2)
    n.t_start = n.progress_at = n.last_wait_log = time.monotonic()
    n.health = None
    register(n, 0, NONCES[0])
    n._tick()                                        # agent 1 missing: round 1 cannot open
    assert len(n.status.sent) == 1 and "waiting" in json.loads(n.status.sent[0].data) and n.pub.sent == []
    register(n, 1, NONCES[1])
    n._tick()                                        # both here: round 1 opens
    assert n.opened and len(n.pub.sent) == 1
    n.waiting_at -= 100.0
    n._tick()
    assert all("waiting" not in json.loads(m.data) for m in n.status.sent[1:])


def test_a_status_is_read_only_within_its_size_cap_and_the_parsers_depth():
    """An honest waiting status naming an agent, padded past MAX_STATUS_CHARS, is not read
    (the agent would otherwise parse megabytes per message); a nested one is not either."""
    from msgs_adapter.status import MAX_STATUS_CHARS, parse_status, status

    text = status(0, [0], {}, None, waiting={"reg": f"0:{NONCES[0]}", "wait": "10", "at": "1700000000000000001"})
    info = json.loads(text)
    pad = MAX_STATUS_CHARS - len(json.dumps({**info, "pad": ""}))
    assert parse_status(json.dumps({**info, "pad": "x" * pad}))["waiting"]["reg"] == f"0:{NONCES[0]}"
    assert parse_status(json.dumps({**info, "pad": "x" * (pad + 1)})) is None
    assert parse_status("[" * 100_000 + "]" * 100_000) is None and parse_status("[1]") is None


def test_a_restart_outranked_by_its_earlier_processes_is_answered_within_the_phase():
    """A robot restarted mid-round after three earlier processes that heard the server (or
    replays of them): its first registration, echoing no clock, is left unnamed; the server
    re-sends the phase, which tells it the clock; it registers again within ECHO_S, echoing it,
    is ranked first and the phase is re-sent naming it. Nothing waits for the next phase; the
    restart, which may be honest, is logged, not counted as a rejection."""
    server = server_node()
    for i, n in enumerate(NONCES[1:4]):
        register(server, 0, n, seen=str(10 + i))
    register(server, 1, NONCES[9])
    server._broadcast(server.server.open_round())
    agent = agent_node(heard=0)                      # the restart: agent 0, nonce NONCES[0]
    server._on_register(agent.registration)
    assert not server.server.state.rejected and any("registration of agent 0 (nonce" in x for x in server.log)
    server._resend_to_newcomers()
    agent._on_global(server.pub.sent[-1])            # not named, but this server's clock
    agent._echo()                                    # its ECHO_S timer
    assert len(agent.register.sent) == 1 and json.loads(agent.register.sent[0].data)["seen"] == str(agent.echoed)
    server._on_register(agent.register.sent[0])
    for _ in range(3):
        server._resend_to_newcomers()
    assert named(server, 0, NONCES[0]) == [False, False, True]
    assert named(server, 0, NONCES[3]) == [True, True, True]


def test_replays_after_each_re_registration_keep_no_agent_unnamed():
    """The red-team finding, end to end on the two nodes without DDS: a keyless node replays
    three of agent 0's old signed registrations after each of the agent's registrations, as
    fast as it likes; every broadcast after the agent heard the server's clock names it."""
    server = server_node()
    agent = agent_node(heard=0)
    old = [json.dumps(info(0, n)) for n in NONCES[1:4]]

    def replay_old():
        from std_msgs.msg import String
        for text in old:
            server._on_register(String(data=text))

    register(server, 1, NONCES[9])
    server.graph["/fednpg_agent_0"] = 1
    server._on_register(agent.registration)
    replay_old()                                     # pushes the first registration (echoing nothing) out
    server._broadcast(server.server.open_round())
    for _ in range(4):                               # the agent hears, registers again, the replays follow
        agent.registered_at -= 60.0
        agent._on_global(server.pub.sent[-1])
        agent._echo()
        for msg in agent.register.sent:
            server._on_register(msg)
        agent.register.sent.clear()
        replay_old()
        server._resend_to_newcomers()
    heard = named(server, 0, NONCES[0])
    assert heard[0] is False and len(heard) >= 2 and all(heard[1:]) and agent.named
    assert server.registry.by_agent[0].nonce == NONCES[0] and f"0:{NONCES[0]}" in server.registry.ack()


def test_a_burst_of_old_clocks_makes_one_registration_echoing_the_newest():
    """A late joiner reads up to 100 old waiting statuses (the status topic is transient
    local), none naming it: it registers again once per ECHO_S, echoing the newest clock, not
    once per status (red-team review); and a status whose clock could not raise the echo is
    not verified."""
    from std_msgs.msg import String
    n = agent_node(heard=0)
    checked = []
    n.verifier = types.SimpleNamespace(check_fields=lambda info, who, what: checked.append(what))
    for at in range(1700000000000000001, 1700000000000000101):
        n._on_status(String(data=json.dumps({"waiting": {"reg": f"0:{NONCES[1]}", "at": str(at), "wait": "10"}})))
    n._echo()
    n._echo()
    assert [json.loads(m.data)["seen"] for m in n.register.sent] == ["1700000000000000100"]
    n._on_status(String(data=json.dumps({"waiting": {"reg": f"0:{NONCES[1]}", "at": "5", "wait": "10"}})))
    assert len(checked) == 100


def test_a_process_named_from_the_start_echoes_the_first_clock_that_named_it():
    """Named by its first registration, which echoes no clock, a process ranked below any
    earlier launch's registrations that had heard one: three replayed after its last reply
    would push it out, and the run's done=1 would not name it (red-team review). Once named,
    it registers again, once, echoing that broadcast's clock."""
    server = server_node()
    agent = agent_node(heard=0)
    register(server, 1, NONCES[9])
    server.graph["/fednpg_agent_0"] = 1
    server._on_register(agent.registration)
    server._broadcast(server.server.open_round())
    agent._on_global(server.pub.sent[-1])            # names it
    agent._echo()
    for msg in agent.register.sent:
        server._on_register(msg)
    for i, n in enumerate(NONCES[1:4]):             # an earlier launch's, which had heard its clock
        register(server, 0, n, seen=str(1000 + i))
    agent._on_global(server.pub.sent[-1])
    agent._echo()
    assert len(agent.register.sent) == 1 and f"0:{NONCES[0]}" in server.registry.ack()
