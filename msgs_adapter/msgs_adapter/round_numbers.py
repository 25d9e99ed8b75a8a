"""The per-round numbers every telemetry view shows, by their metrics.csv column names.

Pure Python, so the ROS telemetry (``telemetry``), the recorder and the simulator's live view
(no ROS) share one list.
"""
from __future__ import annotations

import math

ROUND_NUMBERS = ("round", "mean_return", "env_steps", "participants", "uplink_bytes_per_agent", "downlink_bytes",
                 "kl", "step_norm", "explained_variance", "rejected", "wall_time_s")
TELEMETRY_NS = "/fednpg/telemetry"


def number_topic(column: str) -> str:
    return f"{TELEMETRY_NS}/{column}"


def as_float(value: object) -> float:
    """A metrics.csv cell as a float; empty or unparsable is NaN."""
    try:
        return float(value)
    except (TypeError, ValueError):
        return math.nan
