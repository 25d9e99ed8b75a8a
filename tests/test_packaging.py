"""colcon builds the three ament_python packages and puts the node executables where
``ros2 run`` looks for them (install/<pkg>/lib/<pkg>/); their package.xml files declare what
rosdep must install for a system Jazzy (Python 3.12), which pyproject allows."""
from __future__ import annotations

import ast
import os
import shutil
import subprocess
import sys
import tomllib
import xml.etree.ElementTree as ET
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


# rosdep key of each third-party import (ros/rosdistro rosdep/*.yaml; None: no key exists).
# A package the other two provide is its own key; the standard library needs none.
ROSDEP_KEYS = {"rclpy": "rclpy", "std_msgs": "std_msgs", "rcl_interfaces": "rcl_interfaces", "launch": "launch",
               "launch_ros": "launch_ros", "numpy": "python3-numpy", "yaml": "python3-yaml",
               "cryptography": "python3-cryptography", "mcap": "mcap-ros2-support",
               "zstandard": "mcap-ros2-support",  # mcap's own dependency
               "torch": "python3-pytorch-pip",
               "gymnasium": "python3-gymnasium-pip", "mujoco": "python3-mujoco-pip", "threadpoolctl": None,
               "rosbags": "python3-rosbags-pip", "diagnostic_msgs": "diagnostic_msgs", "foxglove": None,
               **{pkg: pkg for pkg in PACKAGES}}


def imported_modules(pkg_dir: Path) -> set[str]:
    """Top-level names every .py file of a package (launch files included) imports."""
    names: set[str] = set()
    for path in pkg_dir.rglob("*.py"):
        if path.name == "setup.py":
            continue
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.Import):
                names.update(a.name.split(".")[0] for a in node.names)
            elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
                names.add(node.module.split(".")[0])
    return names - set(sys.stdlib_module_names)


@pytest.mark.parametrize("pkg", list(PACKAGES))
def test_package_xml_declares_every_import(pkg):
    """`rosdep install --from-paths .` on a system Jazzy install must bring what the code imports."""
    declared = {e.text for e in ET.parse(ROOT / pkg / "package.xml").getroot().iter("exec_depend")}
    wanted = {ROSDEP_KEYS[m] for m in imported_modules(ROOT / pkg)} - {None, pkg}
    if pkg == "fednpg_server_node":
        wanted.discard("fednpg_agent_node")  # only its launch file, and that package depends on this one
    assert wanted <= declared, sorted(wanted - declared)
    assert declared <= set(ROSDEP_KEYS.values()), sorted(declared - set(ROSDEP_KEYS.values()))


def test_python_312_is_allowed_for_a_system_jazzy():
    project = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
    assert project["requires-python"] == ">=3.11"
    assert any(dep.startswith("ros-jazzy-rclpy") for dep in project["optional-dependencies"]["ros"])


def test_every_setting_has_a_parameter_description():
    """A setting without one stops its node at start (the descriptors are built from these)."""
    import dataclasses

    from fednpg_agent_node.config import AGENT_DOCS, AgentConfig
    from fednpg_server_node.config import SERVER_DOCS, ServerConfig
    for cls, docs in ((AgentConfig, AGENT_DOCS), (ServerConfig, SERVER_DOCS)):
        assert [f.name for f in dataclasses.fields(cls) if f.name not in docs] == [], cls.__name__
