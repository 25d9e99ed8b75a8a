"""Config validation shared by every package: one-line errors, never deep tracebacks."""
from __future__ import annotations

import math
from typing import Any, NamedTuple


class ConfigError(ValueError):
    """A bad setting; ``str(err)`` names the setting and what it must be."""


class ParamDoc(NamedTuple):
    """What a setting means, for its ROS parameter descriptor (``msgs_adapter.params``), and
    the closed range it must lie in where it has one: tools show and enforce it."""
    text: str
    lo: float | None = None
    hi: float | None = None


def positive(name: str, value: Any, integer: bool = False) -> None:
    kind = int if integer else (int, float)
    if isinstance(value, bool) or not isinstance(value, kind) or not math.isfinite(value) or value <= 0:
        what = "a positive integer" if integer else "a positive finite number"
        raise ConfigError(f"{name} must be {what}, got {value!r}")


def in_range(name: str, value: Any, lo: float, hi: float, lo_open: bool = False, hi_open: bool = False) -> None:
    ok = isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)
    ok = ok and (value > lo if lo_open else value >= lo) and (value < hi if hi_open else value <= hi)
    if not ok:
        raise ConfigError(f"{name} must be in {'(' if lo_open else '['}{lo}, {hi}{')' if hi_open else ']'}, "
                          f"got {value!r}")


def one_of(name: str, value: Any, choices: tuple[str, ...]) -> None:
    if value not in choices:
        raise ConfigError(f"{name} must be one of {', '.join(choices)}, got {value!r}")
