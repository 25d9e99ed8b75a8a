"""MCAP writing and reading without a ROS graph: CDR peeking, rosbag2 layout, crash
tolerance, split series, one-line errors of ``fednpg audit`` and ``fednpg replay``."""
from __future__ import annotations

import numpy as np
import pytest
from mcap.reader import make_reader

from mcaputil import VEC, cdr, independent_count, synthetic_run, vec_topic  # noqa: I001  (skips without rclpy)

from mcap_ros2.decoder import DecoderFactory
from rclpy.serialization import serialize_message
from std_msgs.msg import Float64MultiArray, MultiArrayDimension, String

from fednpg import cli
from fednpg.audit import audit
from msgs_adapter.envelope import make
from msgs_adapter.mcap_io import LogError, SplitWriter, Topic, cdr_layout, iter_records, message_definition, series, type_hash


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
    path = tmp_path / "t.mcap"
    w = SplitWriter(path)
    env = make("global", "admm", 1, [np.arange(4.0), np.ones(4)], agents="0")
    w.write(vec_topic("/fednpg/global"), cdr(env), 10, 5)
    w.write(Topic("/fednpg/status", "std_msgs/msg/String", "- history: unknown\n", type_hash("std_msgs/msg/String")),
            serialize_message(String(data="{}")), 20, 15, sequence=7)
    w.close()
    with open(path, "rb") as f:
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
        assert "offered_qos_profiles" in ch.metadata
        decoded = [(c.topic, m.log_time, m.publish_time, m.sequence, d) for _, c, m, d in reader.iter_decoded_messages()]
        bag = next(reader.iter_metadata())
    assert list(decoded[0][4].data) == [0, 1, 2, 3, 1, 1, 1, 1]
    assert decoded[0][4].layout.dim[0].label == env.label() and decoded[1][1:4] == (20, 15, 7)
    assert bag.name == "rosbag2" and "version: 9" in bag.metadata["serialized_metadata"]
    assert message_definition("no_such_pkg/msg/X") == ("unknown", "")


def test_truncated_file_is_read_to_its_last_chunk(tmp_path):
    path = tmp_path / "traffic.mcap"
    w = SplitWriter(path)
    ends = []
    for k in range(1, 5):
        w.write(vec_topic("/fednpg/agent_0/update"), cdr(make("update", "admm", k, [np.ones(6), np.ones(6)], agent=0)),
                k, k)
        w.flush()
        ends.append(w.bytes_written)
    w.close()
    data = path.read_bytes()
    cut = tmp_path / "cut" / "traffic.mcap"
    cut.parent.mkdir()
    truncated: list[str] = []
    cut.write_bytes(data[:ends[2] - 5])  # after the third chunk, inside its message index
    assert [r.log_time for r in iter_records(cut, truncated)] == [1, 2, 3]
    cut.write_bytes(data[:ends[1] + 30])  # inside the third chunk
    assert [r.log_time for r in iter_records(cut, truncated)] == [1, 2]
    assert truncated == [str(cut)] * 2
    truncated.clear()
    a = audit(cut)
    assert sorted(a.rounds) == [1, 2] and a.truncated == [str(cut)]
    assert len(list(iter_records(path, truncated))) == 4 and not truncated


@pytest.mark.parametrize("compression", ["zstd", "none"])
def test_corrupt_chunk_is_an_error(tmp_path, compression):
    path = tmp_path / "t.mcap"
    w = SplitWriter(path, compression)
    w.write(vec_topic("/fednpg/agent_0/update"), cdr(make("update", "admm", 1, [np.ones(50), np.ones(50)], agent=0)),
            1, 1)
    w.close()
    with open(path, "rb") as f:
        chunk = make_reader(f).get_summary().chunk_indexes[0]
    data = bytearray(path.read_bytes())
    data[chunk.chunk_start_offset + chunk.chunk_length // 2] ^= 0x55
    path.write_bytes(bytes(data))
    with pytest.raises(LogError, match="is corrupt"):
        list(iter_records(path))


def test_split_series_is_one_log(tmp_path):
    base = tmp_path / "traffic.mcap"
    w = SplitWriter(base, compression="lz4")
    for k in range(1, 4):
        w.write(vec_topic("/fednpg/agent_0/update"),
                cdr(make("update", "admm", k, [np.ones(3), np.ones(3)], agent=0)), k, k)
        if k < 3:
            w.rotate()
    assert w.close() == [base, tmp_path / "traffic_001.mcap", tmp_path / "traffic_002.mcap"]
    assert series(base) == w.paths and series(tmp_path) == w.paths
    assert series(tmp_path / "traffic_001.mcap") == [tmp_path / "traffic_001.mcap"]
    assert sorted(audit(base).rounds) == [1, 2, 3]
    for p in w.paths:
        with open(p, "rb") as f:
            assert make_reader(f, validate_crcs=True).get_summary().statistics.message_count == 1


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
    strings = tmp_path / "strings.mcap"
    w = SplitWriter(strings)
    w.write(Topic("/chatter", "std_msgs/msg/String", ""), serialize_message(String(data="hi")), 1, 1)
    w.close()
    (tmp_path / "config.yaml").write_text("settings: {agents: 2}\n")
    cases = {str(tmp_path / "missing.mcap"): "no such file", str(text): "is not an MCAP file",
             str(strings): "no fednpg traffic"}
    for path, message in cases.items():
        for cmd in (["audit", path], ["replay", path]):
            assert cli.main(cmd) == 2
            err = capsys.readouterr().err
            assert message in err and len(err.strip().splitlines()) == 1, (cmd, err)
    assert cli.main(["replay", str(synthetic_run(tmp_path / "r", rounds=1)), "--config", str(tmp_path / "nope.yaml")]) == 2
    assert "cannot read config" in capsys.readouterr().err
