"""QoS profiles, topic names, the Fast DDS large-message profile and one real pub/sub."""
from __future__ import annotations

import json
import os
import subprocess
import sys
import xml.etree.ElementTree as ET
from pathlib import Path

import pytest

from rosutil import fresh_domain  # noqa: I001  (the session's registry: no other test takes this id)

DOMAIN_ID = fresh_domain()
os.environ["ROS_DOMAIN_ID"] = str(DOMAIN_ID)
os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"

from rclpy.qos import DurabilityPolicy, HistoryPolicy, ReliabilityPolicy  # noqa: E402
from rclpy.validate_full_topic_name import validate_full_topic_name  # noqa: E402
from rclpy.validate_topic_name import validate_topic_name  # noqa: E402

from msgs_adapter import qos  # noqa: E402
from msgs_adapter.dds_env import (  # noqa: E402
    PROFILE_VARS, apply_large_message_profile, profile_path)

pytestmark = pytest.mark.ros

NS = {"f": "http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles"}
MSG_BYTES = 727_074 * 2 * 8  # the largest O(d) message: Humanoid 512x512x512, two rows


# --- QoS -------------------------------------------------------------------------------

def test_large_vectors_is_reliable_keep_all_volatile():
    p = qos.large_vectors()
    assert p.reliability == ReliabilityPolicy.RELIABLE
    assert p.history == HistoryPolicy.KEEP_ALL
    assert p.durability == DurabilityPolicy.VOLATILE


def test_registration_is_latched_and_deep():
    p = qos.registration()
    assert p.reliability == ReliabilityPolicy.RELIABLE
    assert p.durability == DurabilityPolicy.TRANSIENT_LOCAL
    assert p.history == HistoryPolicy.KEEP_LAST and p.depth == 100


def test_metrics_is_reliable_keep_last_50():
    p = qos.metrics()
    assert p.reliability == ReliabilityPolicy.RELIABLE
    assert p.history == HistoryPolicy.KEEP_LAST and p.depth == 50
    assert p.durability == DurabilityPolicy.VOLATILE


# --- topic names -----------------------------------------------------------------------

def test_fleet_topics_are_absolute_and_valid():
    for name in (qos.GLOBAL_TOPIC, qos.STATUS_TOPIC, qos.REGISTER_TOPIC):
        assert name.startswith("/fednpg/")
        validate_full_topic_name(name)


def test_agent_topics_relative_on_agent_side_absolute_with_namespace():
    assert qos.update_topic(3) == "fednpg/agent_3/update"
    assert qos.metrics_topic(3) == "fednpg/agent_3/metrics"
    validate_topic_name(qos.update_topic(3))
    assert qos.update_topic(3, namespace="/robot_3") == "/robot_3/fednpg/agent_3/update"
    assert qos.update_topic(3, namespace="robot_3/") == "/robot_3/fednpg/agent_3/update"
    assert qos.metrics_topic(0, namespace="/") == "/fednpg/agent_0/metrics"
    validate_full_topic_name(qos.update_topic(12, namespace="/fleet/robot_12"))


@pytest.mark.parametrize("bad", [-1, 1.5, "3", True, None])
def test_agent_topic_rejects_bad_ids(bad):
    with pytest.raises(ValueError, match="agent_id"):
        qos.update_topic(bad)


# --- the Fast DDS profile --------------------------------------------------------------

def _profiles() -> ET.Element:
    root = ET.parse(profile_path()).getroot()
    assert root.tag == f"{{{NS['f']}}}dds"
    profiles = root.find("f:profiles", NS)
    assert profiles is not None
    return profiles


def test_xml_defines_large_shm_and_udp_transports():
    found = _profiles().iterfind("f:transport_descriptors/f:transport_descriptor", NS)
    descriptors = {d.findtext("f:transport_id", namespaces=NS): d for d in found}
    kinds = {tid: d.findtext("f:type", namespaces=NS) for tid, d in descriptors.items()}
    assert sorted(kinds.values()) == ["SHM", "UDPv4"]
    shm = next(d for d in descriptors.values() if d.findtext("f:type", namespaces=NS) == "SHM")
    # several 11.6 MB messages in flight from one process, not the 512 KB default
    assert int(shm.findtext("f:segment_size", namespaces=NS)) >= 4 * MSG_BYTES
    assert int(shm.findtext("f:port_queue_capacity", namespaces=NS)) > 512

    participant = _profiles().find("f:participant", NS)
    assert participant.get("is_default_profile") == "true"
    rtps = participant.find("f:rtps", NS)
    assert rtps.findtext("f:useBuiltinTransports", namespaces=NS) == "false"
    used = [t.text for t in rtps.iterfind("f:userTransports/f:transport_id", NS)]
    assert sorted(used) == sorted(descriptors)


@pytest.mark.parametrize("kind", ["data_writer", "data_reader"])
def test_xml_default_endpoints_are_reliable_keep_all(kind):
    endpoint = _profiles().find(f"f:{kind}", NS)
    assert endpoint.get("is_default_profile") == "true"
    assert endpoint.findtext("f:topic/f:historyQos/f:kind", namespaces=NS) == "KEEP_ALL"
    assert endpoint.findtext("f:qos/f:reliability/f:kind", namespaces=NS) == "RELIABLE"
    if kind == "data_writer":  # what rmw_fastrtps (Jazzy) uses anyway, see the XML comment
        assert endpoint.findtext("f:qos/f:publishMode/f:kind", namespaces=NS) == "SYNCHRONOUS"


# --- dds_env ---------------------------------------------------------------------------

def test_apply_profile_fills_unset_variables():
    env = apply_large_message_profile({"FASTDDS_DEFAULT_PROFILES_FILE": ""})
    assert Path(env["FASTRTPS_DEFAULT_PROFILES_FILE"]).is_file()
    assert env["FASTRTPS_DEFAULT_PROFILES_FILE"] == profile_path()
    assert env["FASTDDS_DEFAULT_PROFILES_FILE"] == profile_path()
    assert env["RMW_IMPLEMENTATION"] == "rmw_fastrtps_cpp"


def test_apply_profile_keeps_the_users_choice():
    env = {"FASTDDS_DEFAULT_PROFILES_FILE": "/etc/mine.xml",
           "RMW_IMPLEMENTATION": "rmw_cyclonedds_cpp"}
    out = apply_large_message_profile(env)
    assert out is env
    assert env["FASTDDS_DEFAULT_PROFILES_FILE"] == "/etc/mine.xml"
    assert env["FASTRTPS_DEFAULT_PROFILES_FILE"] == "/etc/mine.xml"  # copied for Fast DDS 2.x
    assert env["RMW_IMPLEMENTATION"] == "rmw_cyclonedds_cpp"


def test_apply_profile_without_argument_sets_os_environ(monkeypatch):
    for var in (*PROFILE_VARS, "RMW_IMPLEMENTATION"):
        monkeypatch.delenv(var, raising=False)
    out = apply_large_message_profile()
    assert os.environ["FASTRTPS_DEFAULT_PROFILES_FILE"] == profile_path()
    assert out["RMW_IMPLEMENTATION"] == os.environ["RMW_IMPLEMENTATION"] == "rmw_fastrtps_cpp"
    assert out is not os.environ


# --- one real publisher -> subscriber exchange over DDS ---------------------------------

# Publisher and subscriber run as two processes (as agents and server do), so samples go
# through the shared-memory transport rather than Fast DDS's intra-process shortcut. Each
# side also reports the sizes of the SHM segments it owns, which show the XML was loaded
# (with ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST rmw_fastrtps adds a 512 KB one of its own).
CHILD = r"""
import json, os, sys, time
import numpy as np
import rclpy
from rclpy.duration import Duration
from rclpy.executors import SingleThreadedExecutor
from std_msgs.msg import Float64MultiArray
from msgs_adapter import codec, qos
from msgs_adapter.envelope import EnvelopeError, make

ROLE, TOPIC, N, D = sys.argv[1], "/fednpg_test/large", 5, 200_000

def rows(r):
    return np.random.default_rng(r).standard_normal((2, D))

def own_shm_segments():
    # Fast DDS keeps "<segment>_el" open in the process that owns the segment
    own = []
    for fd in os.listdir("/proc/self/fd"):
        try:
            path = os.readlink(f"/proc/self/fd/{fd}")
        except OSError:
            continue
        if path.startswith("/dev/shm/fastrtps_") and path.endswith("_el") and "port" not in path:
            own.append(os.stat(path[:-3]).st_size)
    return sorted(own)

ctx = rclpy.Context()
rclpy.init(context=ctx)
node = rclpy.create_node(f"fednpg_qos_{ROLE}", context=ctx)
report = {"rmw": rclpy.get_rmw_implementation_identifier()}
deadline = time.monotonic() + 20.0
if ROLE == "pub":
    pub = node.create_publisher(Float64MultiArray, TOPIC, qos.large_vectors())
    while pub.get_subscription_count() < 1 and time.monotonic() < deadline:
        time.sleep(0.02)
    report["matched"] = pub.get_subscription_count()
    for r in range(N):
        pub.publish(codec.to_msg(make("update", "admm", r, rows(r), agent=1)))
    report["acked"] = pub.wait_for_all_acked(Duration(seconds=20))
else:
    got, errors = {}, []
    def on_msg(msg):
        try:
            env = codec.from_msg(msg)
        except EnvelopeError as err:
            errors.append(str(err))
            return
        got[env.round] = bool(np.array_equal(env.rows, rows(env.round)))
    node.create_subscription(Float64MultiArray, TOPIC, on_msg, qos.large_vectors())
    executor = SingleThreadedExecutor(context=ctx)
    executor.add_node(node)
    while len(got) < N and time.monotonic() < deadline:
        executor.spin_once(timeout_sec=0.1)
    report["intact"] = {str(k): v for k, v in sorted(got.items())}
    report["errors"] = errors
report["own_shm_segments"] = own_shm_segments()
node.destroy_node()
rclpy.shutdown(context=ctx)
print(json.dumps(report), flush=True)
"""


def test_large_messages_cross_processes_with_the_profile():
    env = {k: v for k, v in os.environ.items() if k not in (*PROFILE_VARS, "RMW_IMPLEMENTATION")}
    env.update(ROS_DOMAIN_ID=str(DOMAIN_ID), ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST")
    env = apply_large_message_profile(env)
    sub = subprocess.Popen([sys.executable, "-c", CHILD, "sub"], env=env, text=True,
                           stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    try:
        pub = subprocess.run([sys.executable, "-c", CHILD, "pub"], env=env, text=True,
                             capture_output=True, timeout=60)
        sub_out, sub_err = sub.communicate(timeout=60)
    finally:
        if sub.poll() is None:
            sub.kill()
            sub.communicate()
    assert pub.returncode == 0, pub.stderr
    assert sub.returncode == 0, sub_err
    pub_report = json.loads(pub.stdout.strip().splitlines()[-1])
    sub_report = json.loads(sub_out.strip().splitlines()[-1])

    assert pub_report["rmw"] == sub_report["rmw"] == "rmw_fastrtps_cpp"
    assert pub_report["matched"] == 1 and pub_report["acked"] is True
    assert sub_report["errors"] == []
    assert sub_report["intact"] == {str(r): True for r in range(5)}
    # the packaged profile, not Fast DDS's 512 KB default, configured both processes
    for report in (pub_report, sub_report):
        assert max(report["own_shm_segments"]) >= 64 * 2**20
