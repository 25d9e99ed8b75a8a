"""A rogue agent publishing malformed, stale, foreign and duplicate updates over real DDS:
none is aggregated, each is logged and counted, nothing crashes."""
from __future__ import annotations

import json

import numpy as np

from rosutil import fresh_domain, metrics_rows, wait_for  # noqa: I001  (skips without rclpy)

from msgs_adapter.dds_env import apply_large_message_profile

apply_large_message_profile()

import rclpy  # noqa: E402
from std_msgs.msg import Float64MultiArray, MultiArrayDimension, String  # noqa: E402

from fednpg.config import from_dict  # noqa: E402
from fednpg.launch import Federation, LaunchOptions, node_params, prepare, ros_env, write_params  # noqa: E402
from fednpg_server_node import checkpoint  # noqa: E402
from msgs_adapter import qos  # noqa: E402
from msgs_adapter.codec import from_msg, to_msg  # noqa: E402
from msgs_adapter.envelope import make  # noqa: E402

ROGUE_TOPIC = "/rogue/fednpg/agent_1/update"


def bad_messages(rnd: int, d: int) -> dict[str, Float64MultiArray]:
    ok = np.full(d, 1e-3)
    short = to_msg(make("update", "admm", rnd, [ok, ok], agent=1))
    short.data = short.data[:-1]
    nan_msg = to_msg(make("update", "admm", rnd, [ok, ok], agent=1))
    nan_msg.data[5] = float("nan")
    one_dim = to_msg(make("update", "admm", rnd, [ok, ok], agent=1))
    one_dim.layout.dim = [one_dim.layout.dim[0]]
    old_version = to_msg(make("update", "admm", rnd, [ok, ok], agent=1))
    old_version.layout.dim[0] = MultiArrayDimension(
        label=old_version.layout.dim[0].label.replace("fednpg/1", "fednpg/0"), size=2, stride=2 * d)
    return {
        "wrong length": short,
        "NaN": nan_msg,
        "one dim": one_dim,
        "old version": old_version,
        "stale": to_msg(make("update", "admm", rnd - 1, [1e6 * ok, ok], agent=1)),
        "unknown agent": to_msg(make("update", "admm", rnd, [1e6 * ok, ok], agent=9)),
    }


def test_rogue_messages_are_rejected_counted_and_left_out(tmp_path):
    domain = fresh_domain()
    cfg = from_dict({"env": "Swimmer-v4", "agents": 2, "iterations": 1, "steps": 300, "seed": 1,
                     "keep_checkpoints": 0})
    out = tmp_path / "run"
    prepare(cfg, out)
    server_p, agents_p = node_params(cfg, out, LaunchOptions(round_timeout_s=60))
    (out / "params").mkdir()
    fed = Federation(out, ros_env(domain))
    ctx = rclpy.Context()
    rclpy.init(context=ctx, domain_id=domain)
    node = rclpy.create_node("rogue", context=ctx)
    executor = rclpy.executors.SingleThreadedExecutor(context=ctx)
    executor.add_node(node)
    seen: dict[str, object] = {}
    d = int(checkpoint.load(checkpoint.path_for(out / "checkpoints", 0))[0].theta.size)
    pub = node.create_publisher(Float64MultiArray, ROGUE_TOPIC, qos.large_vectors())
    reg = node.create_publisher(String, qos.REGISTER_TOPIC, qos.registration())
    statuses: list[dict] = []
    node.create_subscription(String, qos.STATUS_TOPIC, lambda m: statuses.append(json.loads(m.data)), qos.registration())
    node.create_subscription(Float64MultiArray, qos.update_topic(0, "/"),
                             lambda m: seen.setdefault("y0", from_msg(m).rows[0].copy()), qos.large_vectors())

    def on_global(m):
        env = from_msg(m)
        if env.round != 1 or "sent" in seen:
            return
        for msg in bad_messages(1, d).values():
            pub.publish(msg)
        mine = np.linspace(-1e-3, 1e-3, d)
        pub.publish(to_msg(make("update", "admm", 1, [mine, mine], agent=1, eps=0, steps=300)))
        pub.publish(to_msg(make("update", "admm", 1, [1e6 * mine, mine], agent=1, eps=0, steps=300)))  # duplicate
        seen["sent"], seen["mine"] = True, mine

    node.create_subscription(Float64MultiArray, qos.GLOBAL_TOPIC, on_global, qos.large_vectors())
    try:
        reg.publish(String(data=json.dumps({"agent": 1, "d": d, "update_topic": ROGUE_TOPIC})))
        reg.publish(String(data="{not json"))  # a malformed registration is rejected too
        reg.publish(String(data=json.dumps({"agent": 0, "d": d, "update_topic": "bad_topic!!"})))  # crashed the server
        fed.start("server", "fednpg_server_node.node", write_params(out / "params" / "server.yaml", server_p))
        fed.start("agent_0", "fednpg_agent_node.node", write_params(out / "params" / "agent_0.yaml", agents_p[0]))

        def finished():
            executor.spin_once(timeout_sec=0.1)
            return fed.procs["server"].poll() is not None
        wait_for(finished, 180, "the server to finish its round", step=0)
    finally:
        fed.stop()
        fed.clean_shm()
        node.destroy_node()
        rclpy.shutdown(context=ctx)
    assert fed.procs["server"].returncode == 0
    state = checkpoint.load(checkpoint.path_for(out / "checkpoints", 1))[0]
    assert np.array_equal(state.y, np.mean([seen["y0"], seen["mine"]], axis=0))
    assert dict(state.rejected) == {"malformed": 6, "stale": 1, "unknown agent": 1, "duplicate": 1}
    assert metrics_rows(out)[0]["rejected"] == "9" and metrics_rows(out)[0]["participants"] == "2"
    log = (out / "logs" / "server.log").read_text()
    rejected_lines = [line for line in log.splitlines() if "rejected:" in line]
    # a flood is one line per category per 5 s, and the round's end says how many went unlogged
    firsts = [line for line in rejected_lines if " more " not in line]
    assert len(firsts) == 4 and any("more 'malformed'" in line for line in rejected_lines), rejected_lines
    assert all(len(line) < 400 for line in rejected_lines) and "Traceback" not in log
    assert statuses and statuses[-1]["rejected"].get("malformed") == 6
