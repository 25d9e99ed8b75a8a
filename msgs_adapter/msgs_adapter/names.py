"""Node names the launcher and the nodes agree on; no ROS import, as the launcher reads them."""

RECORDER = "fednpg_recorder"
RECORDER_NODE = f"/{RECORDER}"  # fully qualified, as fednpg run and fednpg init --record start it
