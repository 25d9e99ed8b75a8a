"""Envelope <-> Float64MultiArray codec: round trips, metadata, one-line rejections.

Measured here (2 cores, other jobs running), d = 727,074 x 2 rows (11.6 MB), best of 30:
to_msg 1.5 ms (median 1.8), from_msg 0.24 ms (zero-copy view + isfinite), from_cdr 3.4 ms,
serialize_message 2.0 ms; assigning the numpy array itself to msg.data: 93 ms (median 138).
"""
from __future__ import annotations

import array
import os
import time

import numpy as np
import pytest

from rosutil import fresh_domain  # noqa: I001  (the session's registry: no other test takes this id)

os.environ["ROS_DOMAIN_ID"] = str(fresh_domain())
os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"

from rclpy.serialization import serialize_message  # noqa: E402
from std_msgs.msg import Float64MultiArray  # noqa: E402

from msgs_adapter.codec import from_cdr, from_msg, to_msg  # noqa: E402
from msgs_adapter.envelope import Envelope, EnvelopeError, checksum, make  # noqa: E402

pytestmark = pytest.mark.ros

rng = np.random.default_rng(7)


def admm_update(d: int = 50) -> Envelope:
    return make("update", "admm", 17, [rng.standard_normal(d), rng.standard_normal(d)], agent=3,
                eps="4", ret="-12.5")


def test_admm_update_round_trip_keeps_rows_and_label():
    env = admm_update()
    msg = to_msg(env)
    back = from_msg(msg)
    assert (back.kind, back.algo, back.round, back.agent, back.d) == ("update", "admm", 17, 3, 50)
    assert back.extra == {"eps": "4", "ret": "-12.5", "crc": checksum(back.rows)}
    assert back.label() == env.label()
    assert back.rows.shape == (2, 50)
    assert np.array_equal(back.rows, env.rows)


def test_layout_follows_the_protocol():
    env = admm_update(d=50)
    msg = to_msg(env)
    dim0, dim1 = msg.layout.dim
    assert (dim0.label, dim0.size, dim0.stride) == (env.label(), 2, 100)
    assert (dim1.label, dim1.size, dim1.stride) == ("d", 50, 50)
    assert msg.layout.data_offset == 0
    assert isinstance(msg.data, array.array) and msg.data.typecode == "d"
    assert np.array_equal(np.frombuffer(msg.data), env.rows.ravel())  # row-major


def test_hessian_round_trip_d5():
    d = 5
    g = rng.standard_normal((1, d))
    a = rng.standard_normal((d, d))
    env = make("hessian", "fednpg", 2, [g, a @ a.T], agent=0)
    msg = to_msg(env)
    assert [dim.size for dim in msg.layout.dim] == [d + 1, d]
    back = from_msg(msg)
    assert back.kind == "hessian" and back.rows.shape == (d + 1, d)
    assert np.array_equal(back.rows, env.rows)


def test_global_round_trip_without_agent():
    env = make("global", "admm", 0, [rng.standard_normal(30), np.zeros(30)], agents="0,2")
    back = from_msg(to_msg(env))
    assert back.agent is None and back.extra == {"agents": "0,2", "crc": checksum(back.rows)}
    assert np.array_equal(back.rows, env.rows)


def test_from_msg_is_zero_copy():
    msg = to_msg(admm_update())
    back = from_msg(msg)
    assert np.shares_memory(back.rows, np.frombuffer(msg.data))


def test_to_msg_copies_so_later_changes_do_not_leak():
    env = admm_update()
    msg = to_msg(env)
    env.rows[0, 0] += 1.0
    assert np.frombuffer(msg.data)[0] != env.rows[0, 0]


def test_from_cdr_of_serialized_message():
    env = admm_update()
    back = from_cdr(serialize_message(to_msg(env)))
    assert back.label() == env.label()
    assert np.array_equal(back.rows, env.rows)


def test_stats_block_follows_the_rows_through_cdr():
    stats = np.concatenate([[64.0], rng.standard_normal(4), rng.random(4)])
    env = make("global", "admm", 3, [rng.standard_normal(9), rng.standard_normal(9)], stats=stats, agents="0")
    msg = to_msg(env)
    assert len(msg.data) == 2 * 9 + 9 and msg.layout.dim[0].size == 2 and msg.layout.dim[1].size == 9
    back = from_cdr(serialize_message(msg))
    assert back.label() == env.label() and "stats=9" in back.label()
    assert np.array_equal(back.rows, env.rows) and np.array_equal(back.stats, stats)


# --- rejections: each is an EnvelopeError with a one-line reason -------------------------

def _good() -> Float64MultiArray:
    return to_msg(admm_update(d=50))


def _relabel(old: str, new: str):
    def mutate(msg):
        msg.layout.dim[0].label = msg.layout.dim[0].label.replace(old, new)
    return mutate


def _set_data(values):
    def mutate(msg):
        msg.data = array.array("d", values)
    return mutate


def _poke(index: int, value: float):
    def mutate(msg):
        msg.data[index] = value
    return mutate


def _dims(n: int):
    def mutate(msg):
        dims = list(msg.layout.dim)
        msg.layout.dim = (dims + dims)[:n]
    return mutate


def _rows_claim(rows: int):
    def mutate(msg):
        msg.layout.dim[0].size = rows
        msg.layout.dim[0].stride = rows * msg.layout.dim[1].size
    return mutate


def _offset(msg):
    msg.layout.data_offset = 4


def _stride(msg):
    msg.layout.dim[1].stride = 1


REJECTIONS = {
    "no dims": (_dims(0), r"0 dim\(s\)"),
    "one dim": (_dims(1), r"1 dim\(s\)"),
    "three dims": (_dims(3), r"3 dim\(s\)"),
    "dims disagree with label": (_rows_claim(3), r"dims say \(3, 50\)"),
    "wrong length": (_set_data([0.0] * 99), r"payload has 99 values.*needs 100"),
    "NaN": (_poke(7, float("nan")), r"1 non-finite"),
    "inf": (_poke(99, float("-inf")), r"1 non-finite"),
    "missing key": (_relabel(" round=17", ""), r"lacks required key\(s\) round"),
    "wrong version": (_relabel("fednpg/1", "fednpg/2"), r"wrong protocol version 'fednpg/2'"),
    "data_offset": (_offset, r"data_offset=4"),
    "not row-major": (_stride, r"not row-major"),
    "agent key missing": (_relabel(" agent=3", ""), r"lacks the agent key"),
}


@pytest.mark.parametrize("case", sorted(REJECTIONS))
def test_from_msg_rejects_with_one_line_reason(case):
    mutate, reason = REJECTIONS[case]
    msg = _good()
    mutate(msg)
    with pytest.raises(EnvelopeError, match=reason) as err:
        from_msg(msg)
    assert "\n" not in str(err.value)


def test_from_msg_rejects_non_messages():
    with pytest.raises(EnvelopeError, match="malformed Float64MultiArray"):
        from_msg(object())


@pytest.mark.parametrize("raw", [b"", b"\x00\x01\x00\x00garbage", "text"])
def test_from_cdr_rejects_undecodable_input(raw):
    with pytest.raises(EnvelopeError) as err:
        from_cdr(raw)
    assert "\n" not in str(err.value)


def test_from_cdr_rejects_truncated_bytes():
    raw = serialize_message(_good())
    with pytest.raises(EnvelopeError, match="do not decode"):
        from_cdr(raw[:200])


def test_large_conversion_is_a_memcpy_not_a_python_loop():
    """d = 727,074 x 2: the fast paths stay far below the ~100 ms element-wise path."""
    env = make("update", "admm", 1, rng.standard_normal((2, 727_074)), agent=1)
    best_to = best_from = float("inf")
    for _ in range(5):
        t0 = time.perf_counter()
        msg = to_msg(env)
        t1 = time.perf_counter()
        back = from_msg(msg)
        t2 = time.perf_counter()
        best_to, best_from = min(best_to, t1 - t0), min(best_from, t2 - t1)
    assert np.array_equal(back.rows, env.rows)
    print(f"to_msg {best_to * 1e3:.1f} ms, from_msg {best_from * 1e3:.1f} ms")
    assert best_to < 0.05 and best_from < 0.05


def test_payload_altered_after_sending_fails_its_checksum():
    msg = to_msg(make("update", "admm", 3, [np.ones(8), np.ones(8)], agent=2))
    msg.data[3] = 1.5
    with pytest.raises(EnvelopeError, match="does not match its checksum"):
        from_msg(msg)
