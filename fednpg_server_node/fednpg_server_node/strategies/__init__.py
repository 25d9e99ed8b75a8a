"""Server halves of the algorithms, one module each (see fednpg_agent_node.strategies)."""
from __future__ import annotations

from .admm import AdmmServer
from .base import Ask, Direction, Outcome, ServerStrategy
from .fednpg import DenseServer
from .fednpg_cg import DistributedCGServer
from .fedppo import PPOServer

SERVER_STRATEGIES: dict[str, type[ServerStrategy]] = {
    "admm": AdmmServer, "fednpg": DenseServer, "fednpg-cg": DistributedCGServer, "fedppo": PPOServer,
}

__all__ = ["SERVER_STRATEGIES", "Ask", "Direction", "Outcome", "ServerStrategy"]
