"""The ROS graph of a running federation, as `ros2 node list` / `ros2 param` see it: node
names are unique, every node's parameters are described and refuse the changes the node
does not support."""
from __future__ import annotations

import pytest

from rosutil import Probe, fresh_domain, wait_for  # noqa: I001  (skips without rclpy)

from msgs_adapter.dds_env import apply_large_message_profile

apply_large_message_profile()

from rclpy.parameter import Parameter  # noqa: E402
from rclpy.parameter_client import AsyncParameterClient  # noqa: E402

from fednpg.config import from_dict  # noqa: E402
from fednpg.launch import Federation, LaunchOptions, node_params, prepare, ros_env  # noqa: E402

AGENT = "/fednpg_agent_1"


@pytest.fixture(scope="module")
def graph(tmp_path_factory):
    """A server and two agents in one namespace, alive (a long run) while the tests probe
    them; an rclpy node of the test's own on their domain."""
    domain, out = fresh_domain(), tmp_path_factory.mktemp("graph") / "run"
    cfg = from_dict({"env": "Swimmer-v4", "agents": 2, "iterations": 100000, "steps": 200, "hidden": [8, 8],
                     "keep_checkpoints": 2})
    prepare(cfg, out)
    server_p, agents_p = node_params(cfg, out, LaunchOptions())
    fed = Federation(out, ros_env(domain))
    probe = Probe(domain)
    try:
        fed.start_nodes(server_p, agents_p)
        yield probe.node, probe.executor
    finally:
        fed.stop()
        fed.clean_shm()
        probe.close()


def test_node_names_are_unique(graph):
    node, executor = graph
    ours = {"/fednpg_server", "/fednpg_agent_0", "/fednpg_agent_1"}

    def names():
        executor.spin_once(timeout_sec=0.1)
        return [f"{ns.rstrip('/')}/{n}" for n, ns in node.get_node_names_and_namespaces()]
    wait_for(lambda: ours <= set(names()), 60, f"nodes {sorted(ours)}", step=0)
    listed = names()
    assert sorted(listed) == sorted(set(listed)), listed


def call(executor, future, timeout: float = 20.0):
    executor.spin_until_future_complete(future, timeout_sec=timeout)
    assert future.done(), "no answer from the parameter service"
    return future.result()


def client(graph, name: str) -> AsyncParameterClient:
    node, _ = graph
    c = AsyncParameterClient(node, name)
    wait_for(lambda: c.services_are_ready(), 60, f"{name}'s parameter services")
    return c


@pytest.mark.parametrize("name", ["/fednpg_server", AGENT])
def test_every_parameter_is_described(graph, name):
    node, executor = graph
    c = client(graph, name)
    names = call(executor, c.list_parameters()).result.names
    described = call(executor, c.describe_parameters(names)).descriptors
    assert len(described) == len(names) > 10
    ours = [d for d in described if d.name != "use_sim_time"]
    assert all(d.description for d in ours), [d.name for d in ours if not d.description]
    by_name = {d.name: d for d in described}
    writable = {d.name for d in ours if not d.read_only}
    if name == AGENT:
        assert not writable
        gamma = by_name["gamma"].floating_point_range[0]
        assert (gamma.from_value, gamma.to_value) == (0.0, 1.0)
    else:
        assert writable == {"round_timeout_s", "start_timeout_s"}
        assert by_name["ls_steps"].integer_range[0].to_value == 64


def test_unsupported_changes_are_refused_with_a_reason(graph):
    _, executor = graph
    agent = client(graph, AGENT)
    [rho, sim_time] = call(executor, agent.set_parameters([Parameter("rho", value=1.0),
                                                           Parameter("use_sim_time", value=True)])).results
    assert not rho.successful and rho.reason == "Trying to set a read-only parameter: rho."
    assert not sim_time.successful
    assert sim_time.reason == (f"use_sim_time cannot change while {AGENT} runs (changeable: none); restart the node "
                               f"with the new value")
    assert call(executor, agent.get_parameters(["rho", "use_sim_time"])).values[1].bool_value is False


def test_the_deadline_can_change_at_run_time(graph):
    _, executor = graph
    server = client(graph, "/fednpg_server")
    [ok, bad, fixed] = call(executor, server.set_parameters([
        Parameter("round_timeout_s", value=42.0), Parameter("start_timeout_s", value=-1.0),
        Parameter("iterations", value=3)])).results
    assert ok.successful
    assert not bad.successful and bad.reason == "start_timeout_s must be a positive finite number, got -1.0"
    assert not fixed.successful and "read-only" in fixed.reason
    values = call(executor, server.get_parameters(["round_timeout_s", "start_timeout_s"])).values
    assert values[0].double_value == 42.0 and values[1].double_value > 0
