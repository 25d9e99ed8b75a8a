"""Typed telemetry that ROS tools read: ``/diagnostics`` and one ``std_msgs/Float64`` per number.

Design choices a user may want to know:
- Every node reports its health once a second on ``/diagnostics`` as a
  ``diagnostic_msgs/DiagnosticArray`` with one ``DiagnosticStatus`` named after the node
  (``/fednpg_server``, ``/robot_3/fednpg_agent_3``), as ``diagnostic_aggregator`` and
  rqt_robot_monitor expect. Its values are strings, as the message defines them.
- Strings do not plot, so the server also publishes each round's numbers as
  ``std_msgs/Float64`` on ``/fednpg/telemetry/<column>`` (the metrics.csv column): Foxglove's
  Plot panel and ``ros2 topic echo`` take ``/fednpg/telemetry/mean_return.data`` directly. A
  number missing from a round (no episode ended, no step measured) is NaN.
- Both are small, RELIABLE and VOLATILE, and the recorder subscribes to them before their
  publishers exist, so a recording holds every round's numbers and Foxglove shows the
  training curves from the bag.
"""
from __future__ import annotations

from typing import Mapping

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rclpy.node import Node
from std_msgs.msg import Float64

from msgs_adapter import qos
from msgs_adapter.round_numbers import ROUND_NUMBERS, as_float, number_topic

__all__ = ["DIAGNOSTICS_TOPIC", "OK", "ROUND_NUMBERS", "WARN", "Telemetry", "diagnostic_array"]
DIAGNOSTICS_TOPIC = "/diagnostics"
OK, WARN = DiagnosticStatus.OK, DiagnosticStatus.WARN
HEALTH_PERIOD_S = 1.0


class Telemetry:
    """A node's telemetry publishers. ``health`` is called once a second and returns
    (level, one-line message, values) for the node's ``/diagnostics`` status."""

    def __init__(self, node: Node, health, numbers: tuple[str, ...] = (), hardware_id: str = ""):
        self.node, self.health, self.hardware_id = node, health, hardware_id
        self.diagnostics = node.create_publisher(DiagnosticArray, DIAGNOSTICS_TOPIC, qos.metrics())
        self.numbers = {c: node.create_publisher(Float64, number_topic(c), qos.metrics()) for c in numbers}
        node.create_timer(HEALTH_PERIOD_S, self.report)

    def report(self) -> None:
        level, message, values = self.health()
        self.diagnostics.publish(diagnostic_array(self.node, level, message, values, self.hardware_id))

    def publish_row(self, row: Mapping[str, object]) -> None:
        """One round's numbers, then the node's health at once (not at the next second)."""
        for column, pub in self.numbers.items():
            pub.publish(Float64(data=as_float(row.get(column))))
        self.report()


def diagnostic_array(node: Node, level: bytes, message: str, values: Mapping[str, object],
                     hardware_id: str = "") -> DiagnosticArray:
    msg = DiagnosticArray()
    msg.header.stamp = node.get_clock().now().to_msg()
    msg.status = [DiagnosticStatus(level=level, name=node.get_fully_qualified_name(), message=message,
                                   hardware_id=hardware_id,
                                   values=[KeyValue(key=k, value=str(v)) for k, v in values.items()])]
    return msg
