"""A federation under attack trains exactly as a clean one (issue #11, "How it is shown").

A rogue node on the domain holds no private key of the fleet (``tests/rogue.py``): it knows
the public keys and records the wire, and on every round floods the fleet with every attack
it can make: unsigned and wrongly signed updates in the agents' names and globals in the
server's (one round ahead, theta + 0.5; done=1), the run's own signed messages of earlier
rounds replayed, edited copies of them (another round, another run=), malformed labels and
layouts, NaN and oversized payloads, hijacked and junk registrations, forged refusals. The
run's theta after every round is then the simulator's for the same config, bit for bit, with
each kind of attack refused and counted. As in tests/test_ros_federation.py, the bit-identity
needs every honest message in time: the deadline is generous.

The rogue records the wire, so the fleet starts as for ``fednpg run --record`` with the rogue's
node named as the recorder (``fednpg_recorder``: a name to wait for, no credential): round 1
waits for it on every topic, and so it hears round 1 whole. Without that
the federation (a round takes 0.2 s here) was over before DDS had handed the rogue the agents'
registrations, in some runs: an attacker that is too slow attacks less, which tests nothing.
"""
from __future__ import annotations

import json
import secrets
import time

from rosutil import (Probe, assert_same_run, fresh_domain, metrics_rows, our_processes, wait_for,  # noqa: I001
                     waiting_fleet, waiting_stamps)

from msgs_adapter.dds_env import apply_large_message_profile

apply_large_message_profile()

from rogue import Rogue  # noqa: E402

from fednpg.config import from_dict  # noqa: E402
from fednpg.launch import Federation, LaunchOptions, node_keys, node_params, prepare, ros_env  # noqa: E402
from fednpg.runs import run_id  # noqa: E402
from fednpg.simulate import simulate  # noqa: E402
from fednpg_server_node import checkpoint  # noqa: E402
from fednpg_server_node.node import WAITING_EVERY_S  # noqa: E402
from msgs_adapter import qos  # noqa: E402
from msgs_adapter.names import RECORDER  # noqa: E402
from msgs_adapter.registration import HELD, SEEN  # noqa: E402
from msgs_adapter.signing import RUN, SIG, Signer  # noqa: E402
from std_msgs.msg import String  # noqa: E402

CFG = {"env": "Swimmer-v4", "agents": 2, "iterations": 4, "steps": 300, "hidden": [16, 16], "seed": 5,
       "keep_checkpoints": 0}
REFUSED = {"malformed", "too large", "unsigned", "forged", "stale", "unknown agent"}  # each must be counted
# a replay of this round's update once its phase is over, or a second copy; which one (if any: an
# identical copy within the phase may be taken as the same message) depends on timing
LATE_COPIES = {"duplicate", "wrong phase"}


def run_to_the_end(fed: Federation, probe: Probe, server_p: dict, agents_p: list, timeout_s: float) -> dict[str, str]:
    """Start the fleet in robot namespaces, spin the attacker's probe until every node has
    stopped (the agents too: each on the server's real done=1), and return the nodes' logs,
    all of which exited 0."""
    try:
        fed.start_nodes(server_p, agents_p, namespaces=True)

        def finished() -> bool:
            probe.executor.spin_once(timeout_sec=0.05)
            return not fed.alive()
        wait_for(finished, timeout_s, "the federation to finish", step=0)
    finally:
        fed.stop()
        fed.clean_shm()
        probe.close()
    logs = {name: (fed.out / "logs" / f"{name}.log").read_text() for name in fed.procs}
    assert {name: p.returncode for name, p in fed.procs.items()} == dict.fromkeys(fed.procs, 0), logs
    return logs


def test_a_flood_of_attacks_leaves_the_run_bit_identical_to_a_clean_one(tmp_path):
    cfg = from_dict(CFG)
    out, domain = tmp_path / "ros", fresh_domain()
    prepare(cfg, out)
    server_p, agents_p = node_params(cfg, out, LaunchOptions(round_timeout_s=60, record=True))  # see above
    d = int(checkpoint.load(checkpoint.path_for(out / "checkpoints", 0))[0].theta.size)
    fed = Federation(out, ros_env(domain))
    probe = Probe(domain, RECORDER)  # the recorder round 1 waits for (see above)
    rogue = Rogue(probe, out / "keys", d)
    rogue.bogus_registrations()
    logs = run_to_the_end(fed, probe, server_p, agents_p, 180)
    simulate(cfg, tmp_path / "sim", progress=False)
    assert_same_run(out, tmp_path / "sim", cfg.iterations, ignore=("wall_time_s", "rejected"))
    rows = metrics_rows(out)
    assert [r["participants"] for r in rows] == [str(cfg.agents)] * cfg.iterations
    # what the rogue did: every attack in every round, replays and edited copies from round 2 on
    assert rogue.flooded == set(range(1, cfg.iterations + 1)) and not rogue.unmatched, (rogue.flooded, rogue.unmatched)
    assert all(rogue.sent[a] for a in ("replay of an earlier broadcast", "replay of an earlier update",
                                       "replay with run= edited", "update in an agent's name, a real signature",
                                       "replay of this round's update", "refusal of an agent")), rogue.sent
    assert rogue.own_subscribers == 0  # no hijacked slot: the server never read the rogue's topic
    rejected = dict(checkpoint.load(checkpoint.path_for(out / "checkpoints", cfg.iterations))[0].rejected)
    assert all(rejected.get(c) for c in REFUSED) and set(rejected) <= REFUSED | LATE_COPIES, rejected
    assert int(rows[-1]["rejected"]) == sum(rejected.values())
    server = logs["server"]
    assert "rejected: forged: registration claims to be from agent_0, signed by no key of this fleet" in server
    assert not any("Traceback" in log or "message dropped" in log for log in logs.values()), logs  # no bug reached
    assert all(len(line) < 400 for line in server.splitlines())
    for i in range(cfg.agents):
        agent = logs[f"agent_{i}"]
        # one line per category per 5 s, a broadcast's apart from a refusal's
        assert all(f"ignored {what}: {c}: " in agent for what in ("broadcast", "refusal")
                   for c in ("unsigned", "forged")), agent
        assert agent.count("shutting down") == 1
    assert not our_processes(out)


def test_waiting_statuses_replayed_or_forged_keep_no_agent_waiting_for_a_gone_server(tmp_path):
    """Before round 1 an agent lives on the server's signed waiting status. With the server gone,
    the rogue replays its last one, re-dates it under its real signature (and a 10^5 s wait),
    unsigned, under its own key and under a robot's, and sends junk past the size cap and the
    parser's depth: the agent still stops as if it heard nothing, within twice the status
    interval, and no message reaches a bug."""
    out, domain = tmp_path / "ros", fresh_domain()
    probe = Probe(domain, "rogue")
    log = lambda: (out / "logs" / "agent_0.log").read_text()  # noqa: E731
    # agent 1 never comes: the server waits; agent 0's first status may take a few seconds to come
    fed = waiting_fleet(out, domain, 0.8 * WAITING_EVERY_S)
    d = int(checkpoint.load(checkpoint.path_for(out / "checkpoints", 0))[0].theta.size)
    rogue = Rogue(probe, out / "keys", d)
    insider = Signer.load(node_keys(out, "agent_1"), "agent_1", run_id(out))
    try:
        def names_agent_0() -> bool:
            probe.executor.spin_once(timeout_sec=0.05)
            return waiting_stamps(rogue.waiting, 0) is not None
        wait_for(names_agent_0, 60, "the server's waiting status naming agent 0", step=0)
        fed.stop(["server"])
        gone = time.monotonic()
        while fed.alive() and time.monotonic() - gone < 4 * WAITING_EVERY_S:
            rogue.forged_waiting(insider)
            end = time.monotonic() + 2
            while fed.alive() and time.monotonic() < end:
                probe.executor.spin_once(timeout_sec=0.1)
        stopped_after = time.monotonic() - gone
    finally:
        fed.stop()
        fed.clean_shm()
        probe.close()
    assert stopped_after < 2 * WAITING_EVERY_S + 10, (stopped_after, log())  # a forgery taken: 4 intervals
    assert fed.procs["agent_0"].returncode == 2 and "Traceback" not in log() and "message dropped" not in log(), log()
    assert "no broadcast or waiting status naming agent 0's registration" in log()
    assert all(f"ignored waiting status: {c}: " in log() for c in ("unsigned", "forged")), log()
    assert rogue.sent["waiting status: later, a robot's key"] >= 5, rogue.sent


def test_old_registrations_replayed_after_each_of_an_agents_keep_it_out_of_no_round(tmp_path):
    """The red-team finding over registrations: a node without a key holds HELD of agent 0's
    validly signed registrations from earlier launches of the run (other nonces, the same
    fields) and replays them after each registration the agent sends. Ranked by arrival they
    pushed the agent's out every time, and it stopped at its server_timeout_s; ranked by the
    server clock each process had heard, every round has both agents and the run ends."""
    cfg = from_dict({**CFG, "iterations": 3})
    out, domain = tmp_path / "ros", fresh_domain()
    prepare(cfg, out)
    server_p, agents_p = node_params(cfg, out, LaunchOptions(round_timeout_s=60))
    fed = Federation(out, ros_env(domain))
    probe = Probe(domain, "rogue")
    earlier = Signer.load(node_keys(out, "agent_0"), "agent_0", run_id(out))  # what signed the earlier launches'
    publisher = probe.node.create_publisher(String, qos.REGISTER_TOPIC, qos.registration())
    old: list[dict] = []
    heard: list[str] = []  # the agent's own registrations, each followed by the replays

    def on_register(msg: String) -> None:
        info = json.loads(msg.data)
        if info.get("agent") != 0 or any(info["nonce"] == o["nonce"] for o in old):
            return
        if not old:
            fields = {k: v for k, v in info.items() if k not in (SIG, RUN, SEEN)}
            old.extend(earlier.sign_fields({**fields, "nonce": secrets.token_hex(8)}) for _ in range(HELD))
        heard.append(info.get(SEEN, ""))
        for o in old:
            publisher.publish(String(data=json.dumps(o)))
    probe.node.create_subscription(String, qos.REGISTER_TOPIC, on_register, qos.registration())
    logs = run_to_the_end(fed, probe, server_p, agents_p, 120)
    assert [r["participants"] for r in metrics_rows(out)] == [str(cfg.agents)] * cfg.iterations
    # pushed out at first (it had heard no server clock), it registered again, echoing one
    assert len(heard) >= 2 and heard[0] == "" and heard[-1], heard
    assert "Traceback" not in logs["server"], logs["server"]
    assert not our_processes(out)
