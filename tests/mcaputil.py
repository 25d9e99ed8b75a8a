"""Helpers for the MCAP tests: synthetic federation logs, log rewriting, independent counts."""
from __future__ import annotations

from collections import Counter
from pathlib import Path
from typing import Callable, Iterable

import numpy as np
import pytest
from answering import answering
from mcap.reader import make_reader
from rosbags.interfaces import Qos, QosDurability, QosHistory, QosLiveliness, QosReliability, QosTime
from rosbags.highlevel import AnyReader
from rosbags.rosbag2.metadata import parse_qos

pytest.importorskip("rclpy", reason="needs ROS 2 (pip install 'ros-jazzy-rclpy[fastrtps]')")

from rclpy.serialization import deserialize_message, serialize_message  # noqa: E402
from std_msgs.msg import Float64MultiArray  # noqa: E402

from fednpg.config import from_dict  # noqa: E402
from fednpg.runs import write_config  # noqa: E402
from fednpg_server_node.server import FedServer, RoundResult  # noqa: E402
from msgs_adapter.codec import to_msg  # noqa: E402
from msgs_adapter.envelope import Envelope, make  # noqa: E402
from msgs_adapter.mcap_io import BagWriter, Topic, iter_records, series, type_hash  # noqa: E402
from msgs_adapter.moments import Moments  # noqa: E402
from msgs_adapter.signing import Signer, init_keys, principal  # noqa: E402

VEC = "std_msgs/msg/Float64MultiArray"
QOS = (Qos(QosHistory.KEEP_ALL, 0, QosReliability.RELIABLE, QosDurability.VOLATILE, QosTime(0, 0), QosTime(0, 0),
           QosLiveliness.AUTOMATIC, QosTime(0, 0), False),)


def vec_topic(name: str) -> Topic:
    return Topic(name, VEC, QOS, type_hash(VEC))


def cdr(env: Envelope) -> bytes:
    return serialize_message(to_msg(env))


def fake_reply(algo: str, b: Envelope, agent: int, rng: np.random.Generator, h: np.ndarray,
               probe: np.ndarray | None = None) -> Envelope:
    """What a well-behaved agent would answer, with made-up but valid numbers: under the
    line search, the KL along the probe ``y`` is its quadratic model 0.5 s^2 y^T H y."""
    d, rnd = b.d, b.round
    if b.kind == "cgvec":
        return make("fvp", algo, rnd, h @ b.rows[0], agent=agent, it=b.extra["it"])
    if b.kind == "probe":
        return make("curv", algo, rnd, np.array([b.rows[0] @ h @ b.rows[0]]), agent=agent)
    if b.kind == "trial":
        s, c = b.rows[0], probe @ h @ probe
        return make("lsgain", algo, rnd, [s * c - 0.25 * s * s * c, 0.5 * s * s * c], agent=agent)
    g = rng.standard_normal(d)
    batch = {"eps": 1, "ret": "1.0", "steps": 10}
    if b.moments is not None:  # the moments of 10 made-up observations
        batch["stats"] = Moments.of(rng.standard_normal((10, b.moments.mean.size)) + agent).vector()
    if algo == "admm":
        return make("update", algo, rnd, [np.linalg.solve(h, g), g], agent=agent, **batch)
    if algo == "fednpg":
        return make("hessian", algo, rnd, [g[None, :], h], agent=agent, **batch)
    if algo == "fednpg-cg":
        return make("grad", algo, rnd, g, agent=agent, **batch)
    return make("delta", algo, rnd, 0.01 * g, agent=agent, **batch)


def synthetic_run(out: Path, algo: str = "admm", rounds: int = 3, agents: int = 3, d: int = 8,
                  seed: int = 0, drop: frozenset = frozenset(), signed: bool = False, run_id: str = "",
                  **settings) -> Path:
    """A run directory with config.yaml and a traffic/ bag made by a real FedServer and
    fake agents, in the order a recorder would see it. Agents in ``drop`` (round, agent)
    do not answer that round: the server goes on without them. ``signed``: the run has
    ``keys/`` and every message is signed by its sender, as on a fleet; with ``run_id`` the
    config.yaml and every signature carry it."""
    cfg = from_dict({"algo": algo, "agents": agents, "iterations": rounds, "seed": seed, "cg_iters": 4, **settings})
    out.mkdir(parents=True, exist_ok=True)
    write_config(out, cfg, {"run_id": run_id} if run_id else None)
    rng = np.random.default_rng(seed)
    hs = []
    for _ in range(agents):
        a = rng.standard_normal((d, d))
        hs.append(a @ a.T + d * np.eye(d))
    srv = FedServer.fresh(cfg.server, list(range(agents)), rng.standard_normal(d), obs_dim=3)
    w = BagWriter(out / "traffic")
    t = [1_000]
    probe = None

    signers = {}
    if signed:
        init_keys(out / "keys", list(range(agents)))
        signers = {a: Signer.load(out / "keys", principal(a), run_id) for a in [None, *range(agents)]}

    def put(topic: str, env: Envelope) -> None:
        env = signers[env.agent].sign(env) if signers else env
        t[0] += 1_000
        w.write(vec_topic(topic), cdr(env), t[0], t[0] - 10)

    for _ in range(rounds):
        b = srv.open_round()
        while True:
            put("/fednpg/global", b)
            probe = b.rows[0] if b.kind == "probe" else probe
            for a in srv.selected if b.kind == "global" else srv.ask.agents:
                if (b.round, a) in drop:
                    continue
                reply = answering(srv, fake_reply(algo, b, a, rng, hs[a], probe))
                put(f"/robot_{a}/fednpg/agent_{a}/update", reply)
                srv.offer(reply)
            out_ = srv.close_phase()
            if isinstance(out_, RoundResult):
                break
            b = out_
    put("/fednpg/global", srv.closing())
    w.close()
    return out / "traffic"


def rewrite(src: Path, dst: Path, edit: Callable[[list[tuple]], Iterable[tuple]]) -> Path:
    """Copy a log into the bag ``dst`` through ``edit`` on its (topic, type, log_time,
    publish_time, data) list."""
    meta, msgs = {}, []
    for part in series(src):
        with open(part, "rb") as f:
            meta.update({c.topic: c.metadata for c in make_reader(f).get_summary().channels.values()})
        msgs += [(r.topic, r.type, r.log_time, r.publish_time, r.data) for r in iter_records(part)]
    w = BagWriter(dst)
    for topic, typ, lt, pt, data in edit(msgs):
        qos = tuple(parse_qos(meta[topic]["offered_qos_profiles"])) if topic in meta else QOS
        w.write(Topic(topic, typ, qos, meta.get(topic, {}).get("topic_type_hash", type_hash(typ))), data, lt, pt)
    w.close()
    return dst


def decode(data: bytes) -> Float64MultiArray:
    return deserialize_message(data, Float64MultiArray)


def label_of(data: bytes) -> dict[str, str]:
    words = decode(data).layout.dim[0].label.split()[1:]
    return dict(w.split("=", 1) for w in words)


def independent_count(path: Path) -> tuple[Counter, Counter, Counter]:
    """Per (round, agent): float64 count and CDR bytes of uplink messages; per round: downlink
    bytes. With rosbags' bag reader and rclpy's deserializer, nothing of the code under test."""
    floats, wire, down = Counter(), Counter(), Counter()
    with AnyReader([Path(path)]) as reader:
        for conn, _t, data in reader.messages():
            if conn.msgtype != VEC:
                continue
            msg, meta = decode(data), label_of(data)
            if "agent" in meta:
                key = (int(meta["round"]), int(meta["agent"]))
                floats[key] += len(msg.data)
                wire[key] += len(data)
            else:
                down[int(meta["round"])] += len(data)
    return floats, wire, down
