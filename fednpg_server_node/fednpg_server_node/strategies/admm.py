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
        for a in ids:  # lambda_i starts at 0 when y_i first enters the consensus, as on the agent
            state.lam_agents.setdefault(a, np.zeros_like(received[a].rows[0]))
        y = admm_direction([state.y_agents[a] for a in sorted(state.y_agents)])
        return Direction(y, np.sum([received[a].rows[1] for a in ids], axis=0), len(ids))

    def on_broadcast(self, state) -> None:
        """Every agent's dual step, lambda_i += rho (y_i - y), with the agent's own operands
        (AdmmState.observe): the mirror equals the agent's lambda_i bit for bit."""
        for a in sorted(state.lam_agents):
            state.lam_agents[a] += self.cfg.rho * (state.y_agents[a] - state.y)

    def agent_state(self, state, agent: int):
        if agent in state.lam_agents:
            return state.y_agents[agent], state.lam_agents[agent]
        return None if agent in state.y_agents else ()  # None: a checkpoint from before the mirror
