"""``fednpg init``: a fleet's run directory whose params files start the nodes by hand, as on
robots, and whose config.yaml lets ``fednpg plot`` read the result."""
from __future__ import annotations

import subprocess
import sys

import pytest

from rosutil import fresh_domain, metrics_rows  # noqa: I001  (skips without rclpy)

from fednpg import cli
from fednpg.launch import ros_env

pytestmark = pytest.mark.ros


def test_nodes_started_from_init_params_train_and_plot(tmp_path, capsys):
    out = tmp_path / "fleet"
    argv = ["init", "--env", "Swimmer-v4", "--agents", "2", "--iterations", "2", "--steps", "256",
            "--hidden", "8,8", "--out", str(out)]
    assert cli.main(argv) == 0
    said = capsys.readouterr().out
    assert f"--params-file {out / 'params' / 'server.yaml'}" in said
    assert {p.name for p in (out / "params").iterdir()} == {"server.yaml", "agent_0.yaml", "agent_1.yaml"}
    env = ros_env(fresh_domain())
    nodes = [subprocess.Popen([sys.executable, "-m", module, "--ros-args", "--params-file", str(out / "params" / f),
                               *ns], env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
             for module, f, ns in (("fednpg_server_node.node", "server.yaml", []),
                                   ("fednpg_agent_node.node", "agent_0.yaml", ["-r", "__ns:=/robot_0"]),
                                   ("fednpg_agent_node.node", "agent_1.yaml", ["-r", "__ns:=/robot_1"]))]
    try:
        assert nodes[0].wait(timeout=120) == 0, nodes[0].stderr.read()[-2000:]
        assert all(n.wait(timeout=30) == 0 for n in nodes[1:])
    finally:
        for n in nodes:
            n.kill()
            n.wait()
    assert [r["round"] for r in metrics_rows(out)] == ["1", "2"]
    assert cli.main(["plot", str(out)]) == 0 and list((out / "plots").glob("*.png"))
    assert cli.main(argv) == 2
    assert "is a run directory already" in capsys.readouterr().err
