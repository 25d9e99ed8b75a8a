"""Bag writing and reading without a ROS graph: CDR peeking, the rosbag2 layout as an
independent reader (rosbags) sees it, crash tolerance, split bags, the pre-bag layout,
one-line errors of ``fednpg audit`` and ``fednpg replay``."""
from __future__ import annotations

import numpy as np
import pytest
from mcap.reader import make_reader
from rosbags.highlevel import AnyReader
from rosbags.interfaces import QosDurability, QosReliability

from mcaputil import QOS, VEC, cdr, independent_count, synthetic_run, vec_topic  # noqa: I001  (skips without rclpy)

from mcap_ros2.decoder import DecoderFactory
from rclpy.serialization import serialize_message
from std_msgs.msg import Float64MultiArray, MultiArrayDimension, String

from fednpg import cli
from fednpg.audit import audit
from msgs_adapter.envelope import make
from msgs_adapter.mcap_io import (BagWriter, LogError, Topic, cdr_layout, iter_records, log_home, message_definition,
                                  series, type_hash)


@pytest.mark.parametrize("labels,n", [(["fednpg/1 kind=update algo=admm round=3 agent=1 d=5", "d"], 10),
                                      (["a", "bc", "def"], 7), (["abc"], 0), ([], 1), (["", "x" * 999], 3)])
def test_cdr_layout_agrees_with_rclpy(labels, n):
    msg = Float64MultiArray()
    msg.layout.dim = [MultiArrayDimension(label=s, size=i + 1, stride=2 * i + 7) for i, s in enumerate(labels)]
    msg.layout.data_offset = 3
    msg.data = np.arange(n, dtype=float).tolist()
    raw = serialize_message(msg)
    lay = cdr_layout(raw)
    assert lay.dims == [(s, i + 1, 2 * i + 7) for i, s in enumerate(labels)]
    assert (lay.data_offset, lay.count) == (3, n)
    assert lay.little and np.array_equal(np.frombuffer(raw, "<f8", n, lay.data_start), np.arange(n))
    assert lay.data_start + 8 * n == len(raw)
    with pytest.raises(ValueError):
        cdr_layout(raw[:-1] if n else raw[:8])


def test_rosbag2_layout_validates_and_decodes(tmp_path):
    bag = tmp_path / "t"
    w = BagWriter(bag)
    env = make("global", "admm", 1, [np.arange(4.0), np.ones(4)], agents="0")
    w.write(vec_topic("/fednpg/global"), cdr(env), 10, 5)
    w.write(Topic("/fednpg/status", "std_msgs/msg/String", QOS, type_hash("std_msgs/msg/String")),
            serialize_message(String(data="{}")), 20, 15, sequence=7)
    assert w.close() == [bag / "t_0.mcap"]
    with open(bag / "t_0.mcap", "rb") as f:
        reader = make_reader(f, validate_crcs=True, decoder_factories=[DecoderFactory()])
        assert reader.get_header().profile == "ros2"
        summary = reader.get_summary()
        assert summary.statistics.message_count == 2 and summary.statistics.channel_count == 2
        schemas = {s.name: s for s in summary.schemas.values()}
        assert schemas[VEC].encoding == "ros2msg"
        text = schemas[VEC].data.decode()
        assert "\n" + "=" * 80 + "\nMSG: std_msgs/MultiArrayLayout\n" in text and "MSG: std_msgs/MultiArrayDimension" in text
        ch = next(c for c in summary.channels.values() if c.topic == "/fednpg/global")
        assert ch.message_encoding == "cdr" and ch.metadata["topic_type_hash"].startswith("RIHS01_")
        assert "reliability: reliable" in ch.metadata["offered_qos_profiles"]
        decoded = [(c.topic, m.log_time, m.publish_time, m.sequence, d) for _, c, m, d in reader.iter_decoded_messages()]
        embedded = next(reader.iter_metadata())
    assert list(decoded[0][4].data) == [0, 1, 2, 3, 1, 1, 1, 1]
    assert decoded[0][4].layout.dim[0].label == env.label() and decoded[1][1:4] == (20, 15, 7)
    assert embedded.name == "rosbag2" and "version: 9" in embedded.metadata["serialized_metadata"]
    assert message_definition("no_such_pkg/msg/X") == ("unknown", "") and type_hash("no_such_pkg/msg/X") == ""
    with AnyReader([bag]) as reader:  # as ros2 bag / Foxglove's directory readers see it
        assert {c.topic: (c.msgtype, c.msgcount) for c in reader.connections} == {
            "/fednpg/global": (VEC, 1), "/fednpg/status": ("std_msgs/msg/String", 1)}
        for conn in reader.connections:
            (qos,) = conn.ext.offered_qos_profiles  # parsed from a YAML sequence (v9), not a string
            assert (qos.reliability, qos.durability) == (QosReliability.RELIABLE, QosDurability.VOLATILE)
        msgs = {c.topic: reader.deserialize(raw, c.msgtype) for c, _t, raw in reader.messages()}
    assert msgs["/fednpg/global"].layout.dim[0].label == env.label() and msgs["/fednpg/status"].data == "{}"
    assert list(msgs["/fednpg/global"].data) == [0, 1, 2, 3, 1, 1, 1, 1]


def test_bag_writer_refuses_to_overwrite(tmp_path):
    BagWriter(tmp_path / "b").close()
    with pytest.raises(LogError, match="not overwriting"):
        BagWriter(tmp_path / "b")
    with pytest.raises(LogError, match="a bag is a directory"):
        BagWriter(tmp_path / "x.mcap")


def test_truncated_file_is_read_to_its_last_chunk(tmp_path):
    bag = tmp_path / "traffic"
    w = BagWriter(bag)
    ends = []
    for k in range(1, 5):
        w.write(vec_topic("/fednpg/agent_0/update"), cdr(make("update", "admm", k, [np.ones(6), np.ones(6)], agent=0)),
                k, k)
        w.flush()
        ends.append(w.bytes_written)
        if k == 3:  # what a recorder SIGKILLed now leaves: a bag listing its file, counts on disk
            meta = (bag / "metadata.yaml").read_text()
    w.close()
    data = (bag / "traffic_0.mcap").read_bytes()
    cut = tmp_path / "cut" / "traffic"
    cut.mkdir(parents=True)
    (cut / "metadata.yaml").write_text(meta)
    assert "message_count: 3" in meta
    truncated: list[str] = []
    (cut / "traffic_0.mcap").write_bytes(data[:ends[2] - 5])  # after the third chunk, inside its message index
    assert [r.log_time for r in iter_records(cut / "traffic_0.mcap", truncated)] == [1, 2, 3]
    (cut / "traffic_0.mcap").write_bytes(data[:ends[1] + 30])  # inside the third chunk
    assert [r.log_time for r in iter_records(cut / "traffic_0.mcap", truncated)] == [1, 2]
    assert truncated == [str(cut / "traffic_0.mcap")] * 2
    truncated.clear()
    a = audit(cut.parent)
    assert sorted(a.rounds) == [1, 2] and a.truncated == [str(cut / "traffic_0.mcap")]
    assert len(list(iter_records(bag / "traffic_0.mcap", truncated))) == 4 and not truncated


@pytest.mark.parametrize("compression", ["zstd", "none"])
def test_corrupt_chunk_is_an_error(tmp_path, compression):
    w = BagWriter(tmp_path / "t", compression)
    w.write(vec_topic("/fednpg/agent_0/update"), cdr(make("update", "admm", 1, [np.ones(50), np.ones(50)], agent=0)),
            1, 1)
    (path,) = w.close()
    with open(path, "rb") as f:
        chunk = make_reader(f).get_summary().chunk_indexes[0]
    data = bytearray(path.read_bytes())
    data[chunk.chunk_start_offset + chunk.chunk_length // 2] ^= 0x55
    path.write_bytes(bytes(data))
    with pytest.raises(LogError, match="is corrupt"):
        list(iter_records(path))


def test_split_bag_is_one_log(tmp_path):
    bag = tmp_path / "traffic"
    w = BagWriter(bag, compression="lz4")
    for k in range(1, 4):
        w.write(vec_topic("/fednpg/agent_0/update"),
                cdr(make("update", "admm", k, [np.ones(3), np.ones(3)], agent=0)), k, k)
        if k < 3:
            w.rotate()
    parts = [bag / f"traffic_{i}.mcap" for i in range(3)]
    assert w.close() == parts
    assert series(bag) == series(tmp_path) == series(parts[0]) == parts and series(parts[1]) == [parts[1]]
    assert log_home(bag) == log_home(parts[0]) == tmp_path
    assert sorted(audit(bag).rounds) == [1, 2, 3]
    for p in parts:
        with open(p, "rb") as f:
            assert make_reader(f, validate_crcs=True).get_summary().statistics.message_count == 1
    with AnyReader([bag]) as reader:
        assert [c.msgcount for c in reader.connections] == [3] and len(list(reader.messages())) == 3
    legacy = tmp_path / "old"  # a run from before bags: traffic.mcap, traffic_001.mcap, ...
    legacy.mkdir()
    for i, p in enumerate(parts):
        (legacy / ("traffic.mcap" if i == 0 else f"traffic_{i:03d}.mcap")).write_bytes(p.read_bytes())
    assert [p.name for p in series(legacy)] == ["traffic.mcap", "traffic_001.mcap", "traffic_002.mcap"]
    assert log_home(legacy / "traffic.mcap") == legacy and sorted(audit(legacy).rounds) == [1, 2, 3]


def test_audit_totals_match_independent_count(tmp_path, capsys):
    path = synthetic_run(tmp_path / "r", rounds=3)
    floats, wire, down = independent_count(path)
    a = audit(path)
    assert {(k, ag): b.floats for k, r in a.rounds.items() for ag, b in r.agents.items()} == dict(floats)
    assert {(k, ag): b.wire for k, r in a.rounds.items() for ag, b in r.agents.items()} == dict(wire)
    assert {k: sum(b.wire for b in r.downlink.values()) for k, r in a.rounds.items()} == dict(down)
    assert cli.main(["audit", str(path), "--json", "--plot", str(tmp_path / "o.png")]) == 0
    assert '"theory_payload_bytes"' in capsys.readouterr().out and (tmp_path / "o.png").stat().st_size > 0


def test_bad_inputs_are_one_line_errors(tmp_path, capsys):
    text = tmp_path / "notes.mcap"
    text.write_text("hello, not an mcap file")
    strings = tmp_path / "strings"
    w = BagWriter(strings)
    w.write(Topic("/chatter", "std_msgs/msg/String"), serialize_message(String(data="hi")), 1, 1)
    w.close()
    lost = tmp_path / "lost"
    BagWriter(lost).close()
    (lost / "lost_0.mcap").unlink()
    garbled = tmp_path / "garbled"
    garbled.mkdir()
    (garbled / "metadata.yaml").write_text("[not, metadata")
    (tmp_path / "config.yaml").write_text("settings: {agents: 2}\n")
    cases = {str(tmp_path / "missing.mcap"): "no such file", str(text): "is not an MCAP file",
             str(strings): "no fednpg traffic", str(lost): "lacks the file(s) its metadata lists: lost_0.mcap",
             str(garbled): "is not rosbag2 metadata"}
    for path, message in cases.items():
        for cmd in (["audit", path], ["replay", path]):
            assert cli.main(cmd) == 2
            err = capsys.readouterr().err
            assert message in err and len(err.strip().splitlines()) == 1, (cmd, err)
    assert cli.main(["replay", str(synthetic_run(tmp_path / "r", rounds=1)), "--config", str(tmp_path / "nope.yaml")]) == 2
    assert "cannot read config" in capsys.readouterr().err
