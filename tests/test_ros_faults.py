"""A compromised robot (it holds agent 1's key) publishing malformed, stale, foreign, forged
and duplicate messages over real DDS, and a forged broadcast that would stop every agent:
none is aggregated or obeyed, each is logged and counted, nothing crashes."""
from __future__ import annotations

import json
import re
import time

import numpy as np

# rosutil first: it skips the module without rclpy
from rosutil import Probe, fresh_domain, metrics_rows, wait_for, waiting_fleet, waiting_stamps  # noqa: I001

from msgs_adapter.dds_env import apply_large_message_profile

apply_large_message_profile()

from std_msgs.msg import Float64MultiArray, MultiArrayDimension, String  # noqa: E402

from fednpg.config import from_dict  # noqa: E402
from fednpg.launch import Federation, LaunchOptions, node_params, prepare, ros_env, write_params  # noqa: E402
from fednpg.runs import run_id  # noqa: E402
from fednpg_server_node import checkpoint  # noqa: E402
from msgs_adapter import qos  # noqa: E402
from msgs_adapter.codec import from_msg, to_msg  # noqa: E402
from msgs_adapter.envelope import make  # noqa: E402
from msgs_adapter.moments import Moments  # noqa: E402
from msgs_adapter.node_main import subscriber_nodes  # noqa: E402
from msgs_adapter.registration import PROTOCOL  # noqa: E402
from msgs_adapter.signing import Signer  # noqa: E402
from msgs_adapter.status import parse_status  # noqa: E402

ROGUE_TOPIC = "/rogue/fednpg/agent_1/update"
NONCE = "0123456789abcdef"  # registrations carry one (16 hex digits), or are malformed


def bad_messages(rnd: int, d: int, sign) -> dict[str, Float64MultiArray]:
    ok = np.full(d, 1e-3)
    short = to_msg(make("update", "admm", rnd, [ok, ok], agent=1))
    short.data = short.data[:-1]
    nan_msg = to_msg(make("update", "admm", rnd, [ok, ok], agent=1))
    nan_msg.data[5] = float("nan")
    one_dim = to_msg(make("update", "admm", rnd, [ok, ok], agent=1))
    one_dim.layout.dim = [one_dim.layout.dim[0]]
    old_version = to_msg(make("update", "admm", rnd, [ok, ok], agent=1))
    old_version.layout.dim[0] = MultiArrayDimension(
        label=old_version.layout.dim[0].label.replace("fednpg/1", "fednpg/0"), size=2, stride=2 * d)
    return {
        "wrong length": short,
        "NaN": nan_msg,
        "one dim": one_dim,
        "old version": old_version,
        "stale": to_msg(sign(make("update", "admm", rnd - 1, [1e6 * ok, ok], agent=1))),
        "unknown agent, no key": to_msg(sign(make("update", "admm", rnd, [1e6 * ok, ok], agent=9))),
        "in agent 0's name": to_msg(sign(make("update", "admm", rnd, [1e6 * ok, ok], agent=0, eps=0, steps=300))),
        "too large": to_msg(sign(make("update", "admm", rnd, [np.tile(ok, 50), np.tile(ok, 50)], agent=1))),
    }


def assert_throttled(lines: list[str], counted: dict[str, int], interval_s: float) -> None:
    """The server's rejection lines (``rejected: <category>: ...``, ``... (and N more '<category>'
    since the last such line)``, ``rejected: N more '<category>' in the last ...``) against its
    counts: each category logged, its lines ``interval_s`` apart, and lines plus held-back
    counts adding up to the count."""
    logged: dict[str, list[float]] = {}
    held: dict[str, int] = {}
    for line in lines:
        stamp, text = float(line.split("] [")[1].split("]")[0]), line.split("rejected: ", 1)[1]
        if m := re.fullmatch(r"(\d+) more '([^']+)' in the last .*", text):
            held[m[2]] = held.get(m[2], 0) + int(m[1])
            continue
        category = text.split(":", 1)[0]
        logged.setdefault(category, []).append(stamp)
        if m := re.search(r" \(and (\d+) more '([^']+)' since the last such line\)$", text):
            assert m[2] == category, line
            held[category] = held.get(category, 0) + int(m[1])
    assert set(logged) == set(counted), (logged, counted)
    for category, stamps in logged.items():
        assert all(b - a > interval_s - 0.1 for a, b in zip(stamps, stamps[1:])), (category, stamps)
        assert len(stamps) + held.get(category, 0) == counted[category], (category, stamps, held, counted)


def test_rogue_messages_are_rejected_counted_and_left_out(tmp_path):
    domain = fresh_domain()
    cfg = from_dict({"env": "Swimmer-v4", "agents": 2, "iterations": 2, "steps": 300, "seed": 1,
                     "keep_checkpoints": 0})
    out = tmp_path / "run"
    prepare(cfg, out)
    server_p, agents_p = node_params(cfg, out, LaunchOptions(round_timeout_s=8))
    fed = Federation(out, ros_env(domain))
    probe = Probe(domain, "rogue")
    node, executor = probe.node, probe.executor
    seen: dict[str, object] = {}
    d = int(checkpoint.load(checkpoint.path_for(out / "checkpoints", 0))[0].theta.size)
    agent1 = Signer.load(out / "keys" / "nodes" / "agent_1", "agent_1", run_id(out))  # the compromised robot's key
    # this fleet's own keys, as an earlier training run with them signed its messages
    earlier = {name: Signer.load(out / "keys" / "nodes" / name, name, "0123456789abcdef") for name in ("server", "agent_1")}
    pub = node.create_publisher(Float64MultiArray, ROGUE_TOPIC, qos.large_vectors())
    glob = node.create_publisher(Float64MultiArray, qos.GLOBAL_TOPIC, qos.large_vectors())
    reg = node.create_publisher(String, qos.REGISTER_TOPIC, qos.registration())
    statuses: list[dict] = []
    node.create_subscription(String, qos.STATUS_TOPIC, lambda m: statuses.append(json.loads(m.data)), qos.registration())

    def on_global(m):
        env = from_msg(m)
        if env.kind != "global" or env.round != 1 or "sent" in seen:
            return
        # a VOLATILE sample sent before this writer matched agent 0's reader is lost to it (seen
        # twice under load: agent 0 logged none of the forged broadcasts); as rogue.py does. This
        # probe's own reader of the topic matches first, so count every reader the graph shows
        def agent_matched() -> bool:
            graph = subscriber_nodes(node, qos.GLOBAL_TOPIC)
            return (any(name.endswith("/fednpg_agent_0") for name in graph)
                    and glob.get_subscription_count() >= sum(graph.values()))
        wait_for(agent_matched, 10, "agent 0's reader of the rogue's globals", step=0.01)
        for msg in bad_messages(1, d, agent1.sign).values():
            pub.publish(msg)
        mine = np.linspace(-1e-3, 1e-3, d)
        seen_obs = Moments.of(np.random.default_rng(1).standard_normal((300, env.moments.mean.size))).vector()
        ans = env.extra["ph"]  # the broadcast it answers
        pub.publish(to_msg(agent1.sign(make("update", "admm", 1, [mine, mine], agent=1, eps=0, steps=300,
                                            stats=seen_obs, ans=ans))))
        pub.publish(to_msg(agent1.sign(make("update", "admm", 1, [1e6 * mine, mine], agent=1, eps=0,
                                            steps=300, stats=seen_obs, ans=ans))))  # duplicate
        # the server's next broadcast, one round ahead, theta + 0.5 and done=1: unsigned, then
        # signed with the robot's own key; the agents must neither run it nor stop
        fake = make("global", "admm", 2, [env.rows[0] + 0.5, env.rows[1]], agents="0,1", done=1)
        glob.publish(to_msg(fake))
        glob.publish(to_msg(agent1.sign(fake)))
        # replayed from an earlier run with the same keys: the server's global, agent 1's update
        glob.publish(to_msg(earlier["server"].sign(make("global", "admm", 2, [env.rows[0] + 0.5, env.rows[1]],
                                                        agents="0,1"))))
        pub.publish(to_msg(earlier["agent_1"].sign(make("update", "admm", 1, [mine, mine], agent=1, eps=0,
                                                        steps=300, stats=seen_obs))))
        seen["sent"], seen["mine"] = True, mine

    node.create_subscription(Float64MultiArray, qos.GLOBAL_TOPIC, on_global, qos.large_vectors())
    try:
        hijack = {"agent": 0, "d": d, "update_topic": ROGUE_TOPIC, "nonce": NONCE, "protocol": PROTOCOL}
        reg.publish(String(data=json.dumps(hijack)))  # unsigned
        reg.publish(String(data=json.dumps(agent1.sign_fields(hijack))))
        reg.publish(String(data=json.dumps(agent1.sign_fields({**hijack, "agent": 1}))))
        reg.publish(String(data="{not json"))  # a malformed registration is rejected too
        reg.publish(String(data=json.dumps({**hijack, "update_topic": "bad_topic!!"})))  # crashed the server
        fed.start_nodes(server_p, agents_p[:1])

        def finished():
            executor.spin_once(timeout_sec=0.1)
            return fed.procs["server"].poll() is not None
        wait_for(finished, 180, "the server to finish its round", step=0)
    finally:
        fed.stop()
        fed.clean_shm()
        probe.close()
    assert fed.procs["server"].returncode == 0
    state = checkpoint.load(checkpoint.path_for(out / "checkpoints", 1))[0]
    # y is the honest agent 0's y_i and the robot's own valid one: nothing else entered it (this
    # test's reader of agent 0's topic may match after its first reply: the server's copy is read)
    assert np.array_equal(state.y, np.mean([state.y_agents[0], seen["mine"]], axis=0))
    assert np.array_equal(state.y_agents[1], seen["mine"])
    rejected = dict(checkpoint.load(checkpoint.path_for(out / "checkpoints", 2))[0].rejected)
    counted = dict(rejected)
    # 4 malformed on the wire + 2 registrations; agent 9 has no key; agent 0's registration and
    # update in the robot's hand are forgeries
    # the second update of agent 1 is a duplicate, or, if agent 0's answer closed the phase
    # first, one of a phase that is over: rejected either way
    late = rejected.pop("duplicate", 0) + rejected.pop("wrong phase", 0)
    assert late == 1 and rejected == {"malformed": 6, "stale": 1, "unsigned": 2, "forged": 2, "too large": 1,
                                      "other run": 1}, rejected
    rows = metrics_rows(out)
    assert rows[0]["participants"] == "2" and rows[1]["participants"] == "1"  # the rogue sits round 2 out
    log = (out / "logs" / "server.log").read_text()
    rejected_lines = [line for line in log.splitlines() if "rejected:" in line]
    # a flood is one line per category per 5 s, and the round's end says how many went unlogged:
    # however the bursts fall in time (the rogue's registrations come before agent 0 starts, the
    # rest in its first round), each category is logged, 5 s apart at most once, and every
    # rejection is either a line or counted in one
    assert_throttled(rejected_lines, counted, interval_s=5.0)
    firsts = [line for line in rejected_lines if " more " not in line]
    assert any("more 'malformed'" in line for line in rejected_lines), rejected_lines
    assert any("too large: 3,89" in line and "refused unread" in line for line in firsts)
    assert any("claims to be from agent_0, signed by agent_1" in line for line in rejected_lines)
    assert all(len(line) < 400 for line in rejected_lines) and "Traceback" not in log
    assert statuses and statuses[-1]["rejected"].get("malformed") == 6
    agent_log = (out / "logs" / "agent_0.log").read_text()
    assert "ignored broadcast: unsigned" in agent_log and "ignored broadcast: forged" in agent_log
    assert "ignored broadcast: other run: kind=global round=2 from server is validly signed but of run 0123" in agent_log
    assert "shutting down" in agent_log and agent_log.count("shutting down") == 1  # on the real done only


def test_a_wrong_size_agent_is_told_and_exits_and_a_forged_refusal_stops_nobody(tmp_path):
    """Agent 0's policy is not the server's size: the server refuses its registration (one
    line) in a signed status, and the agent exits with the reason instead of waiting for
    ever. A rogue's refusal of agent 1 (unsigned, or signed by agent 1's own key, which it
    holds) is ignored: agent 1 stays."""
    domain = fresh_domain()
    cfg = from_dict({"env": "Swimmer-v4", "agents": 2, "iterations": 2, "steps": 300, "seed": 1})
    out = tmp_path / "run"
    prepare(cfg, out)
    server_p, agents_p = node_params(cfg, out, LaunchOptions())
    agents_p[0]["hidden"] = [8]
    fed = Federation(out, ros_env(domain))
    probe = Probe(domain, "rogue")
    agent1 = Signer.load(out / "keys" / "nodes" / "agent_1", "agent_1")
    fake = probe.node.create_publisher(String, qos.STATUS_TOPIC, qos.registration())

    def refuse_agent_1(msg):
        info = json.loads(msg.data)
        if info["agent"] == 1:
            refused = {"round": 0, "registered": [], "rejected": {},
                       "refused": {"agent": 1, "nonce": info["nonce"], "reason": "rogue"}}
            fake.publish(String(data=json.dumps(refused)))
            fake.publish(String(data=json.dumps(agent1.sign_fields(refused))))
    probe.node.create_subscription(String, qos.REGISTER_TOPIC, refuse_agent_1, qos.registration())
    try:
        fed.start_nodes(server_p, agents_p)

        def settled():
            probe.executor.spin_once(timeout_sec=0.1)
            log = (out / "logs" / "agent_1.log").read_text()
            registered = "agent 1 registered" in (out / "logs" / "server.log").read_text()
            return fed.procs["agent_0"].poll() is not None and log.count("ignored refusal") >= 2 and registered
        wait_for(settled, 60, "agent 0 to exit and agent 1 to ignore the rogue's refusals", step=0)
        assert fed.procs["agent_1"].poll() is None and fed.procs["server"].poll() is None
    finally:
        fed.stop()
        fed.clean_shm()
        probe.close()
    assert fed.procs["agent_0"].returncode == 2
    agent_log = (out / "logs" / "agent_0.log").read_text()
    d = checkpoint.load(checkpoint.path_for(out / "checkpoints", 0))[0].theta.size
    errors = [line for line in agent_log.splitlines() if "error" in line]
    assert errors[-1].startswith("fednpg_agent: error: the server refused agent 0's registration: wrong size: "
                                 "agent 0's policy has d=") and f"the server's d={d}" in errors[-1], agent_log
    assert "Traceback" not in agent_log
    server_log = (out / "logs" / "server.log").read_text()
    assert "rejected: registration refused, agent told: wrong size: agent 0's policy" in server_log
    assert "agent 1 registered" in server_log
    agent_log = (out / "logs" / "agent_1.log").read_text()
    assert "ignored refusal: unsigned: refusal claims to be from server" in agent_log
    assert "ignored refusal: forged: refusal claims to be from server, signed by no key" in agent_log


def test_a_first_launchs_done_and_registrations_replayed_steer_no_agent_of_the_extended_run(tmp_path):
    """A finished 1-round run is extended to 3 rounds (as ``fednpg run --resume --iterations 3``)
    under the same run id and keys, so its round numbers repeat the first launch's. A rogue
    replays, unchanged, the first launch's recorded globals (round 1's, which would choose a
    restore point, and the done=1, which would stop the agents) to the new agents before their
    server is up, then those and every recorded registration (which would take each agent's
    slot from its running process) for the whole run. None is obeyed; the run finishes,
    equal to the uninterrupted simulator bit for bit."""
    from fednpg import cli
    from fednpg.launch import write_param_files
    from fednpg.simulate import simulate
    from msgs_adapter.mcap_io import read_log
    from msgs_adapter.names import RECORDER
    from rosutil import assert_same_run, our_processes

    settings = {"env": "Swimmer-v4", "agents": 2, "steps": 300, "seed": 3, "keep_checkpoints": 0}
    out = tmp_path / "run"
    assert cli.main(["run", "--iterations", "1", "--record", "--agents", "2", "--steps", "300", "--seed", "3",
                     "--set", "keep_checkpoints=0", "--out", str(out), "--quiet", "--domain-id",
                     str(fresh_domain())]) == 0
    first = [(r.topic, r.data) for r in read_log(out / "traffic") if r.topic in (qos.GLOBAL_TOPIC, qos.REGISTER_TOPIC)]
    assert any(b"done=1" in data for _t, data in first)
    domain = fresh_domain()
    # the rogue is named as the recorder the first round waits for, so the round cannot open (and
    # the 0.3 s run end) before the server has discovered the rogue and heard its replays
    server_p, agents_p = node_params(from_dict({**settings, "iterations": 3}), out, LaunchOptions(record=True))
    server_file, agent_files = write_param_files(out, server_p, agents_p)
    fed = Federation(out, ros_env(domain))
    probe = Probe(domain, RECORDER)
    pubs = {qos.GLOBAL_TOPIC: probe.node.create_publisher(Float64MultiArray, qos.GLOBAL_TOPIC, qos.large_vectors()),
            qos.REGISTER_TOPIC: probe.node.create_publisher(String, qos.REGISTER_TOPIC, qos.registration())}
    for topic in (qos.GLOBAL_TOPIC, qos.update_topic(0), qos.update_topic(1)):
        probe.node.create_subscription(Float64MultiArray, topic, lambda _m: None, qos.large_vectors())
    logs = lambda: {p.stem: p.read_text() for p in (out / "logs").iterdir()}  # noqa: E731

    def replaying(until) -> bool:
        for topic, data in first:
            pubs[topic].publish(data)  # serialized, byte for byte as recorded
        probe.executor.spin_once(timeout_sec=0)  # take what its readers got: KEEP_ALL must not back up
        return until()
    try:
        for path in agent_files:
            fed.start(path.stem, "fednpg_agent_node.node", path)
        wait_for(lambda: replaying(lambda: all("unacknowledged: kind=global round=" in logs()[f"agent_{i}"]
                                               for i in range(2))), 60, "the agents to refuse the replays")
        assert fed.alive() == ["agent_0", "agent_1"]  # the first launch's done=1 stopped neither
        fed.start("server", "fednpg_server_node.node", server_file)
        wait_for(lambda: replaying(lambda: not fed.alive()), 120, "the extended run to finish")
    finally:
        fed.stop()
        fed.clean_shm()
        probe.close()
    assert {name: p.returncode for name, p in fed.procs.items()} == dict.fromkeys(fed.procs, 0)
    assert not our_processes(out)
    simulate(from_dict({**settings, "iterations": 3}), tmp_path / "sim", progress=False)
    # a replayed old registration heard during a phase names a nonce the broadcast did not, and the
    # server cannot tell a dead process's from a restart's: it re-sends the phase once for it (the
    # agents answer from their cache), which only the downlink count shows
    assert_same_run(out, tmp_path / "sim", 3, ignore=("wall_time_s", "rejected", "downlink_bytes"))
    text = logs()
    for i in range(2):
        assert text[f"agent_{i}"].count("shutting down") == 2  # the first launch's, and the extended run's real done
        assert "server finished after round 3" in text[f"agent_{i}"]
    # the replayed registrations, heard: ranked above the agent's first (by arrival, neither had heard a
    # server clock) or below the one it sent after the replayed globals gave it one (``registration``)
    heard = ("registered again", "an earlier registration again")
    assert any(f"{what} (/fednpg/agent_" in text["server"] for what in heard), text["server"]
    assert "Traceback" not in "".join(text.values())


def test_a_monitor_on_the_topics_is_not_taken_for_the_recorder(tmp_path):
    """With ``--record`` the first round waits for the recorder node by name: a monitor reading
    the global and every update topic (``ros2 topic echo``, or anyone on the domain) once made
    the count of readers and opened round 1 before the recorder listened, so the bag lacked it."""
    from fednpg.audit import audit

    domain = fresh_domain()
    cfg = from_dict({"env": "Swimmer-v4", "agents": 2, "iterations": 1, "steps": 300, "seed": 1})
    out = tmp_path / "run"
    prepare(cfg, out)
    server_p, agents_p = node_params(cfg, out, LaunchOptions(record=True))
    fed = Federation(out, ros_env(domain))
    probe = Probe(domain, "monitor")
    for topic in (qos.GLOBAL_TOPIC, qos.update_topic(0), qos.update_topic(1)):
        probe.node.create_subscription(Float64MultiArray, topic, lambda _m: None, qos.large_vectors())
    try:
        fed.start_nodes(server_p, agents_p)
        wait_for(lambda: all("publishing on" in (out / "logs" / f"agent_{i}.log").read_text() for i in range(2)),
                 60, "the agents to start")
        deadline = time.monotonic() + 6.0
        while time.monotonic() < deadline:
            probe.executor.spin_once(timeout_sec=0.1)
        assert not metrics_rows(out) and fed.alive() == ["server", "agent_0", "agent_1"]  # round 1 waits
        fed.start("recorder", "msgs_adapter.recorder", args=["--out", str(out / "traffic")])
        wait_for(lambda: fed.procs["server"].poll() is not None, 120, "the server to finish")
    finally:
        fed.stop()
        fed.clean_shm()
        probe.close()
    assert fed.procs["server"].returncode == 0
    assert sorted(audit(out / "traffic").rounds[1].agents) == [0, 1]  # round 1 is in the bag, whole


def test_an_early_agent_waits_for_a_server_still_gathering_its_quorum(tmp_path):
    """Before round 1 the server broadcasts nothing while it waits for its agents, for longer
    than an agent's server_timeout_s may be: its signed waiting status, repeated, keeps agent 0
    (timeout below the status interval) from giving up while agent 1 never comes; with the
    server gone, the agent stops within twice the status interval, with the reason."""
    from fednpg_server_node.node import WAITING_EVERY_S

    # the first status must come within the timeout: discovery both ways plus the server's 1 s
    # reaction to a registration took over 2 s on a CI machine (2 s made the test flaky), and the
    # registration alone up to 3.2 s in one suite run; still below the status interval
    timeout_s = 0.8 * WAITING_EVERY_S
    domain, out = fresh_domain(), tmp_path / "run"
    probe = Probe(domain)
    stamps: set[int | None] = set()  # the at= of each waiting status naming agent 0
    probe.node.create_subscription(String, qos.STATUS_TOPIC,
                                   lambda m: stamps.add(waiting_stamps(parse_status(m.data), 0)), qos.registration())
    log = lambda: (out / "logs" / "agent_0.log").read_text()  # noqa: E731
    fed = waiting_fleet(out, domain, timeout_s)
    try:
        wait_for(lambda: "publishing on" in log(), 60, "agent 0 to start")
        end = time.monotonic() + 2 * WAITING_EVERY_S + timeout_s + 2  # past what one status buys
        while time.monotonic() < end:
            probe.executor.spin_once(timeout_sec=0.1)
        assert len(stamps - {None}) >= 2, stamps  # the server repeats its status...
        assert fed.alive() == ["server", "agent_0"], log()  # ...and the agent takes each
        fed.stop(["server"])
        gone = time.monotonic()
        wait_for(lambda: not fed.alive(), 3 * WAITING_EVERY_S + 10, "agent 0 to give up on the stopped server")
        assert time.monotonic() - gone < 2 * WAITING_EVERY_S + 10  # + its exit, on a loaded machine
    finally:
        fed.stop()
        fed.clean_shm()
        probe.close()
    assert fed.procs["agent_0"].returncode == 2 and "Traceback" not in log(), log()
    assert "no broadcast or waiting status naming agent 0's registration" in log()


def test_an_agent_whose_server_never_comes_exits_with_the_reason(tmp_path):
    """A robot restarted after its run finished (the server gone) must not wait for ever: after
    server_timeout_s with no broadcast naming its registration it exits with a one-line error.
    A negative timeout is refused at start."""
    domain = fresh_domain()
    cfg = from_dict({"env": "Swimmer-v4", "agents": 1, "iterations": 1, "steps": 300})
    out = tmp_path / "run"
    prepare(cfg, out)
    _, (agent_p,) = node_params(cfg, out, LaunchOptions())
    assert agent_p["server_timeout_s"] > LaunchOptions().round_timeout_s  # a slow round is not a dead server
    (out / "params").mkdir(exist_ok=True)
    fed = Federation(out, ros_env(domain))
    try:
        for name, timeout in (("agent_0", 2.0), ("agent_neg", -1.0)):
            fed.start(name, "fednpg_agent_node.node", write_params(out / "params" / f"{name}.yaml",
                                                                   {**agent_p, "server_timeout_s": timeout}))
        wait_for(lambda: not fed.alive(), 60, "both agents to exit")
    finally:
        fed.stop()
        fed.clean_shm()
    for name, message in (("agent_0", "fednpg_agent: error: no broadcast or waiting status naming agent 0's "
                                      "registration for "),
                          ("agent_neg", "fednpg_agent: error: server_timeout_s must be non-negative")):
        log = (out / "logs" / f"{name}.log").read_text()
        assert fed.procs[name].returncode == 2 and "Traceback" not in log, log
        assert [line for line in log.splitlines() if "error" in line][-1].startswith(message), log
    assert "its server is gone or its run has finished, or it has not heard this agent's registration" \
        in (out / "logs" / "agent_0.log").read_text()
