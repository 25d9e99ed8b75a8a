"""Node and topic names the launcher, the nodes and the log tools agree on; no ROS import, as
the launcher and replay read them."""

GLOBAL_TOPIC = "/fednpg/global"
STATUS_TOPIC = "/fednpg/status"
REGISTER_TOPIC = "/fednpg/register"

RECORDER = "fednpg_recorder"
RECORDER_NODE = f"/{RECORDER}"  # fully qualified, as fednpg run and fednpg init --record start it
