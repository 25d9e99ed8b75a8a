"""FedNPG-ADMM's server: y = mean of the latest y_i of every agent heard from (Algorithm 1, line 12)."""
from __future__ import annotations

import numpy as np

from msgs_adapter.envelope import Envelope

from ..aggregation import admm_direction
from .base import Direction, ServerStrategy


class AdmmServer(ServerStrategy):
    uplink_kind = "update"

    def first(self, state, received: dict[int, Envelope]) -> Direction:
        ids = sorted(received)  # arrival order must not matter
        state.y_agents.update((a, received[a].rows[0]) for a in ids)
        y = admm_direction([state.y_agents[a] for a in sorted(state.y_agents)])
        return Direction(y, np.sum([received[a].rows[1] for a in ids], axis=0), len(ids))
