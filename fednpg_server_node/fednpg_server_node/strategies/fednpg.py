"""Standard FedNPG's server: solve mean(H_i) y = mean(g_i) from the explicit H_i."""
from __future__ import annotations

import numpy as np

from msgs_adapter.envelope import Envelope

from ..aggregation import dense_direction
from .base import Direction, ServerStrategy


class DenseServer(ServerStrategy):
    uplink_kind = "hessian"

    def first(self, state, received: dict[int, Envelope]) -> Direction:
        rows = [received[a].rows for a in sorted(received)]
        return Direction(dense_direction([r[0] for r in rows], [r[1:] for r in rows]),
                         np.sum([r[0] for r in rows], axis=0), len(rows))
