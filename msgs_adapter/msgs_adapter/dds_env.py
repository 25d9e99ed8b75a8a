"""Point Fast DDS at the packaged large-message profile (``fastdds_large.xml``).

Fast DDS reads its XML profile once per process, when the first participant is created
(inside ``rclpy.init()``), so ``apply_large_message_profile`` must run before that, or
its result be passed as ``env=`` to the processes a launcher starts.
"""
from __future__ import annotations

import os
from pathlib import Path

# Fast DDS 2.x (ROS 2 Jazzy) reads the first name, Fast DDS 3.x the second.
PROFILE_VARS = ("FASTRTPS_DEFAULT_PROFILES_FILE", "FASTDDS_DEFAULT_PROFILES_FILE")
PROFILE_NAME = "fastdds_large.xml"


def profile_path() -> str:
    """Filesystem path of the packaged Fast DDS profile (installed next to this module).

    Not ``importlib.resources.files(__package__)``: run from the repository root,
    ``msgs_adapter`` resolves to the outer ``msgs_adapter/`` directory as a namespace
    package while its submodules still load through the editable install, so the
    package's resources would be looked up in the wrong directory.
    """
    return str(Path(__file__).with_name(PROFILE_NAME))


def apply_large_message_profile(env: dict[str, str] | None = None) -> dict[str, str]:
    """Set the profile variables and RMW_IMPLEMENTATION where they are unset.

    ``env=None`` changes ``os.environ`` (for this process) and returns a copy of it;
    a dict is changed in place and returned. A profile the user already chose wins and
    is copied to the other variable, so it applies whatever the Fast DDS version.
    """
    target = os.environ if env is None else env
    chosen = next((target[v] for v in PROFILE_VARS if target.get(v)), profile_path())
    for var in PROFILE_VARS:
        if not target.get(var):
            target[var] = chosen
    if not target.get("RMW_IMPLEMENTATION"):
        target["RMW_IMPLEMENTATION"] = "rmw_fastrtps_cpp"
    return dict(target) if env is None else env
