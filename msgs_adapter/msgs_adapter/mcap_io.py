"""rosbag2 bags of fednpg traffic: writing, crash-tolerant reading, CDR peeking.

No rclpy import, so ``fednpg audit`` works on any machine with numpy, ``mcap`` and ``rosbags``.

Design choices a user may want to know:
- A recording is a rosbag2 bag directory as ``ros2 bag record -s mcap`` writes it:
  ``traffic/metadata.yaml`` (bag metadata version 9, QoS profiles as YAML sequences) and
  ``traffic/traffic_0.mcap``, ``traffic_1.mcap``, ... So ``ros2 bag info``, ``ros2 bag play``,
  ``rosbags``' AnyReader and Foxglove open it as they open any bag.
- Each .mcap is what rosbag2's MCAP plugin writes: profile ``ros2``, one ``ros2msg`` schema per
  type with its full definition, message encoding ``cdr``, channel metadata
  ``offered_qos_profiles`` and ``topic_type_hash``, and on close a ``rosbag2`` metadata record.
- Definitions, RIHS01 hashes and the v9 QoS layout come from ``rosbags`` (its Jazzy typestore
  and metadata dumper), not from hand-built YAML. The MCAP records themselves are written with
  the ``mcap`` library rather than ``rosbags.rosbag2.Writer``: that writer keeps a whole chunk in
  memory until it fills, cannot finish one on demand, splits no files and drops the publish time
  and sequence number; a recorder must lose at most a second of traffic to a SIGKILL.
- ``metadata.yaml`` is rewritten (atomically) at every flush, so the bag a killed recorder
  leaves still lists every part with the counts of what reached the disk.
- Readers take the bag directory, a run directory (its ``traffic/`` bag), or a bare .mcap;
  a bag's first file stands for the whole bag. The pre-bag layout (``traffic.mcap``,
  ``traffic_001.mcap``, ...) of older runs is still read.
- ``iter_records`` reads through the summary when there is one and streams the file
  otherwise, stopping cleanly at the last complete record: a recorder killed with SIGKILL
  loses only its unfinished chunk (and the recorder finishes a chunk every second).
- ``cdr_layout`` reads the Float64MultiArray header (dims, labels, element count) straight
  from the CDR bytes without touching the float64 payload: auditing an 11.6 MB Humanoid
  message costs microseconds, not a deserialisation.
"""
from __future__ import annotations

import os
import re
import struct
import time
from dataclasses import dataclass, field
from functools import lru_cache
from pathlib import Path
from typing import Iterator, NamedTuple

import yaml
import zstandard
from mcap.exceptions import EndOfFile, McapError
from mcap.reader import SeekingReader
from mcap.records import Channel, Message, Schema
from mcap.stream_reader import CRCValidationError, StreamReader
from mcap.writer import CompressionType, Writer
from rosbags.interfaces import Qos
from rosbags.rosbag2.metadata import dump_qos_v9
from rosbags.typesys import Stores, get_typestore
from rosbags.typesys.base import TypesysError
from rosbags.typesys.store import Typestore

COMPRESSION = {"zstd": CompressionType.ZSTD, "lz4": CompressionType.LZ4, "none": CompressionType.NONE}
_SPLIT = re.compile(r"_(\d{3,})$")  # a part of the pre-bag layout: traffic_001.mcap
MAGIC = b"\x89MCAP0\r\n"
VECTOR_TYPE = "std_msgs/msg/Float64MultiArray"  # the type of every fednpg/1 message
BAG_METADATA = "metadata.yaml"


class LogError(ValueError):
    """A log that cannot be read; ``str(err)`` is a one-line reason."""


# ---- message definitions ------------------------------------------------------------
@lru_cache(maxsize=1)
def typestore() -> Typestore:
    """Jazzy's message types (std_msgs, diagnostic_msgs, ...), as rosbags ships them."""
    return get_typestore(Stores.ROS2_JAZZY)


def message_definition(type_name: str) -> tuple[str, str]:
    """(encoding, text) of a type's full definition as rosbag2 lays it out (dependencies
    after a line of 80 '='); ("unknown", "") for a type Jazzy does not define, as rosbag2 does."""
    try:
        return "ros2msg", typestore().generate_msgdef(type_name, ros_version=2)[0]
    except TypesysError:
        return "unknown", ""


def type_hash(type_name: str) -> str:
    """RIHS01 hash of a type ("" if Jazzy does not define it)."""
    try:
        return typestore().hash_rihs01(type_name)
    except (KeyError, TypesysError):
        return ""


# ---- writing ------------------------------------------------------------------------
@dataclass(frozen=True)
class Topic:
    name: str
    type: str                        # e.g. std_msgs/msg/Float64MultiArray
    offered_qos: tuple[Qos, ...] = ()  # the publishers' profiles
    type_hash: str = ""


@dataclass
class _Part:
    """What one .mcap of a bag holds, for the bag's metadata."""
    path: Path
    counts: dict[str, int] = field(default_factory=dict)
    t_first: int | None = None
    t_last: int = 0

    def add(self, topic: str, log_time: int) -> None:
        self.counts[topic] = self.counts.get(topic, 0) + 1
        self.t_first = log_time if self.t_first is None else min(self.t_first, log_time)
        self.t_last = max(self.t_last, log_time)

    def file_info(self) -> dict:
        start = self.t_first or 0
        return {"path": self.path.name, "starting_time": {"nanoseconds_since_epoch": start},
                "duration": {"nanoseconds": self.t_last - start if self.t_first is not None else 0},
                "message_count": sum(self.counts.values())}


def part_name(bag: Path, index: int) -> Path:
    return bag / f"{bag.name}_{index}.mcap"


class BagWriter:
    """A rosbag2 bag directory; ``rotate()`` starts the next ``<name>_K.mcap``, each complete."""

    def __init__(self, bag: str | Path, compression: str = "zstd", chunk_size: int = 1 << 20):
        if compression not in COMPRESSION:
            raise LogError(f"compression must be one of {', '.join(COMPRESSION)}, got {compression!r}")
        self.bag, self.compression, self.chunk_size = Path(bag), compression, chunk_size
        if self.bag.suffix == ".mcap":
            raise LogError(f"a bag is a directory: give {self.bag.with_suffix('')}, not {self.bag}")
        if self.bag.exists() and any(self.bag.iterdir()):
            raise LogError(f"{self.bag} exists already and is not empty; not overwriting a recording")
        self.bag.mkdir(parents=True, exist_ok=True)
        self.parts: list[_Part] = []
        self.topics: dict[str, Topic] = {}
        self._open_next()

    @property
    def paths(self) -> list[Path]:
        return [p.path for p in self.parts]

    def _open_next(self) -> None:
        self.parts.append(_Part(part_name(self.bag, len(self.parts))))
        self._file = open(self.parts[-1].path, "wb")
        self._writer = Writer(self._file, chunk_size=self.chunk_size, compression=COMPRESSION[self.compression])
        self._writer.start(profile="ros2", library="fednpg_recorder (python mcap)")
        self._file.flush()  # the header on disk before the metadata lists the file (a SIGKILL now)
        self._schemas: dict[str, int] = {}
        self._channels: dict[str, int] = {}
        self._write_metadata()

    @property
    def bytes_written(self) -> int:
        """Bytes of the open part."""
        return self._file.tell()

    def write(self, topic: Topic, data: bytes, log_time: int, publish_time: int, sequence: int = 0) -> None:
        """Append one CDR message unchanged (the recorder never re-serialises)."""
        cid = self._channels.get(topic.name)
        if cid is None:
            cid = self._register(topic)
        self._writer.add_message(cid, log_time=log_time, data=data, publish_time=publish_time, sequence=sequence)
        self.parts[-1].add(topic.name, log_time)

    def _register(self, topic: Topic) -> int:
        sid = self._schemas.get(topic.type)
        if sid is None:
            encoding, text = message_definition(topic.type)
            sid = self._schemas[topic.type] = self._writer.register_schema(topic.type, encoding, text.encode())
        qos = yaml.safe_dump(dump_qos_v9(list(topic.offered_qos)), sort_keys=False) if topic.offered_qos else ""
        metadata = {"offered_qos_profiles": qos, "topic_type_hash": topic.type_hash}
        cid = self._channels[topic.name] = self._writer.register_channel(topic.name, "cdr", sid, metadata)
        self.topics.setdefault(topic.name, topic)
        self.parts[-1].counts.setdefault(topic.name, 0)
        return cid

    def flush(self) -> None:
        """Finish the open chunk and hand it to the OS, and the bag's metadata with it: both
        survive a SIGKILL from now on."""
        self._writer.flush()
        self._file.flush()
        self._write_metadata()

    def rotate(self) -> Path:
        """Close this part and start the next; topics are registered again on first use."""
        self._close_part()
        self._open_next()
        return self.paths[-1]

    def close(self) -> list[Path]:
        self._close_part()
        self._write_metadata()
        return self.paths

    def _close_part(self) -> None:
        self._writer.add_metadata("rosbag2", {"serialized_metadata": yaml.safe_dump(self._info(), sort_keys=False)})
        self._writer.finish()
        self._file.close()

    def _info(self) -> dict:
        """rosbag2's BagMetadata (version 9) of the bag so far."""
        counts: dict[str, int] = {}
        for part in self.parts:
            for name, n in part.counts.items():
                counts[name] = counts.get(name, 0) + n
        starts = [p.t_first for p in self.parts if p.t_first is not None]
        start, end = (min(starts), max(p.t_last for p in self.parts)) if starts else (time.time_ns(), None)
        topics = [{"topic_metadata": {"name": t.name, "type": t.type, "serialization_format": "cdr",
                                      "offered_qos_profiles": dump_qos_v9(list(t.offered_qos)),
                                      "type_description_hash": t.type_hash},
                   "message_count": counts.get(t.name, 0)} for t in self.topics.values()]
        return {"version": 9, "storage_identifier": "mcap",
                "duration": {"nanoseconds": end - start if end is not None else 0},
                "starting_time": {"nanoseconds_since_epoch": start}, "message_count": sum(counts.values()),
                "topics_with_message_count": topics, "compression_format": "", "compression_mode": "",
                "relative_file_paths": [p.path.name for p in self.parts],
                "files": [p.file_info() for p in self.parts],
                "custom_data": {}, "ros_distro": os.environ.get("ROS_DISTRO", "jazzy")}

    def _write_metadata(self) -> None:
        path = self.bag / BAG_METADATA
        tmp = path.with_name(path.name + ".tmp")
        tmp.write_text(yaml.safe_dump({"rosbag2_bagfile_information": self._info()}, sort_keys=False))
        os.replace(tmp, path)


# ---- reading ------------------------------------------------------------------------
class Record(NamedTuple):
    topic: str
    type: str
    log_time: int
    publish_time: int
    data: bytes
    sequence: int = 0


def series(path: str | Path) -> list[Path]:
    """The .mcap files of a log, in order.

    A bag directory stands for the files its metadata.yaml lists, a run directory for its
    ``traffic/`` bag, and a bag's first file for the whole bag; any other .mcap for itself.
    Pre-bag runs: ``x.mcap`` stands for ``x.mcap, x_001.mcap, ...``.
    """
    p = Path(path)
    if p.is_dir():
        if (p / BAG_METADATA).is_file():
            return bag_files(p)
        if (p / "traffic" / BAG_METADATA).is_file():
            return bag_files(p / "traffic")
        p = p / "traffic.mcap"
    if not p.is_file():
        raise LogError(f"no such file: {p}")
    if (p.parent / BAG_METADATA).is_file():
        return bag_files(p.parent) if p == part_name(p.parent, 0) else [p]
    if _SPLIT.search(p.stem):
        return [p]
    parts, i = [p], 1
    while (nxt := p.with_name(f"{p.stem}_{i:03d}{p.suffix}")).is_file():
        parts.append(nxt)
        i += 1
    return parts


def bag_files(bag: Path) -> list[Path]:
    """The files a bag's metadata.yaml lists; a one-line LogError if it is unreadable."""
    meta = bag / BAG_METADATA
    try:
        info = yaml.safe_load(meta.read_text())["rosbag2_bagfile_information"]
        names = [str(n) for n in info["relative_file_paths"]]
    except (OSError, yaml.YAMLError, KeyError, TypeError) as err:
        raise LogError(f"{meta} is not rosbag2 metadata: {err!r}") from None
    files = [bag / Path(n).name for n in names]
    missing = [f.name for f in files if not f.is_file()]
    if not files:
        raise LogError(f"bag {bag} lists no files")
    if missing:
        raise LogError(f"bag {bag} lacks the file(s) its metadata lists: {', '.join(missing)}")
    return files


def log_home(path: str | Path) -> Path:
    """The run directory a log belongs to, where its config.yaml and keys/ live."""
    first = series(path)[0]
    return first.parent.parent if (first.parent / BAG_METADATA).is_file() else first.parent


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
