"""A federation for machines with a full ROS 2 install (colcon build; ros2 launch).

    ros2 launch fednpg_server_node federation.launch.py agents:=4 env:=Swimmer-v4 iterations:=10

Writes the round-0 checkpoint (theta^0) into run_dir, then starts the server and one
agent per robot namespace (/robot_<i>). ``fednpg run`` does the same without launch.
"""
import secrets
from pathlib import Path

from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument, OpaqueFunction
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node

from fednpg_agent_node.config import task_defaults
from fednpg_agent_node.initial import write_initial_checkpoint
from fednpg_server_node import checkpoint
from fednpg_server_node.config import ServerConfig
from msgs_adapter.signing import SERVER, node_keys_dir, principal, provision_keys

ARGS = {"env": "Swimmer-v4", "agents": "4", "algo": "admm", "iterations": "10", "seed": "0",
        "run_dir": "runs/launch", "round_timeout_s": "300.0", "obs_norm": "true"}


def _nodes(context):
    a = {k: LaunchConfiguration(k).perform(context) for k in ARGS}
    n, seed, run_dir = int(a["agents"]), int(a["seed"]), Path(a["run_dir"]).resolve()
    task = task_defaults(a["env"])
    hidden = tuple(task["hidden"])
    ck = checkpoint.path_for(run_dir / "checkpoints", 0)
    obs_norm = a["obs_norm"].lower() in ("true", "1")
    keys = run_dir / "keys"  # the fleet's public keys; each node's private one alone in nodes/<name>/
    if not keys.exists():
        provision_keys(keys, list(range(n)))
    run_id = secrets.token_hex(8)  # under every signature: no message of an earlier launch is taken
    write_initial_checkpoint(ck, a["env"], hidden, seed, ServerConfig(algo=a["algo"], seed=seed, obs_norm=obs_norm),
                             list(range(n)),
                             {"algo": a["algo"], "env": a["env"], "seed": seed})
    server = Node(package="fednpg_server_node", executable="fednpg_server", output="screen", parameters=[{
        "run_dir": str(run_dir), "checkpoint": str(ck), "agents": list(range(n)), "algo": a["algo"],
        "iterations": int(a["iterations"]), "seed": seed, "round_timeout_s": float(a["round_timeout_s"]),
        "obs_norm": obs_norm, "rho": float(task["rho"]), "keys_dir": str(node_keys_dir(keys, SERVER)),
        "run_id": run_id}])
    agents = [Node(package="fednpg_agent_node", executable="fednpg_agent", namespace=f"robot_{i}",
                   name=f"fednpg_agent_{i}", output="screen",  # the name the node gives itself
                   parameters=[{"agent_id": i, "seed": seed, "env_id": a["env"], "algo": a["algo"],
                                "keys_dir": str(node_keys_dir(keys, principal(i))), "run_id": run_id}])
              for i in range(n)]
    return [server, *agents]


def generate_launch_description() -> LaunchDescription:
    return LaunchDescription([*(DeclareLaunchArgument(k, default_value=v) for k, v in ARGS.items()),
                              OpaqueFunction(function=_nodes)])
