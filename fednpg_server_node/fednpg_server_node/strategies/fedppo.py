"""FedPPO's server: theta + mean(theta_i - theta); PPO's clipping is its own trust region."""
from __future__ import annotations

from msgs_adapter.envelope import Envelope

from ..aggregation import Step, fedavg_delta
from .base import ServerStrategy


class PPOServer(ServerStrategy):
    uplink_kind = "delta"

    def first(self, state, received: dict[int, Envelope]) -> Step:
        return fedavg_delta(state.theta, [received[a].rows[0] for a in sorted(received)])
