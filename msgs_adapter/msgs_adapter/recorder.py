"""ROS 2 node ``fednpg_recorder``: every fednpg topic, byte for byte, into a rosbag2 MCAP bag.

Usage: ``python -m msgs_adapter.recorder --out RUN/traffic [--compression zstd|lz4|none]
[--split-bytes N] [--split-rounds N] [--topics-regex R]``

Design choices a user may want to know:
- Topics are found by polling the graph every 0.5 s (and at once when an agent registers);
  the default regex takes every topic under ``/fednpg``, every ``<ns>/fednpg/...`` and
  ``/diagnostics`` (every node's health, this fleet's or not). ``/fednpg/global``,
  ``/fednpg/register``, ``/fednpg/status``, ``/diagnostics`` and the server's
  ``/fednpg/telemetry/*`` numbers are subscribed before any publisher appears, so the first
  broadcast and the first round's numbers are never missed.
- Subscriptions are raw (``raw=True``): the CDR bytes that crossed the wire are written
  unchanged, never re-serialised. log_time is the received timestamp, publish_time the
  publisher's source timestamp, and the MCAP sequence field the publication sequence number.
- Each topic gets the QoS its publishers use (``msgs_adapter.qos``): large vectors are
  RELIABLE + KEEP_ALL, so the recorder is one more reliable reader the publishers wait
  for; register/status are TRANSIENT_LOCAL, so a late recorder still gets registrations.
- ``offered_qos_profiles`` and ``topic_type_hash`` come from the publishers' endpoint info
  in the graph when the topic's first message arrives.
- The open chunk is finished once a second, so a SIGKILL loses at most about a second of
  small messages. SIGINT/SIGTERM first drain what DDS already delivered (writing an
  11.6 MB message with zstd takes ~0.1 s, so a backlog builds up on fast rounds), then close
  the file with its summary and statistics; a second signal skips the drain.
- ``--split-bytes`` starts ``traffic_1.mcap`` etc. once a part exceeds N bytes;
  ``--split-rounds`` starts a new part at the global broadcast of rounds N+1, 2N+1, ...
"""
from __future__ import annotations

import argparse
import importlib
import re
import sys
import time

from msgs_adapter.dds_env import apply_large_message_profile

apply_large_message_profile()  # before rclpy loads the RMW: the large-message Fast DDS profile

import rclpy  # noqa: E402
from rclpy.node import Node  # noqa: E402
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy  # noqa: E402
from rclpy.signals import SignalHandlerOptions  # noqa: E402
from rosbags.interfaces import Qos, QosDurability, QosHistory, QosLiveliness, QosReliability, QosTime  # noqa: E402

from msgs_adapter import qos  # noqa: E402
from msgs_adapter.names import RECORDER  # noqa: E402
from msgs_adapter.round_numbers import ROUND_NUMBERS, number_topic  # noqa: E402
from msgs_adapter.signals import note_stops  # noqa: E402
from msgs_adapter.telemetry import DIAGNOSTICS_TOPIC  # noqa: E402
from msgs_adapter.mcap_io import VECTOR_TYPE, BagWriter, LogError, Topic, cdr_layout, type_hash  # noqa: E402

DEFAULT_TOPICS = r"(.*/)?fednpg/.+|/diagnostics"
STRING_TYPE = "std_msgs/msg/String"
KNOWN = {qos.GLOBAL_TOPIC: VECTOR_TYPE, qos.REGISTER_TOPIC: STRING_TYPE, qos.STATUS_TOPIC: STRING_TYPE,
         DIAGNOSTICS_TOPIC: "diagnostic_msgs/msg/DiagnosticArray",
         **{number_topic(c): "std_msgs/msg/Float64" for c in ROUND_NUMBERS}}


def profile_for(topic: str, type_name: str, offers: list[QoSProfile]) -> QoSProfile:
    """The subscription QoS: the project's profile for its own topics, else rosbag2's rule
    (RELIABLE / TRANSIENT_LOCAL only if every publisher offers it)."""
    if type_name == VECTOR_TYPE:
        return qos.large_vectors()
    if topic in (qos.REGISTER_TOPIC, qos.STATUS_TOPIC):
        return qos.registration()
    if topic.endswith("/metrics"):
        return qos.metrics()
    reliable = all(o.reliability == ReliabilityPolicy.RELIABLE for o in offers)
    latched = bool(offers) and all(o.durability == DurabilityPolicy.TRANSIENT_LOCAL for o in offers)
    return QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE if reliable else ReliabilityPolicy.BEST_EFFORT,
                      durability=DurabilityPolicy.TRANSIENT_LOCAL if latched else DurabilityPolicy.VOLATILE)


def bag_qos(profile: QoSProfile) -> Qos:
    """An rclpy QoS profile as rosbags writes it into bag metadata (v9 enum names)."""
    def duration(d) -> QosTime:
        return QosTime(*divmod(d.nanoseconds, 10**9))

    return Qos(QosHistory[profile.history.name], profile.depth, QosReliability[profile.reliability.name],
               QosDurability[profile.durability.name], duration(profile.deadline), duration(profile.lifespan),
               QosLiveliness[profile.liveliness.name], duration(profile.liveliness_lease_duration),
               profile.avoid_ros_namespace_conventions)


def message_class(type_name: str):
    pkg, sub, name = type_name.split("/")
    return getattr(importlib.import_module(f"{pkg}.{sub}"), name)


class Recorder(Node):
    def __init__(self, out: str, compression: str = "zstd", split_bytes: int = 0, split_rounds: int = 0,
                 topics_regex: str = DEFAULT_TOPICS):
        super().__init__(RECORDER)
        self.writer = BagWriter(out, compression)
        self.pattern = re.compile(topics_regex)
        self.split_bytes, self.split_rounds = split_bytes, split_rounds
        self.subscribed: dict[str, str] = {}
        self.topics: dict[str, Topic] = {}
        self.round_block: int | None = None
        self.dirty = False
        self.count = 0
        for name, type_name in KNOWN.items():
            if self.pattern.fullmatch(name):
                self._subscribe(name, type_name)
        self.create_timer(0.5, self.discover)
        self.create_timer(1.0, self._flush)
        self.get_logger().info(f"recording {topics_regex!r} to {out} ({compression})")

    def discover(self) -> None:
        for name, types in self.get_topic_names_and_types():
            if name in self.subscribed or not self.pattern.fullmatch(name):
                continue
            if len(types) != 1:
                self.get_logger().warning(f"not recording {name}: publishers disagree on its type {types}")
                continue
            self._subscribe(name, types[0])

    def _subscribe(self, name: str, type_name: str) -> None:
        try:
            cls = message_class(type_name)
        except (ImportError, AttributeError, ValueError):
            self.get_logger().warning(f"not recording {name}: type {type_name} is not installed")
            self.subscribed[name] = type_name
            return
        offers = [i.qos_profile for i in self.get_publishers_info_by_topic(name)]
        self.subscribed[name] = type_name
        self.create_subscription(cls, name, lambda data, info: self._on_message(name, type_name, data, info),
                                 profile_for(name, type_name, offers), raw=True)
        self.get_logger().info(f"recording {name} [{type_name}]")

    def _topic(self, name: str, type_name: str) -> Topic:
        """Channel info, taken from the publishers when the topic's first message arrives."""
        if name not in self.topics:
            pubs = self.get_publishers_info_by_topic(name)
            hashes = {str(p.topic_type_hash) for p in pubs} - {""}
            self.topics[name] = Topic(name, type_name, tuple(bag_qos(p.qos_profile) for p in pubs),
                                      hashes.pop() if len(hashes) == 1 else type_hash(type_name))
        return self.topics[name]

    def _on_message(self, name: str, type_name: str, data: bytes, info: dict) -> None:
        if self.split_rounds and name == qos.GLOBAL_TOPIC:
            self._maybe_split_by_round(data)
        received = info.get("received_timestamp") or 0
        self.writer.write(self._topic(name, type_name), data, log_time=received,
                          publish_time=info.get("source_timestamp") or received,
                          sequence=info.get("publication_sequence_number") or 0)
        self.count += 1
        self.dirty = True
        if name == qos.REGISTER_TOPIC:
            self.discover()  # the agent's update topic exists now: subscribe before its first reply
        if self.split_bytes and self.writer.bytes_written >= self.split_bytes:
            self._rotate()

    def _maybe_split_by_round(self, data: bytes) -> None:
        try:
            words = dict(w.partition("=")[::2] for w in cdr_layout(data).dims[0][0].split()[1:])
            rnd, done = int(words["round"]), words.get("done") == "1"
        except (ValueError, KeyError, IndexError):
            return
        block = (rnd - 1) // self.split_rounds
        if self.round_block is not None and block > self.round_block and not done:
            self._rotate()
        if not done:
            self.round_block = block

    def _rotate(self) -> None:
        self.get_logger().info(f"starting {self.writer.rotate()}")

    def _flush(self) -> None:
        if self.dirty:
            self.writer.flush()
            self.dirty = False

    def close(self) -> None:
        """Summary, statistics and rosbag2 metadata; printed, as rclpy may be shut down already."""
        for path in self.writer.close():
            print(f"fednpg_recorder: closed {path}", flush=True)


def parse_args(argv: list[str]) -> argparse.Namespace:
    p = argparse.ArgumentParser(prog="fednpg_recorder", description="record fednpg traffic to a rosbag2 MCAP bag")
    p.add_argument("--out", required=True, help="bag directory to create (files NAME_0.mcap, NAME_1.mcap, ...)")
    p.add_argument("--compression", default="zstd", choices=["zstd", "lz4", "none"])
    p.add_argument("--split-bytes", type=int, default=0, help="start a new part after N bytes (0: never)")
    p.add_argument("--split-rounds", type=int, default=0, help="start a new part every N rounds (0: never)")
    p.add_argument("--topics-regex", default=DEFAULT_TOPICS, help="record topics whose full name matches")
    args = p.parse_args(argv)
    if args.split_bytes < 0 or args.split_rounds < 0:
        p.error("--split-bytes and --split-rounds must be >= 0")
    try:
        re.compile(args.topics_regex)
    except re.error as err:
        p.error(f"--topics-regex: {err}")
    return args


def spin_until_signalled(node: Recorder, idle_s: float = 0.5) -> None:
    """Spin until SIGINT/SIGTERM, then drain: keep writing what the DDS readers already
    hold (acknowledged to the publishers, so lost otherwise) until ``idle_s`` passes
    without a message. A second signal stops at once."""
    signals, _ = note_stops(escalate=False)  # the second one ends the drain, not the file
    while not signals:
        rclpy.spin_once(node, timeout_sec=0.2)
    seen, last = node.count, time.monotonic()
    while len(signals) < 2 and time.monotonic() - last < idle_s:
        rclpy.spin_once(node, timeout_sec=0.05)
        if node.count != seen:
            seen, last = node.count, time.monotonic()


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv if argv is None else argv
    args = parse_args(rclpy.utilities.remove_ros_args(argv)[1:])
    rclpy.init(args=argv, signal_handler_options=SignalHandlerOptions.NO)
    node, code = None, 0
    try:
        node = Recorder(args.out, args.compression, args.split_bytes, args.split_rounds, args.topics_regex)
        spin_until_signalled(node)
    except KeyboardInterrupt:  # Ctrl-C before the handlers were installed
        pass
    except (LogError, OSError) as err:
        print(f"fednpg_recorder: error: {err}", file=sys.stderr)
        code = 2
    finally:
        if node is not None:
            node.close()
            node.destroy_node()
        rclpy.try_shutdown()
    return code


if __name__ == "__main__":
    sys.exit(main())
