"""The training, live, on a local Foxglove websocket (``fednpg simulate/run --live``).

Design choices a user may want to know:
- One foxglove-sdk server per run, in the process that closes rounds (the simulator, or the
  ROS server node), so both show the same numbers from the same RoundResult. No ROS import:
  the simulator has no graph.
- Bound to 127.0.0.1 by default: the view carries the fleet's telemetry and has no
  authentication. Reach it from elsewhere through an SSH tunnel, or pass another host.
- Two JSON channels, laid out for Foxglove's Plot and Table panels (docs/foxglove_layout.json):
  ``/fednpg/round``: the round's numbers (``mean_return``, ``kl``, ``uplink_bytes_per_agent``,
  ...), null where the round has none; ``/fednpg/agents``: per agent its uplink bytes this round
  and its state (``answered``, ``no answer``, ``not selected``).
- foxglove-sdk is imported only when a live view is asked for, so a run without one needs
  nothing more.
"""
from __future__ import annotations

import json
import math
import time
from typing import Any, Mapping

from msgs_adapter.checks import ConfigError
from msgs_adapter.round_numbers import ROUND_NUMBERS, as_float

from .server import RoundResult

DEFAULT_PORT = 8765


def _number(value: object) -> float | None:
    x = as_float(value)
    return x if math.isfinite(x) else None


def _schema(properties: dict[str, Any]) -> dict[str, Any]:
    return {"type": "object", "properties": properties}


ROUND_SCHEMA = _schema({k: {"type": ["number", "null"]} for k in ROUND_NUMBERS})
AGENTS_SCHEMA = _schema({"round": {"type": "integer"}, "agents": {"type": "array", "items": _schema({
    "agent": {"type": "integer"}, "uplink_bytes": {"type": "integer"}, "state": {"type": "string"}})}})


def check_port(port: int) -> None:
    if not 0 <= port <= 65535:
        raise ConfigError(f"live view port must be in 0..65535, got {port}")


class LiveView:
    """A Foxglove websocket server that shows each round as it closes."""

    def __init__(self, port: int = DEFAULT_PORT, host: str = "127.0.0.1", name: str = "fednpg"):
        try:
            import foxglove
        except ImportError:
            raise ConfigError("the live view needs foxglove-sdk: pip install foxglove-sdk") from None
        check_port(port)
        self._context = foxglove.Context()
        try:
            self._server = foxglove.start_server(name=name, host=host, port=port, context=self._context)
        except Exception as err:  # noqa: BLE001 - the SDK raises its own error for a taken port
            raise ConfigError(f"cannot serve the live view on {host}:{port}: {err}") from None

        def channel(topic: str, name: str, schema: dict) -> foxglove.Channel:
            return foxglove.Channel(topic, schema=foxglove.Schema(name=name, encoding="jsonschema",
                                                                  data=json.dumps(schema).encode()),
                                    message_encoding="json", context=self._context)

        self._round = channel("/fednpg/round", "fednpg.Round", ROUND_SCHEMA)
        self._agents = channel("/fednpg/agents", "fednpg.Agents", AGENTS_SCHEMA)
        self.host = host

    @property
    def port(self) -> int:
        return self._server.port

    @property
    def url(self) -> str:
        return f"ws://{self.host}:{self.port}"

    def show(self, row: Mapping[str, object], res: RoundResult, selected: list[int], agent_ids: list[int]) -> None:
        """One closed round: its metrics.csv row and who answered."""
        self._round.log(json.dumps({k: _number(row.get(k)) for k in ROUND_NUMBERS}).encode())
        answered = set(res.participants)
        self._agents.log(json.dumps({"round": int(res.round), "agents": [
            {"agent": a, "uplink_bytes": int(res.uplink_bytes.get(a, 0)),
             "state": "answered" if a in answered else "no answer" if a in selected else "not selected"}
            for a in agent_ids]}).encode())

    def close(self, linger_s: float = 0.5) -> None:
        """Stop serving, a moment after the last round so that it reaches the viewers."""
        time.sleep(linger_s)
        self._server.stop()


def live_view(port: int, host: str = "127.0.0.1") -> LiveView | None:
    """A live view on ``port``, or None for port 0 (no live view)."""
    return LiveView(port, host) if port else None
