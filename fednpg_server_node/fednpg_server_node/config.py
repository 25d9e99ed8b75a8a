"""Server-side settings: the trust region, agent selection, quorum."""
from __future__ import annotations

from dataclasses import dataclass

from msgs_adapter.checks import ConfigError, in_range, one_of, positive

ALGOS = ("admm", "fednpg", "fednpg-cg", "fedppo")


@dataclass
class ServerConfig:
    algo: str = "admm"
    delta: float = 0.01       # trust-region radius (paper: 0.01 on every task)
    eta: float = 1.0          # step size in (0, 1]; 1 is the full NPG/TRPO step
    fraction: float = 1.0     # share of agents selected per round
    min_agents: int = 1       # quorum: fewer answers by the deadline -> re-broadcast
    cg_iters: int = 10        # fednpg-cg: CG iterations, each one O(d) round trip
    cg_tol: float = 1e-10
    seed: int = 0

    def __post_init__(self) -> None:
        one_of("algo", self.algo, ALGOS)
        positive("delta", self.delta)
        in_range("eta", self.eta, 0.0, 1.0, lo_open=True)
        in_range("fraction", self.fraction, 0.0, 1.0, lo_open=True)
        positive("min_agents", self.min_agents, integer=True)
        positive("cg_iters", self.cg_iters, integer=True)
        positive("cg_tol", self.cg_tol)
        if isinstance(self.seed, bool) or not isinstance(self.seed, int) or self.seed < 0:
            raise ConfigError(f"seed must be a non-negative integer, got {self.seed!r}")

    def selected_count(self, n_agents: int) -> int:
        return max(1, round(self.fraction * n_agents))
