"""QoS profiles and topic names shared by every fednpg-ros node, recorder and test.

Publisher and subscription of a topic must take the same profile function: a RELIABLE
subscription does not match a BEST_EFFORT publisher, nor TRANSIENT_LOCAL a VOLATILE one.

Topic names
    Fleet-wide topics are absolute (``GLOBAL_TOPIC``, ``STATUS_TOPIC``,
    ``REGISTER_TOPIC``): a fleet has one server, and an agent node living in a robot
    namespace such as ``/robot_3`` must still hear ``/fednpg/global``, not
    ``/robot_3/fednpg/global``. Per-agent topics are relative, so that agent publishes
    ``/robot_3/fednpg/agent_3/update``; the server takes that resolved name from the
    agent's registration (or builds it as ``update_topic(3, namespace="/robot_3")``).
    Either way the server identifies a sender by the label's ``agent=`` key, never by
    the topic. ROS remapping works on both kinds; separate fleets on one network take
    separate ROS_DOMAIN_IDs.
"""
from __future__ import annotations

from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

from .names import GLOBAL_TOPIC, REGISTER_TOPIC, STATUS_TOPIC  # noqa: F401  (the fleet-wide topics)


def large_vectors() -> QoSProfile:
    """For update / global / cgvec: multi-MB vectors that must all arrive.

    KEEP_ALL on both ends: with KEEP_LAST(10) most 6 MB messages from several
    publishers were lost here (a writer drops unacknowledged samples beyond its depth,
    a reader drops untaken ones). VOLATILE: a late joiner has no use for old rounds.
    Pair with the Fast DDS profile of ``dds_env`` for speed.
    """
    return QoSProfile(history=HistoryPolicy.KEEP_ALL, reliability=ReliabilityPolicy.RELIABLE,
                      durability=DurabilityPolicy.VOLATILE)


def registration(depth: int = 100) -> QoSProfile:
    """For register / status: small messages a late joiner must still see.

    TRANSIENT_LOCAL lets a server that starts after its agents read their registrations
    (and an agent joining late read the server's last status). The depth bounds the
    reader's queue, so it must cover every agent announcing at once.
    """
    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=depth,
                      reliability=ReliabilityPolicy.RELIABLE,
                      durability=DurabilityPolicy.TRANSIENT_LOCAL)


def metrics(depth: int = 50) -> QoSProfile:
    """For per-agent metrics: reliable while the reader keeps up, bounded when not."""
    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=depth,
                      reliability=ReliabilityPolicy.RELIABLE,
                      durability=DurabilityPolicy.VOLATILE)


def _agent_topic(agent_id: int, leaf: str, namespace: str | None) -> str:
    if isinstance(agent_id, bool) or not isinstance(agent_id, int) or agent_id < 0:
        raise ValueError(f"agent_id must be a non-negative integer, got {agent_id!r}")
    name = f"fednpg/agent_{agent_id}/{leaf}"
    if namespace is None:
        return name
    prefix = namespace.strip("/")
    return f"/{prefix}/{name}" if prefix else f"/{name}"


def update_topic(agent_id: int, namespace: str | None = None) -> str:
    """Agent ``agent_id``'s uplink. Relative by default (the agent's own side); with the
    agent's namespace (``"/"`` for the root) the absolute name, for the server."""
    return _agent_topic(agent_id, "update", namespace)


def metrics_topic(agent_id: int, namespace: str | None = None) -> str:
    """Agent ``agent_id``'s metrics topic; ``namespace`` as in ``update_topic``."""
    return _agent_topic(agent_id, "metrics", namespace)
