"""MCAP files of fednpg traffic: rosbag2-style writing, crash-tolerant reading, CDR peeking.

No rclpy import, so ``fednpg audit`` works on any machine with numpy and ``mcap``.

Design choices a user may want to know:
- Files are what rosbag2's MCAP plugin writes: profile ``ros2``, one ``ros2msg`` schema
  per type with the full .msg text and its dependencies, message encoding ``cdr``, channel
  metadata ``offered_qos_profiles`` and ``topic_type_hash``, and on close a ``rosbag2``
  metadata record (``serialized_metadata``, bag metadata version 9) as Jazzy writes it.
- The .msg text comes from the installed share directory of the message package
  (``$AMENT_PREFIX_PATH`` or ``<sys.prefix>/share``); a type without one gets an empty
  schema of encoding ``unknown``, as rosbag2 does.
- A split log is ``traffic.mcap``, ``traffic_001.mcap``, ...; every reader here takes the
  first name and reads the whole series, each part being a complete MCAP file of its own.
- ``iter_records`` reads through the summary when there is one and streams the file
  otherwise, stopping cleanly at the last complete record: a recorder killed with SIGKILL
  loses only its unfinished chunk (and the recorder finishes a chunk every second).
- ``cdr_layout`` reads the Float64MultiArray header (dims, labels, element count) straight
  from the CDR bytes without touching the float64 payload: auditing an 11.6 MB Humanoid
  message costs microseconds, not a deserialisation.
"""
from __future__ import annotations

import json
import os
import re
import struct
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Iterator, NamedTuple

import yaml
import zstandard
from mcap.exceptions import EndOfFile, McapError
from mcap.reader import SeekingReader
from mcap.records import Channel, Message, Schema
from mcap.stream_reader import CRCValidationError, StreamReader
from mcap.writer import CompressionType, Writer

COMPRESSION = {"zstd": CompressionType.ZSTD, "lz4": CompressionType.LZ4, "none": CompressionType.NONE}
PRIMITIVES = {"bool", "byte", "char", "float32", "float64", "int8", "uint8", "int16", "uint16",
              "int32", "uint32", "int64", "uint64", "string", "wstring"}
_FIELD_TYPE = re.compile(r"(?:^|\n)\s*([a-zA-Z0-9_/]+)(?:\[[^\]]*\])?\s+")
_SPLIT = re.compile(r"_(\d{3,})$")
MAGIC = b"\x89MCAP0\r\n"
VECTOR_TYPE = "std_msgs/msg/Float64MultiArray"  # the type of every fednpg/1 message


class LogError(ValueError):
    """A log that cannot be read; ``str(err)`` is a one-line reason."""


# ---- message definitions ------------------------------------------------------------
def _share_dirs() -> list[Path]:
    prefixes = [p for p in os.environ.get("AMENT_PREFIX_PATH", "").split(os.pathsep) if p]
    return [Path(p) / "share" for p in prefixes] + [Path(sys.prefix) / "share"]


def _interface_file(type_name: str, suffix: str) -> Path | None:
    """``std_msgs/msg/String`` or ``std_msgs/String`` -> its installed .msg/.json file."""
    parts = type_name.split("/")
    pkg, sub, name = (parts[0], "msg", parts[1]) if len(parts) == 2 else parts
    for share in _share_dirs():
        path = share / pkg / sub / f"{name}{suffix}"
        if path.is_file():
            return path
    return None


def message_definition(type_name: str) -> tuple[str, str]:
    """(encoding, text) of a type's full definition, laid out as rosbag2 does.

    The type's own .msg text, then each dependency not yet written (sorted, depth first)
    after a line of 80 '=' and ``MSG: pkg/Type``.
    """
    seen: set[str] = set()

    def text_of(name: str) -> str:
        path = _interface_file(name, ".msg")
        if path is None:
            raise FileNotFoundError(name)
        text = path.read_text()
        pkg = name.split("/")[0]
        deps = sorted({t if "/" in t else f"{pkg}/{t}" for t in _FIELD_TYPE.findall(text) if t not in PRIMITIVES})
        for dep in deps:
            if dep not in seen:
                seen.add(dep)
                text += "\n" + "=" * 80 + f"\nMSG: {dep}\n" + text_of(dep)
        return text

    try:
        return "ros2msg", text_of(type_name)
    except FileNotFoundError:
        return "unknown", ""


def type_hash(type_name: str) -> str:
    """RIHS01 hash of a type from its installed .json description ("" if not installed)."""
    path = _interface_file(type_name, ".json")
    if path is None:
        return ""
    for entry in json.loads(path.read_text()).get("type_hashes", []):
        if entry.get("type_name") == type_name:
            return entry.get("hash_string", "")
    return ""


# ---- writing ------------------------------------------------------------------------
@dataclass(frozen=True)
class Topic:
    name: str
    type: str                  # e.g. std_msgs/msg/Float64MultiArray
    offered_qos: str           # YAML list, as rosbag2 writes it
    type_hash: str = ""


def split_name(base: Path, index: int) -> Path:
    return base if index == 0 else base.with_name(f"{base.stem}_{index:03d}{base.suffix}")


class SplitWriter:
    """MCAP writer that starts ``base_001.mcap``, ... on ``rotate()``; each part complete."""

    def __init__(self, base: str | Path, compression: str = "zstd", chunk_size: int = 1 << 20):
        if compression not in COMPRESSION:
            raise LogError(f"compression must be one of {', '.join(COMPRESSION)}, got {compression!r}")
        self.base, self.compression, self.chunk_size = Path(base), compression, chunk_size
        self.base.parent.mkdir(parents=True, exist_ok=True)
        self.index = -1
        self.paths: list[Path] = []
        self._open_next()

    def _open_next(self) -> None:
        self.index += 1
        path = split_name(self.base, self.index)
        self.paths.append(path)
        self._file = open(path, "wb")
        self._writer = Writer(self._file, chunk_size=self.chunk_size, compression=COMPRESSION[self.compression])
        self._writer.start(profile="ros2", library="fednpg_recorder (python mcap)")
        self._schemas: dict[str, int] = {}
        self._channels: dict[str, int] = {}
        self._topics: dict[str, Topic] = {}
        self._counts: dict[str, int] = {}
        self._t_first, self._t_last = None, 0

    @property
    def bytes_written(self) -> int:
        return self._file.tell()

    def write(self, topic: Topic, data: bytes, log_time: int, publish_time: int, sequence: int = 0) -> None:
        """Append one CDR message unchanged (the recorder never re-serialises)."""
        cid = self._channels.get(topic.name)
        if cid is None:
            cid = self._register(topic)
        self._writer.add_message(cid, log_time=log_time, data=data, publish_time=publish_time, sequence=sequence)
        self._counts[topic.name] += 1
        self._t_first = log_time if self._t_first is None else min(self._t_first, log_time)
        self._t_last = max(self._t_last, log_time)

    def _register(self, topic: Topic) -> int:
        sid = self._schemas.get(topic.type)
        if sid is None:
            encoding, text = message_definition(topic.type)
            sid = self._schemas[topic.type] = self._writer.register_schema(topic.type, encoding, text.encode())
        metadata = {"offered_qos_profiles": topic.offered_qos, "topic_type_hash": topic.type_hash}
        cid = self._channels[topic.name] = self._writer.register_channel(topic.name, "cdr", sid, metadata)
        self._topics[topic.name], self._counts[topic.name] = topic, 0
        return cid

    def flush(self) -> None:
        """Finish the open chunk and hand it to the OS: it survives a SIGKILL from now on."""
        self._writer.flush()

    def rotate(self) -> Path:
        """Close this part and start the next; topics are registered again on first use."""
        self._close_part()
        self._open_next()
        return self.paths[-1]

    def close(self) -> list[Path]:
        self._close_part()
        return self.paths

    def _close_part(self) -> None:
        self._writer.add_metadata("rosbag2", {"serialized_metadata": self._bag_metadata()})
        self._writer.finish()
        self._file.close()

    def _bag_metadata(self) -> str:
        """rosbag2's BagMetadata (version 9) of this part, so ``ros2 bag info`` reads the QoS right."""
        start = self._t_first or time.time_ns()
        ns = lambda v: {"nanoseconds": int(v)}  # noqa: E731
        topics = [{"topic_metadata": {"name": t.name, "type": t.type, "serialization_format": "cdr",
                                      "offered_qos_profiles": t.offered_qos, "type_description_hash": t.type_hash},
                   "message_count": self._counts[t.name]} for t in self._topics.values()]
        name = self.paths[-1].name
        count = sum(self._counts.values())
        doc = {"version": 9, "storage_identifier": "mcap", "duration": ns(self._t_last - start if count else 0),
               "starting_time": {"nanoseconds_since_epoch": int(start)}, "message_count": count,
               "topics_with_message_count": topics, "compression_format": "", "compression_mode": "",
               "relative_file_paths": [name],
               "files": [{"path": name, "starting_time": {"nanoseconds_since_epoch": int(start)},
                          "duration": ns(self._t_last - start if count else 0), "message_count": count}],
               "custom_data": {}, "ros_distro": os.environ.get("ROS_DISTRO", "jazzy")}
        return yaml.safe_dump(doc, sort_keys=False)


# ---- reading ------------------------------------------------------------------------
class Record(NamedTuple):
    topic: str
    type: str
    log_time: int
    publish_time: int
    data: bytes
    sequence: int = 0


def series(path: str | Path) -> list[Path]:
    """The parts of a (possibly split) log: ``x.mcap`` -> ``x.mcap, x_001.mcap, ...``.

    A run directory stands for its ``traffic.mcap``; a part name (``x_002.mcap``) for itself.
    """
    p = Path(path)
    if p.is_dir():
        p = p / "traffic.mcap"
    if not p.is_file():
        raise LogError(f"no such file: {p}")
    if _SPLIT.search(p.stem):
        return [p]
    parts, i = [p], 1
    while split_name(p, i).is_file():
        parts.append(split_name(p, i))
        i += 1
    return parts


def iter_records(path: str | Path, truncated: list[str] | None = None) -> Iterator[Record]:
    """Every message of one MCAP file in file order; chunk CRCs are checked.

    Uses the summary when the file has one, else streams from the start and stops at the
    last complete record (a killed recorder's file); then ``str(path)`` is appended to
    ``truncated`` if given. A CRC mismatch is a LogError, never a silent stop.
    """
    path = Path(path)
    try:
        f = open(path, "rb")
    except OSError as err:
        raise LogError(f"cannot open {path}: {err.strerror}") from None
    with f:
        if f.read(8) != MAGIC:
            raise LogError(f"{path} is not an MCAP file")
        try:
            yield from _indexed(f) or _stream(f, path, truncated)
        except (CRCValidationError, McapError, zstandard.ZstdError, RuntimeError, struct.error) as err:
            raise LogError(f"{path} is corrupt: {err or type(err).__name__}") from None


def _indexed(f) -> Iterator[Record] | None:
    """Messages through the summary's chunk index, or None if the file has no summary."""
    f.seek(0)
    try:
        reader = SeekingReader(f, validate_crcs=True)
        summary = reader.get_summary()
    except (McapError, struct.error, ValueError, EOFError):
        return None
    if summary is None or not summary.chunk_indexes:
        return None
    return (Record(ch.topic, schema.name if schema else "", m.log_time, m.publish_time, m.data, m.sequence)
            for schema, ch, m in reader.iter_messages(log_time_order=False))


def _stream(f, path: Path, truncated: list[str] | None) -> Iterator[Record]:
    f.seek(0)
    schemas: dict[int, str] = {}
    channels: dict[int, tuple[str, int]] = {}
    records = StreamReader(f, validate_crcs=True).records
    while True:
        try:
            rec = next(records)
        except StopIteration:
            return
        except (EndOfFile, struct.error):
            if f.tell() < os.fstat(f.fileno()).st_size:
                raise
            if truncated is not None:  # the file ends inside a record: a killed writer
                truncated.append(str(path))
            return
        if isinstance(rec, Schema):
            schemas[rec.id] = rec.name
        elif isinstance(rec, Channel):
            channels[rec.id] = (rec.topic, rec.schema_id)
        elif isinstance(rec, Message):
            topic, sid = channels.get(rec.channel_id, ("?", 0))
            yield Record(topic, schemas.get(sid, ""), rec.log_time, rec.publish_time, rec.data, rec.sequence)


def read_log(path: str | Path, truncated: list[str] | None = None) -> Iterator[Record]:
    """``iter_records`` over every part of a split log, in order."""
    for part in series(path):
        yield from iter_records(part, truncated)


# ---- CDR of std_msgs/msg/Float64MultiArray ------------------------------------------
class Layout(NamedTuple):
    dims: list[tuple[str, int, int]]   # (label, size, stride)
    data_offset: int
    count: int                         # number of float64 values in data
    data_start: int                    # byte offset of data[0] in the CDR buffer
    little: bool


def cdr_layout(buf: bytes | memoryview) -> Layout:
    """Parse a Float64MultiArray's CDR header without reading its payload.

    XCDR1: a 4-byte encapsulation header (0x0001 little endian, 0x0000 big), then the
    fields, each aligned to its size relative to the byte after that header.
    """
    if len(buf) < 12 or buf[0] != 0 or buf[1] not in (0, 1):
        raise ValueError("not a CDR buffer")
    little = buf[1] == 1
    u32 = struct.Struct("<I" if little else ">I").unpack_from
    pos = 4

    def align(n: int) -> None:
        nonlocal pos
        pos += (-(pos - 4)) % n

    def read_u32() -> int:
        nonlocal pos
        align(4)
        (v,) = u32(buf, pos)
        pos += 4
        return v

    n_dims = read_u32()
    if n_dims > 64:
        raise ValueError(f"implausible dim count {n_dims}")
    dims = []
    for _ in range(n_dims):
        n = read_u32()
        if n == 0 or pos + n > len(buf):
            raise ValueError("bad string length in layout")
        label = bytes(buf[pos:pos + n - 1]).decode("utf-8", "replace")
        pos += n
        size = read_u32()
        stride = read_u32()
        dims.append((label, size, stride))
    offset = read_u32()
    count = read_u32()
    align(8)
    if pos + 8 * count > len(buf):
        raise ValueError(f"data claims {count} float64 but the buffer ends at {len(buf)} bytes")
    return Layout(dims, offset, count, pos, little)
