"""Declared ROS parameters with descriptors, and run-time changes refused unless supported.

A node reads almost every setting once, at start. So each parameter is declared with a
descriptor (what it means, its range, ``read_only``), and ``ros2 param set`` on it fails
with a reason instead of succeeding while changing nothing. rclpy refuses a read-only
parameter itself; the on-set callback refuses the others (``use_sim_time``, which rclpy
declares) unless the node names them ``live``: settings it reads at every use, each with
the check a new value must pass.
"""
from __future__ import annotations

from typing import Any, Callable

from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor, SetParametersResult
from rclpy.exceptions import InvalidParameterValueException, ParameterUninitializedException
from rclpy.node import Node
from rclpy.parameter import Parameter

from .checks import ConfigError, ParamDoc

Spec = tuple[Any, ParamDoc]  # default (or a Parameter.Type: no default), and its doc
Live = dict[str, Callable[[Any], None]]  # parameter -> check raising ConfigError


def descriptor(default: Any, doc: ParamDoc, read_only: bool = True) -> ParameterDescriptor:
    d = ParameterDescriptor(description=doc.text, read_only=read_only)
    if doc.lo is not None and isinstance(default, int) and not isinstance(default, bool):
        d.integer_range = [IntegerRange(from_value=int(doc.lo), to_value=int(doc.hi), step=1)]
    elif doc.lo is not None:
        d.floating_point_range = [FloatingPointRange(from_value=float(doc.lo), to_value=float(doc.hi))]
    return d


def declare(node: Node, specs: dict[str, Spec], live: Live | None = None) -> dict[str, Any]:
    """Declare every parameter of ``specs``; its values (None where unset and without default).
    A value out of its range is a one-line ConfigError."""
    values = {}
    for name, (default, doc) in specs.items():
        try:
            node.declare_parameter(name, default, descriptor(default, doc, read_only=name not in (live or {})))
        except InvalidParameterValueException as err:  # "... Reason: Parameter x out of range ...: x"
            raise ConfigError(str(err).partition("Reason: ")[2].removesuffix(f": {name}")) from None
        try:
            values[name] = node.get_parameter(name).value
        except ParameterUninitializedException:
            values[name] = None
    return values


def refuse_changes(node: Node, live: Live | None = None) -> None:
    """After the last ``declare``: check the live settings' start values, and from now on
    refuse a set_parameters on anything else with a reason. Simulated time is refused at
    start too: the nodes' timers and deadlines must run on the wall clock."""
    live = live or {}
    if node.get_parameter("use_sim_time").value:
        raise ConfigError("use_sim_time is not supported: fednpg nodes keep their deadlines on the wall clock")
    for name, check in live.items():
        check(node.get_parameter(name).value)

    def on_set(params: list[Parameter]) -> SetParametersResult:
        fixed = [p.name for p in params if p.name not in live]
        if fixed:
            changeable = ", ".join(live) or "none"
            return SetParametersResult(successful=False, reason=(
                f"{', '.join(fixed)} cannot change while {node.get_fully_qualified_name()} runs (changeable: "
                f"{changeable}); restart the node with the new value"))
        try:
            for p in params:
                live[p.name](p.value)
        except ConfigError as err:
            return SetParametersResult(successful=False, reason=str(err))
        return SetParametersResult(successful=True)

    node.add_on_set_parameters_callback(on_set)


def peek(node_name: str, name: str, default: Any) -> Any:
    """The value parameter ``name`` has for a node called ``node_name``, read before that
    node exists, for a node whose own name depends on it (a name cannot change later).
    A throwaway node, without parameter services or rosout, reads the overrides."""
    probe = Node(node_name, start_parameter_services=False, enable_rosout=False)
    try:
        return probe.declare_parameter(name, default).value
    finally:
        probe.destroy_node()
