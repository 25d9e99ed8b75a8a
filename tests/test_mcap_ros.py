"""The recorder on real DDS: a recorded 3-agent ADMM federation is audited and replayed,
tampered copies fail, the file is a valid rosbag2-style MCAP, and a SIGKILLed or
SIGTERMed recorder leaves readable files."""
from __future__ import annotations

import json
import signal
from collections import Counter
import subprocess
import sys

import numpy as np
import pytest

from rosutil import fresh_domain, metrics_rows, wait_for  # noqa: I001  (skips without rclpy)
from mcaputil import VEC, cdr, decode, independent_count, label_of, rewrite

from mcap.reader import make_reader
from rosbags.highlevel import AnyReader
from rosbags.interfaces import QosDurability, QosHistory, QosReliability
from mcap_ros2.decoder import DecoderFactory

from fednpg import cli
from fednpg.audit import audit
from fednpg.config import from_dict
from fednpg.launch import LaunchOptions, ros_env, run
from msgs_adapter.codec import from_cdr
from msgs_adapter.envelope import make
from msgs_adapter.mcap_io import LogError, cdr_layout, read_log, series
from msgs_adapter.telemetry import ROUND_NUMBERS

pytestmark = pytest.mark.ros
RUN = {"env": "Swimmer-v4", "agents": 3, "iterations": 5, "steps": 300, "hidden": [64, 64], "seed": 3,
       "keep_checkpoints": 0}


@pytest.fixture(scope="module")
def recorded(tmp_path_factory):
    out = tmp_path_factory.mktemp("fed") / "run"
    opts = LaunchOptions(record=True, namespaces=True, round_timeout_s=60, domain_id=fresh_domain())
    assert run(from_dict(RUN), out, opts, progress=False) == 0
    return out / "traffic"


def test_audit_counts_2d_per_agent_per_round(recorded):
    """Per agent per round: the update (2d, and the batch's observation moments: 1 + 2 x 8),
    then the line search's curvature (1) and its 10 trial gains and KLs (20): three messages."""
    a = audit(recorded)
    d = 4868  # Swimmer-v4, 64x64 policy
    per_round = 2 * d + 17 + 1 + 20
    assert (a.algo, a.d, a.truncated) == ("admm", d, [])
    assert sorted(a.rounds) == [1, 2, 3, 4, 5, 6] and a.rounds[6].done and not a.rounds[6].agents
    for k in range(1, 6):
        assert {ag: (b.messages, b.floats) for ag, b in a.rounds[k].agents.items()} == {i: (3, per_round) for i in range(3)}
        assert a.theory(a.rounds[k]) == per_round * 8
    floats, wire, down = independent_count(recorded)
    up, theory = a.uplink_total()
    assert up.floats == sum(floats.values()) == 15 * per_round and up.payload == theory
    assert up.wire == sum(wire.values()) and a.downlink_total().wire == sum(down.values())
    assert {(k, ag): b.wire for k, r in a.rounds.items() for ag, b in r.agents.items()} == dict(wire)
    assert set(a.control) == {"metrics", "register", "status", "diagnostics", "telemetry"}


def test_replay_passes(recorded, capsys):
    assert cli.main(["replay", str(recorded)]) == 0
    out = capsys.readouterr().out
    # 6 globals, and a probe and a trial in each of the 5 rounds
    assert "replay: PASS: 5 rounds, 45 updates, 16 broadcasts" in out and "bit-identical" in out


def _tamper(recorded, tmp_path, edit):
    bad = tmp_path / "traffic"
    (tmp_path / "config.yaml").write_text((recorded.parent / "config.yaml").read_text())
    return rewrite(recorded, bad, edit)


def _index(msgs, rnd, agent):
    return next(i for i, m in enumerate(msgs) if m[1] == VEC and label_of(m[-1]).get("agent") == str(agent)
                and label_of(m[-1])["round"] == str(rnd))


def _altered(msgs, finite=True):
    """Overwrite y_1[10] of agent 1's round-3 update in the CDR bytes, label untouched."""
    i = _index(msgs, 3, 1)
    data = bytearray(msgs[i][-1])
    at = cdr_layout(data).data_start + 8 * 10
    old = np.frombuffer(data, "<f8", 1, at)[0]
    data[at:at + 8] = np.float64(old + 1e-3 if finite else np.inf).tobytes()
    msgs[i] = (*msgs[i][:-1], bytes(data))
    return msgs


def _deleted(msgs):
    i = _index(msgs, 3, 1)
    return msgs[:i] + msgs[i + 1:]


def _injected(msgs):
    i = _index(msgs, 3, 1)
    real = from_cdr(msgs[i][-1])
    fake = cdr(make("update", "admm", 3, [np.full(4868, 1e-3), np.full(4868, 1e-3)], agent=1,
                    steps=real.extra["steps"], stats=real.stats, ans=real.extra["ans"]))
    return msgs[:i] + [("/rogue/fednpg/agent_1/update", *msgs[i][1:-1], fake)] + msgs[i:]


@pytest.mark.parametrize("edit,what,agent", [(_altered, "injected", 1),
                                             (lambda m: _altered(m, finite=False), "injected", 1),
                                             (_deleted, "divergence", 1), (_injected, "duplicate", 1)],
                         ids=["altered", "altered-non-finite", "deleted", "injected"])
def test_tampered_copy_fails_and_names_round(recorded, tmp_path, capsys, edit, what, agent):
    bad = _tamper(recorded, tmp_path, edit)
    assert cli.main(["replay", str(bad)]) == 1
    out = capsys.readouterr().out
    first_fatal = next(line for line in out.splitlines() if ": missing:" not in line)
    assert first_fatal.startswith("round 3" + (f" agent {agent}" if agent is not None else "") + f": {what}:"), out
    assert "replay: FAIL" in out.splitlines()[-1]
    if edit is _altered:
        assert "checksum" in out  # the label's crc= names the altered update's sender


def test_recorded_file_validates_and_decodes(recorded):
    (part,) = series(recorded)
    with open(part, "rb") as f:
        reader = make_reader(f, validate_crcs=True, decoder_factories=[DecoderFactory()])
        assert reader.get_header().profile == "ros2"
        summary = reader.get_summary()
        n = sum(1 for _ in reader.iter_messages())
        small = next(d for _, c, _m, d in reader.iter_decoded_messages(topics=["/fednpg/global"]))
        raw = next(m.data for _, c, m in reader.iter_messages(topics=["/fednpg/global"]))
    assert summary.statistics.message_count == n > 0 and summary.chunk_indexes
    for c in summary.channels.values():
        assert c.message_encoding == "cdr" and c.metadata["topic_type_hash"].startswith("RIHS01_")
    assert summary.schemas[next(iter(summary.channels.values())).schema_id].encoding == "ros2msg"
    ref = decode(raw)
    assert small.layout.dim[0].label == ref.layout.dim[0].label and list(small.data) == list(ref.data)


def test_recording_is_a_rosbag2_bag(recorded):
    """The bag directory as rosbags' AnyReader (the reader of ros2 bag's format outside ROS) sees
    it: every topic with its type, count and publishers' QoS, every message deserialised."""
    with AnyReader([recorded]) as reader:
        conns = {c.topic: c for c in reader.connections}
        counts: Counter = Counter()
        for conn, _t, raw in reader.messages():
            msg = reader.deserialize(raw, conn.msgtype)
            counts[conn.topic] += 1
            if conn.msgtype == VEC:
                assert msg.layout.dim[0].label.startswith("fednpg/1 kind=")
            elif conn.msgtype == "std_msgs/msg/String":
                assert isinstance(json.loads(msg.data), dict)
    a = audit(recorded)
    assert {"/robot_0/fednpg/agent_0/update", "/robot_2/fednpg/agent_2/metrics", "/fednpg/global",
            "/fednpg/register", "/fednpg/status"} <= set(conns)
    assert {c.msgcount for c in conns.values()} and all(conns[t].msgcount == counts[t] for t in conns)
    assert counts["/fednpg/global"] == sum(r.downlink[k].messages for r in a.rounds.values() for k in r.downlink)
    assert counts["/robot_1/fednpg/agent_1/update"] == sum(r.agents[1].messages for r in a.rounds.values() if 1 in r.agents)
    assert {conns[t].msgtype for t in conns} == {VEC, "std_msgs/msg/String", "std_msgs/msg/Float64",
                                                 "diagnostic_msgs/msg/DiagnosticArray"}
    for topic, conn in conns.items():
        profiles = conn.ext.offered_qos_profiles
        assert profiles and all(q.reliability == QosReliability.RELIABLE for q in profiles), topic
        latched = topic in ("/fednpg/register", "/fednpg/status")
        assert all((q.durability == QosDurability.TRANSIENT_LOCAL) == latched for q in profiles), topic
        assert all(q.history == QosHistory.UNKNOWN for q in profiles), topic  # not discovered, as in rosbag2


def test_every_message_of_the_recording_is_signed_the_json_ones_too(recorded):
    """Registrations and agents' metrics verify with their agent's key, statuses with the
    server's, like every vector message."""
    from fednpg.runs import load_verifier
    a = audit(recorded, load_verifier(recorded, None))
    json_messages = sum(a.control[k].messages for k in ("register", "status", "metrics"))
    vectors = a.uplink_total()[0].messages + a.downlink_total().messages
    assert set(a.signatures) == {"verified"} and not a.forgeries, (a.signatures, a.forgeries)
    assert a.control["metrics"].messages and a.signatures["verified"] == json_messages + vectors


def test_telemetry_is_typed_and_recorded(recorded):
    """Foxglove plots the bag: each round's numbers as Float64 (equal to metrics.csv), and every
    node's health on /diagnostics, the server's last status naming the last round."""
    with AnyReader([recorded]) as reader:
        numbers = {c.topic.rsplit("/", 1)[-1]: [reader.deserialize(raw, c.msgtype).data
                                                for _, _t, raw in reader.messages(connections=[c])]
                   for c in reader.connections if c.topic.startswith("/fednpg/telemetry/")}
        diag = [reader.deserialize(raw, c.msgtype) for c in reader.connections if c.topic == "/diagnostics"
                for _, _t, raw in reader.messages(connections=[c])]
    rows = metrics_rows(recorded.parent)
    assert set(numbers) == set(ROUND_NUMBERS) and numbers["round"] == [1, 2, 3, 4, 5]
    for column in ("mean_return", "uplink_bytes_per_agent", "kl", "participants"):
        assert np.allclose(numbers[column], [float(r[column] or "nan") for r in rows], equal_nan=True), column
    statuses = [s for m in diag for s in m.status]
    by_node: dict[str, list] = {}
    for st in statuses:
        by_node.setdefault(st.name, []).append(st)
    assert {"/fednpg_server", *(f"/robot_{i}/fednpg_agent_{i}" for i in range(3))} <= set(by_node)
    last = by_node["/fednpg_server"][-1]
    assert last.message.startswith("round 5/5: return") and dict((v.key, v.value) for v in last.values)["round"] == "5"
    agent = by_node["/robot_1/fednpg_agent_1"][-1]
    assert agent.hardware_id == "agent_1" and "of round 5" in agent.message and agent.level == 0  # OK


# ---- a recorder process beside a small test publisher --------------------------------
class Fleet:
    """A recorder subprocess and an in-process publisher on a private domain."""

    def __init__(self, out, *args):
        import rclpy
        from std_msgs.msg import Float64MultiArray

        from msgs_adapter import qos
        self.rclpy, self.domain, self.out = rclpy, fresh_domain(), out
        self.proc = subprocess.Popen([sys.executable, "-m", "msgs_adapter.recorder", "--out", str(out), *args],
                                     env=ros_env(self.domain), stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                                     text=True)
        self.ctx = rclpy.Context()
        rclpy.init(context=self.ctx, domain_id=self.domain)
        self.node = rclpy.create_node("test_fleet", context=self.ctx)
        self.up = self.node.create_publisher(Float64MultiArray, "/robot_7/fednpg/agent_7/update", qos.large_vectors())
        self.down = self.node.create_publisher(Float64MultiArray, qos.GLOBAL_TOPIC, qos.large_vectors())
        wait_for(lambda: self.up.get_subscription_count() and self.down.get_subscription_count(), 60,
                 "the recorder's subscriptions")

    def round(self, k, d=50, done=False):
        from msgs_adapter.codec import to_msg
        self.down.publish(to_msg(make("global", "admm", k, [np.zeros(d), np.zeros(d)], agents="7",
                                      **({"done": 1} if done else {}))))
        if not done:
            self.up.publish(to_msg(make("update", "admm", k, [np.full(d, k), np.ones(d)], agent=7)))

    def rounds_on_disk(self):
        try:
            return set(audit(self.out).rounds)
        except LogError:  # nothing flushed yet, or a part being written
            return set()

    def close(self):
        if self.proc.poll() is None:
            self.proc.kill()
        self.proc.wait()
        self.node.destroy_node()
        self.rclpy.shutdown(context=self.ctx)


def test_sigkilled_recorder_file_is_audited_to_its_last_chunk(tmp_path):
    out = tmp_path / "traffic"
    fleet = Fleet(out)
    try:
        for k in (1, 2, 3):
            fleet.round(k)
        wait_for(lambda: fleet.rounds_on_disk() == {1, 2, 3}, 30, "rounds 1-3 flushed to disk")
        fleet.round(4)
        fleet.proc.send_signal(signal.SIGKILL)
        fleet.proc.wait()
    finally:
        fleet.close()
    a = audit(out)
    assert a.truncated == [str(out / "traffic_0.mcap")]
    assert {1, 2, 3} <= set(a.rounds) <= {1, 2, 3, 4}
    for k in (1, 2, 3):
        assert a.rounds[k].agents[7].floats == 100 and a.rounds[k].downlink["global"].floats == 100
    assert all(r.agents[7].floats in (0, 100) for r in a.rounds.values())
    records = list(read_log(out))
    assert [from_cdr(r.data).rows[0][0] for r in records if "agent_7" in r.topic][:3] == [1.0, 2.0, 3.0]


def test_sigterm_closes_split_parts_cleanly(tmp_path):
    out = tmp_path / "traffic"
    fleet = Fleet(out, "--split-rounds", "2", "--compression", "lz4")
    try:
        for k in range(1, 6):
            fleet.round(k)
        fleet.round(6, done=True)
        wait_for(lambda: fleet.rounds_on_disk() == {1, 2, 3, 4, 5, 6}, 30, "all rounds on disk")
        fleet.proc.send_signal(signal.SIGTERM)
        output = fleet.proc.communicate(timeout=30)[0]
    finally:
        fleet.close()
    assert fleet.proc.returncode == 0 and "Traceback" not in output, output
    parts = series(out)
    assert [p.name for p in parts] == ["traffic_0.mcap", "traffic_1.mcap", "traffic_2.mcap"]
    globals_per_part = []  # a part starts at the broadcast of round 1, 3, 5; the done one stays
    for p in parts:
        with open(p, "rb") as f:
            reader = make_reader(f, validate_crcs=True)
            summary = reader.get_summary()
            assert summary is not None and summary.statistics.message_count > 0
            assert all(c.compression == "lz4" for c in summary.chunk_indexes)
            globals_per_part.append([int(label_of(m.data)["round"])
                                     for _, _c, m in reader.iter_messages(topics=["/fednpg/global"])])
    assert globals_per_part == [[1, 2], [3, 4], [5, 6]]
    a = audit(out)
    assert not a.truncated and sorted(a.rounds) == [1, 2, 3, 4, 5, 6]


def test_sigint_drains_what_dds_already_delivered(tmp_path):
    """Messages acknowledged to the publishers but not yet written must not be lost at Ctrl-C."""
    import rclpy
    out = tmp_path / "traffic"
    fleet = Fleet(out)
    try:
        for k in range(1, 21):
            fleet.round(k, d=200_000)
        for pub in (fleet.up, fleet.down):
            assert pub.wait_for_all_acked(rclpy.duration.Duration(seconds=30))
        fleet.proc.send_signal(signal.SIGINT)
        output = fleet.proc.communicate(timeout=60)[0]
    finally:
        fleet.close()
    assert fleet.proc.returncode == 0 and "Traceback" not in output, output
    a = audit(out)
    assert sorted(a.rounds) == list(range(1, 21)) and not a.truncated
    assert all(r.agents[7].messages == 1 and r.downlink["global"].messages == 1 for r in a.rounds.values())
