"""Envelope <-> std_msgs/msg/Float64MultiArray, the only place that touches the ROS type.

Layout of every fednpg/1 message::

    layout.dim[0] = (label=<envelope label>, size=rows, stride=rows * d)
    layout.dim[1] = (label="d",              size=d,    stride=d)
    layout.data_offset = 0,  data = rows, row-major, then the label's ``stats=K`` floats

Speed matters at d = 727,074 (11.6 MB per message), so both directions avoid per-element
Python work: ``to_msg`` fills the field's ``array.array('d')`` straight from the numpy
buffer (one memcpy), and ``from_msg`` wraps ``msg.data`` with ``np.frombuffer`` (no copy).
Measured here for (2, 727074): to_msg ~1.5-2 ms, from_msg ~0.3 ms (the isfinite check),
from_cdr ~3.5-4 ms. Assigning the numpy array to ``msg.data`` instead takes 90-140 ms
(element-wise conversion); assigning ``arr.tobytes()`` is as fast but is refused when
ROS_PYTHON_CHECK_FIELDS=1, while an ``array.array('d')`` is accepted either way.
"""
from __future__ import annotations

import array

import numpy as np
from rclpy.serialization import deserialize_message
from std_msgs.msg import Float64MultiArray, MultiArrayDimension, String

from .envelope import Envelope, EnvelopeError, build


def to_msg(env: Envelope) -> Float64MultiArray:
    """Pack an Envelope into a Float64MultiArray (one copy of the payload)."""
    rows = np.ascontiguousarray(env.rows, dtype=np.float64)
    if rows.ndim != 2 or rows.shape[1] != env.d:
        raise EnvelopeError(f"rows have shape {rows.shape}, expected (rows, {env.d})")
    n, d = rows.shape
    msg = Float64MultiArray()
    msg.layout.dim = [
        MultiArrayDimension(label=env.label(), size=n, stride=n * d),
        MultiArrayDimension(label="d", size=d, stride=d),
    ]
    msg.layout.data_offset = 0
    data = array.array("d")
    data.frombytes(memoryview(rows).cast("B"))
    if env.stats.size:
        data.frombytes(memoryview(np.ascontiguousarray(env.stats, dtype=np.float64)).cast("B"))
    msg.data = data
    return msg


def from_msg(msg: Float64MultiArray) -> Envelope:
    """Validate a received message and return its Envelope, or raise EnvelopeError.

    ``rows`` of the result is a view of ``msg.data`` (zero-copy); copy it before
    changing it in place if the message is kept elsewhere (e.g. by a recorder).
    """
    try:
        return _decode(msg)
    except EnvelopeError:
        raise
    except (AttributeError, IndexError, TypeError, ValueError) as err:
        reason = str(err).splitlines()[0] if str(err) else type(err).__name__
        raise EnvelopeError(f"malformed Float64MultiArray: {reason}") from None


def _decode(msg: Float64MultiArray) -> Envelope:
    dims = list(msg.layout.dim)
    if len(dims) != 2:
        raise EnvelopeError(f"layout has {len(dims)} dim(s), fednpg/1 needs 2 (rows, d)")
    if msg.layout.data_offset != 0:
        raise EnvelopeError(f"layout.data_offset={msg.layout.data_offset}, fednpg/1 needs 0")
    rows, d = dims[0].size, dims[1].size
    if dims[0].stride != rows * d or dims[1].stride != d:
        raise EnvelopeError(
            f"dim strides ({dims[0].stride}, {dims[1].stride}) are not row-major for ({rows}, {d})")
    raw = msg.data
    if isinstance(raw, array.array) and raw.typecode == "d":
        data = np.frombuffer(raw, dtype=np.float64)
    else:  # only a locally built message can hold anything else
        data = np.asarray(raw, dtype=np.float64)
    return build(str(dims[0].label), data, shape=(rows, d))


def from_cdr(raw: bytes | bytearray | memoryview) -> Envelope:
    """Decode CDR bytes (raw subscription, MCAP record) into a validated Envelope."""
    if not isinstance(raw, (bytes, bytearray, memoryview)):
        raise EnvelopeError(f"CDR payload must be bytes, got {type(raw).__name__}")
    try:
        msg = deserialize_message(bytes(raw), Float64MultiArray)
    except RuntimeError as err:  # rclpy's RMWError
        reason = str(err).splitlines()[0] if str(err) else type(err).__name__
        raise EnvelopeError(f"CDR bytes do not decode as Float64MultiArray: {reason}") from None
    return from_msg(msg)


def text_from_cdr(raw: bytes | bytearray | memoryview) -> str:
    """The text of a recorded std_msgs/msg/String (a registration, a status); ValueError if not one."""
    try:
        return deserialize_message(bytes(raw), String).data
    except (RuntimeError, TypeError) as err:
        raise ValueError(f"CDR bytes do not decode as String: {str(err).splitlines()[0] if str(err) else err!r}") \
            from None
