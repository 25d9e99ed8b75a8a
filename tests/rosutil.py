"""Helpers for tests with real ROS 2 processes: private domains, polling, leftovers."""
from __future__ import annotations

import csv
import os
import random
import subprocess
import time
from pathlib import Path

import numpy as np
import pytest

from fednpg.launch import DEFAULT_DOMAINS
from fednpg_server_node import checkpoint

rclpy = pytest.importorskip("rclpy", reason="needs ROS 2 (pip install 'ros-jazzy-rclpy[fastrtps]')")

_used: set[int] = set()


def fresh_domain() -> int:
    """A ROS_DOMAIN_ID no other test of this session has taken, above those a launch without
    --domain-id draws from (so a user's federation on this machine never joins a test's)."""
    while True:
        d = random.randint(DEFAULT_DOMAINS[1] + 1, 230)
        if d not in _used:
            _used.add(d)
            return d


class Probe:
    """An rclpy node of the test's own on ``domain`` (in a context of its own), and an
    executor to spin it; ``close()`` when done."""

    def __init__(self, domain: int, name: str = "probe"):
        self.ctx = rclpy.Context()
        rclpy.init(context=self.ctx, domain_id=domain)
        self.node = rclpy.create_node(name, context=self.ctx)
        self.executor = rclpy.executors.SingleThreadedExecutor(context=self.ctx)
        self.executor.add_node(self.node)

    def close(self) -> None:
        self.node.destroy_node()
        rclpy.shutdown(context=self.ctx)


def wait_for(pred, timeout: float, what: str, step: float = 0.1):
    """Poll ``pred`` until truthy (returned) or fail after ``timeout`` seconds."""
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        value = pred()
        if value:
            return value
        time.sleep(step)
    raise AssertionError(f"timed out after {timeout:.0f} s waiting for {what}")


def metrics_rows(run: Path) -> list[dict]:
    path = run / "metrics.csv"
    if not path.exists():
        return []
    with open(path) as f:
        return [r for r in csv.DictReader(f) if r.get("skipped") is not None]


def assert_same_run(ros: Path, sim: Path, rounds: int, ignore: tuple[str, ...] = ("wall_time_s",)) -> None:
    """The ROS run is the simulator's, bit for bit: the server checkpoint after every round
    (theta, y, merged observation moments) and every metrics row, the ``ignore``d columns aside
    (wall time; the ``rejected`` count of a run under attack)."""
    for k in range(1, rounds + 1):
        r, s = (checkpoint.load(checkpoint.path_for(run / "checkpoints", k))[0] for run in (ros, sim))
        assert np.array_equal(r.theta, s.theta) and np.array_equal(r.y, s.y), f"round {k}: theta or y differ"
        assert (r.obs is None) == (s.obs is None) and (r.obs is None or np.array_equal(
            r.obs.vector(), s.obs.vector())), f"round {k}: the merged observation moments differ"
    strip = lambda rows: [{k: v for k, v in row.items() if k not in ignore} for row in rows]  # noqa: E731
    assert strip(metrics_rows(ros)) == strip(metrics_rows(sim))


def our_processes(run: Path) -> list[str]:
    """Command lines of live processes started for this run directory."""
    # -ww: full command lines; ps otherwise cuts them at $COLUMNS, which pytest sets
    out = subprocess.run(["ps", "-ww", "-eo", "pid,args"], capture_output=True, text=True).stdout
    return [line for line in out.splitlines() if str(run) in line and "ps -ww" not in line]


os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")


def waiting_fleet(out: Path, domain: int, server_timeout_s: float):
    """A server whose quorum never comes (agent 1 of 2 is never started) and agent 0 with this
    ``server_timeout_s``, on Swimmer; the Federation, already started."""
    from fednpg.config import from_dict
    from fednpg.launch import Federation, LaunchOptions, node_params, prepare, ros_env, write_params

    cfg = from_dict({"env": "Swimmer-v4", "agents": 2, "iterations": 1, "steps": 300})
    prepare(cfg, out)
    server_p, (agent_p, _) = node_params(cfg, out, LaunchOptions())
    (out / "params").mkdir(exist_ok=True)
    fed = Federation(out, ros_env(domain))
    fed.start("server", "fednpg_server_node.node", write_params(out / "params" / "server.yaml", server_p))
    fed.start("agent_0", "fednpg_agent_node.node", write_params(out / "params" / "agent_0.yaml",
                                                               {**agent_p, "server_timeout_s": server_timeout_s}))
    return fed


def waiting_stamps(info: dict | None, agent: int) -> int | None:
    """The server clock (at=) of a parsed waiting status naming ``agent``, whichever process of
    it, else None; any signature."""
    from msgs_adapter.registration import ACK, stamp
    from msgs_adapter.status import WAITING

    labels = (info or {}).get(WAITING)
    if isinstance(labels, dict) and any(r.startswith(f"{agent}:") for r in str(labels.get(ACK, "")).split(",")):
        return stamp(labels)
    return None
