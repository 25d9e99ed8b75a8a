"""Bag writer throughput: our BagWriter (the mcap library) against rosbags.rosbag2.Writer.

    python scripts/bench_bag_writer.py [--d 727074] [--messages 40]

Writes the same CDR messages (Float64MultiArray of two rows of d doubles: a Humanoid global
at the default d) into a fresh bag with each writer, zstd chunk compression on both, and
prints MB/s of CDR written. Why it matters: the recorder must keep up with the fleet's
uplink, and issue #12 asked whether rosbags' writer could replace ours.
"""
from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import numpy as np
from rclpy.serialization import serialize_message
from rosbags.rosbag2 import CompressionFormat, CompressionMode, StoragePlugin, Writer

from msgs_adapter.codec import to_msg
from msgs_adapter.envelope import make
from msgs_adapter.mcap_io import VECTOR_TYPE, BagWriter, Topic, type_hash, typestore


def payloads(d: int, n: int) -> list[bytes]:
    rng = np.random.default_rng(0)
    theta = rng.standard_normal(d)
    return [serialize_message(to_msg(make("global", "admm", k, [theta + 1e-3 * k, theta]))) for k in range(1, n + 1)]


def ours(bag: Path, data: list[bytes]) -> float:
    t0 = time.perf_counter()
    w = BagWriter(bag)
    topic = Topic("/fednpg/global", VECTOR_TYPE, (), type_hash(VECTOR_TYPE))
    last = t0
    for k, raw in enumerate(data):
        w.write(topic, raw, k, k)
        if time.perf_counter() - last >= 1.0:  # the recorder finishes a chunk (and the metadata) every second
            w.flush()
            last = time.perf_counter()
    w.close()
    return time.perf_counter() - t0


def theirs(bag: Path, data: list[bytes]) -> float:
    t0 = time.perf_counter()
    w = Writer(bag, version=9, storage_plugin=StoragePlugin.MCAP)
    w.set_compression(CompressionMode.STORAGE, CompressionFormat.ZSTD)
    w.open()
    conn = w.add_connection("/fednpg/global", VECTOR_TYPE, typestore=typestore())
    for k, raw in enumerate(data):
        w.write(conn, k, raw)
    w.close()
    return time.perf_counter() - t0


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--d", type=int, default=727_074)
    p.add_argument("--messages", type=int, default=40)
    a = p.parse_args()
    data = payloads(a.d, a.messages)
    mb = sum(map(len, data)) / 1e6
    with tempfile.TemporaryDirectory() as tmp:
        for name, fn in (("BagWriter (mcap library, zstd)", ours), ("rosbags Writer (storage zstd)", theirs)):
            s = fn(Path(tmp) / name.split()[0], data)
            size = sum(f.stat().st_size for f in (Path(tmp) / name.split()[0]).glob("*.mcap")) / 1e6
            print(f"{name:32s} {mb / s:7.1f} MB/s of CDR  ({a.messages} x {mb / a.messages:.1f} MB, "
                  f"{s:.2f} s, file {size:.0f} MB)")


if __name__ == "__main__":
    main()
