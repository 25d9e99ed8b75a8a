"""Agent-side hyperparameters, with the paper's per-task defaults (Table: hyperparameters)."""
from __future__ import annotations

from dataclasses import dataclass

from msgs_adapter.checks import ConfigError, in_range, one_of, positive

from .policy import MEAN_OUTPUTS

# Paper, hyperparameter table: MLP, rho, T, iterations. The table's learning rates (3e-4, 3e-4,
# 1e-5) are not used for the critic: the paper says it follows SB3's TRPO, whose critic takes
# lr 1e-3 (docs/algorithm.md, "critic").
PAPER_TASKS: dict[str, dict] = {
    "Swimmer": {"hidden": (64, 64), "rho": 0.1, "steps": 2048, "iterations": 1000},
    "Hopper": {"hidden": (128, 128), "rho": 0.1, "steps": 1024, "iterations": 2000},
    "Humanoid": {"hidden": (512, 512, 512), "rho": 0.01, "steps": 512, "iterations": 3000},
}


def task_defaults(env_id: str) -> dict:
    """The paper's settings for ``Swimmer-v4`` etc.; Swimmer's for any other env."""
    return dict(PAPER_TASKS.get(env_id.split("-")[0], PAPER_TASKS["Swimmer"]))


@dataclass
class AgentConfig:
    env_id: str = "Swimmer-v4"
    algo: str = "admm"
    hidden: tuple[int, ...] = (64, 64)
    steps: int = 2048             # T, env steps per agent per round
    gamma: float = 0.99
    gae_lambda: float = 0.95
    rho: float = 0.1              # ADMM penalty
    damping: float = 0.1          # added to every H_i (all algorithms): H_i is rank <= T*act_dim
    cg_iters: int = 10
    cg_tol: float = 1e-10
    cg_warm_start: bool = False   # ADMM's local CG from its previous y_i instead of 0 (drifts: admm_state.py)
    normalize_adv: bool = True
    mean_output: str = "linear"   # the Gaussian mean's output function: linear | tanh
    critic_lr: float = 1e-3       # sb3-contrib TRPO's schedule: 10 epochs of 128 at 1e-3
    critic_epochs: int = 10
    critic_minibatch: int = 128
    critic_normalize_targets: bool = True
    obs_clip: float = 10.0        # normalised observations are clipped to +-this (server's obs_norm)
    max_dense_d: int = 6000       # standard FedNPG ships d x d H_i: refuse beyond this
    ppo_clip: float = 0.2
    ppo_epochs: int = 10
    ppo_minibatch: int = 64
    ppo_lr: float = 3e-4

    def __post_init__(self) -> None:
        self.hidden = tuple(self.hidden)
        from .strategies import AGENT_STRATEGIES  # the strategies import this module
        one_of("algo", self.algo, tuple(AGENT_STRATEGIES))
        one_of("mean_output", self.mean_output, MEAN_OUTPUTS)
        if not self.hidden:
            raise ConfigError("hidden must list at least one layer size, e.g. [64, 64]")
        for h in self.hidden:
            positive("hidden layer size", h, integer=True)
        for name in ("steps", "cg_iters", "critic_epochs", "critic_minibatch", "max_dense_d",
                     "ppo_epochs", "ppo_minibatch"):
            positive(name, getattr(self, name), integer=True)
        for name in ("rho", "critic_lr", "ppo_lr", "cg_tol", "obs_clip"):
            positive(name, getattr(self, name))
        in_range("gamma", self.gamma, 0.0, 1.0, lo_open=True)
        in_range("gae_lambda", self.gae_lambda, 0.0, 1.0)
        in_range("damping", self.damping, 0.0, 1e6)
        in_range("ppo_clip", self.ppo_clip, 0.0, 1.0, lo_open=True)
