"""Log lines of one category at most once per interval, never losing the count.

rclpy's throttle is per call site and drops what it holds back; a flood of rejected or
forged messages must still say how many there were. Used by the server core (rejections)
and by the agent node (ignored broadcasts).
"""
from __future__ import annotations

import math
import time
from typing import Callable


class RateLimitedLog:
    def __init__(self, log: Callable[[str], None], interval_s: float = 5.0):
        self.log, self.interval = log, interval_s
        self._last: dict[str, tuple[float, int]] = {}  # category -> (last line's time, lines held since)

    def say(self, category: str, message: str) -> None:
        now = time.monotonic()
        last, held = self._last.get(category, (-math.inf, 0))
        if now - last < self.interval:
            self._last[category] = (last, held + 1)
            return
        more = f" (and {held} more '{category}' since the last such line)" if held else ""
        self.log(message + more)
        self._last[category] = (now, 0)

    def flush(self, prefix: str = "") -> None:
        """Say how many lines each category held back since its last line."""
        for category, (last, held) in self._last.items():
            if held:
                self.log(f"{prefix}{held} more '{category}' in the last {time.monotonic() - last:.0f} s "
                         f"(counted; one line per {self.interval:g} s)")
                self._last[category] = (last, 0)
