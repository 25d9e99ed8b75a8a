"""Transport benchmark: the real server node and N light "echo" agent processes over Fast DDS.

    python scripts/bench_transport.py --d 727074 --agents 8 --rounds 50      # Humanoid-sized
    python scripts/bench_transport.py --d 4868 --agents 8 --rounds 50        # Swimmer-sized
    python scripts/bench_transport.py --d 727074 --record                    # with the MCAP recorder

Echo agents answer each broadcast at once with a valid ADMM update of size d (2 rows),
so a round's wall time is transport + aggregation + scheduling only. Reported: lost
updates (every round must have all N participants), that overhead per round, and its share
of a real round, where the real round's compute is one measured local step of the task's
agent (``--env``) times N / cores (the agents share the machine's cores).
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests"))


def echo_agent(agent_id: int, d: int) -> None:
    """A stand-in agent: registers, answers every global broadcast with y_i, g_i of size d."""
    from msgs_adapter.dds_env import apply_large_message_profile
    apply_large_message_profile()
    import rclpy
    from std_msgs.msg import Float64MultiArray, String

    from msgs_adapter import qos
    from msgs_adapter.codec import from_msg, to_msg
    from msgs_adapter.envelope import make

    rclpy.init()
    node = rclpy.create_node(f"echo_{agent_id}")
    pub = node.create_publisher(Float64MultiArray, qos.update_topic(agent_id), qos.large_vectors())
    reg = node.create_publisher(String, qos.REGISTER_TOPIC, qos.registration())
    rng = np.random.default_rng(agent_id)
    rows = np.abs(rng.standard_normal((2, d))) * 1e-3  # y and g with g^T y > 0
    state = {"done": False}

    def on_global(msg):
        env = from_msg(msg)
        if env.extra.get("done") == "1":
            state["done"] = True
            return
        pub.publish(to_msg(make("update", "admm", env.round, rows, agent=agent_id, eps=0, steps=0)))

    node.create_subscription(Float64MultiArray, qos.GLOBAL_TOPIC, on_global, qos.large_vectors())
    reg.publish(String(data=json.dumps({"agent": agent_id, "d": d, "update_topic": pub.topic_name})))
    while rclpy.ok() and not state["done"]:
        rclpy.spin_once(node, timeout_sec=0.2)
    pub.wait_for_all_acked(rclpy.duration.Duration(seconds=10))
    node.destroy_node()
    rclpy.shutdown()


def compute_per_round(env_id: str, n: int, cores: int) -> float:
    """Seconds of agent compute in a real round: one local step x N / cores."""
    from fednpg.config import from_dict
    from fednpg.simulate import build
    from fednpg_agent_node.agent import limit_threads
    limit_threads(1)
    pool, server = build(from_dict({"env": env_id, "agents": 1, "iterations": 2}))
    agents = pool.agents
    server.offer(agents[0].handle(server.open_round()))  # warm-up round (allocations)
    server.close_phase()
    msg = server.open_round()
    t = time.perf_counter()
    agents[0].handle(msg)
    return (time.perf_counter() - t) * n / cores


def run(d: int, n: int, rounds: int, record: bool, out: Path) -> dict:
    from rosutil import fresh_domain, metrics_rows

    from fednpg.launch import Federation, ros_env, write_params
    from msgs_adapter.names import RECORDER_NODE
    from fednpg_server_node import checkpoint
    from fednpg_server_node.server import FedServer
    from fednpg_server_node.config import ServerConfig

    out.mkdir(parents=True, exist_ok=True)
    ck = checkpoint.path_for(out / "checkpoints", 0)
    checkpoint.save(ck, FedServer.fresh(ServerConfig(obs_norm=False), list(range(n)), np.zeros(d)).state, {"algo": "admm"})
    params = write_params(out / "server.yaml", {
        "run_dir": str(out), "checkpoint": str(ck), "agents": list(range(n)), "iterations": rounds,
        "round_timeout_s": 120.0, "keep_checkpoints": 1, "recorder_node": RECORDER_NODE if record else ""})
    fed = Federation(out, ros_env(fresh_domain()))
    try:
        if record:
            fed.start("recorder", "msgs_adapter.recorder", args=["--out", str(out / "traffic")])
        for i in range(n):
            fed.start(f"echo_{i}", __file__, args=["--echo-agent", str(i), "--d", str(d)])
        fed.start("server", "fednpg_server_node.node", params)
        code = fed.procs["server"].wait(timeout=60 + rounds * 60)
    finally:
        fed.stop()
        fed.clean_shm()
    rows = metrics_rows(out)
    per_round = np.diff([float(r["wall_time_s"]) for r in rows])  # round 1 also waits for discovery
    lost = sum(n - int(r["participants"]) for r in rows) + n * (rounds - len(rows))
    return {"d": d, "agents": n, "rounds": len(rows), "server_exit": code, "lost_updates": int(lost),
            "overhead_s_median": float(np.median(per_round)), "overhead_s_max": float(per_round.max()),
            "uplink_mb_per_round": n * 2 * d * 8 / 1e6}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--d", type=int, default=727074)
    p.add_argument("--agents", type=int, default=8)
    p.add_argument("--rounds", type=int, default=50)
    p.add_argument("--env", help="task whose real local step sets the compute time (default by d)")
    p.add_argument("--record", action="store_true", help="run the MCAP recorder beside the federation")
    p.add_argument("--echo-agent", type=int, help=argparse.SUPPRESS)
    p.add_argument("--json", help="append the result as a JSON line to this file")
    a = p.parse_args()
    if a.echo_agent is not None:
        return echo_agent(a.echo_agent, a.d)
    env_id = a.env or {4868: "Swimmer-v4", 18438: "Hopper-v4", 727074: "Humanoid-v4"}.get(a.d, "Swimmer-v4")
    with tempfile.TemporaryDirectory(prefix="fednpg-bench-") as tmp:
        res = run(a.d, a.agents, a.rounds, a.record, Path(tmp))
        if a.record and (Path(tmp) / "traffic").exists():
            res["mcap_mb"] = sum(p.stat().st_size for p in (Path(tmp) / "traffic").glob("*.mcap")) / 1e6
    compute = compute_per_round(env_id, a.agents, os.cpu_count() or 1)
    res.update(env=env_id, compute_s_per_round=compute, record=a.record,
               overhead_share=res["overhead_s_median"] / (res["overhead_s_median"] + compute))
    print(f"d={res['d']} N={res['agents']} rounds={res['rounds']} record={a.record}: lost updates {res['lost_updates']}, "
          f"transport+aggregation {res['overhead_s_median'] * 1000:.0f} ms/round (max {res['overhead_s_max'] * 1000:.0f}),"
          f" uplink {res['uplink_mb_per_round']:.1f} MB/round; a real {env_id} round computes {compute:.2f} s"
          f" -> overhead {100 * res['overhead_share']:.1f}% of the round")
    if a.json:
        with open(a.json, "a") as f:
            f.write(json.dumps(res) + "\n")


if __name__ == "__main__":
    main()
