"""Agent halves of the algorithms, one module each; adding one is a module here and one in
fednpg_server_node.strategies (plus its kinds in msgs_adapter.envelope)."""
from __future__ import annotations

from .admm import AdmmAgent
from .base import AgentStrategy
from .fednpg import DenseAgent
from .fednpg_cg import DistributedCGAgent
from .fedppo import PPOAgent

AGENT_STRATEGIES: dict[str, type[AgentStrategy]] = {
    "admm": AdmmAgent, "fednpg": DenseAgent, "fednpg-cg": DistributedCGAgent, "fedppo": PPOAgent,
}

__all__ = ["AGENT_STRATEGIES", "AgentStrategy"]
