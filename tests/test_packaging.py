"""colcon builds the three ament_python packages and puts the node executables where
``ros2 run`` looks for them (install/<pkg>/lib/<pkg>/)."""
from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
# the venv's colcon, even when the venv is not activated (CI calls .venv/bin/python)
COLCON = shutil.which("colcon", path=os.path.dirname(sys.executable)) or shutil.which("colcon")
PACKAGES = {"fednpg_agent_node": ["fednpg_agent", "fednpg_init"], "fednpg_server_node": ["fednpg_server"],
            "msgs_adapter": ["fednpg_recorder"]}


@pytest.mark.skipif(COLCON is None, reason="colcon not installed (pip install colcon-common-extensions)")
def test_colcon_build_installs_node_executables(tmp_path):
    for pkg in PACKAGES:
        shutil.copytree(ROOT / pkg, tmp_path / "src" / pkg, ignore=shutil.ignore_patterns("__pycache__"))
    res = subprocess.run([COLCON, "build", "--base-paths", "src"], cwd=tmp_path, capture_output=True, text=True,
                         timeout=300)
    assert res.returncode == 0, res.stdout + res.stderr
    assert "3 packages finished" in res.stdout
    for pkg, exes in PACKAGES.items():
        for exe in exes:
            path = tmp_path / "install" / pkg / "lib" / pkg / exe
            assert path.is_file() and os.access(path, os.X_OK), path
    assert (tmp_path / "install/fednpg_server_node/share/fednpg_server_node/launch/federation.launch.py").is_file()
    assert (tmp_path / "install/fednpg_agent_node/share/fednpg_agent_node/package.xml").is_file()
    # the installed entry point is wired to the node: a bad parameter gives its one-line error.
    # PYTHONPATH is what `source install/setup.bash` would add.
    exe = tmp_path / "install/fednpg_agent_node/lib/fednpg_agent_node/fednpg_agent"
    site = [str(p) for p in (tmp_path / "install").glob("*/lib/python3*/site-packages")]
    env = {**os.environ, "ROS_DOMAIN_ID": "231", "ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST",
           "PYTHONPATH": os.pathsep.join(site + [os.environ.get("PYTHONPATH", "")])}
    run = subprocess.run([str(exe), "--ros-args", "-p", "steps:=0"], capture_output=True, text=True, env=env, timeout=60)
    assert run.returncode == 2 and "steps must be a positive integer" in run.stderr
