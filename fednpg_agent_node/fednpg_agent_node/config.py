"""Agent-side hyperparameters, with the paper's per-task defaults (Table: hyperparameters)."""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass

from msgs_adapter.checks import ConfigError, ParamDoc, in_range, one_of, positive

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


# Each AgentConfig field is an agent node parameter; this is its descriptor's text and range.
AGENT_DOCS: dict[str, ParamDoc] = {
    "env_id": ParamDoc("gymnasium task the agent simulates, e.g. Swimmer-v4 (the other defaults follow it)"),
    "algo": ParamDoc("admm | fednpg | fednpg-cg | fedppo, as the server's"),
    "hidden": ParamDoc("policy MLP hidden layer sizes; with env_id they fix d, which must be the server's"),
    "steps": ParamDoc("T: env steps this agent samples per round"),
    "gamma": ParamDoc("discount factor", 0.0, 1.0),
    "gae_lambda": ParamDoc("GAE lambda", 0.0, 1.0),
    "rho": ParamDoc("ADMM penalty rho"),
    "damping": ParamDoc("added to the diagonal of every local Fisher H_i", 0.0, 1e6),
    "cg_iters": ParamDoc("CG iterations of the local solve"),
    "cg_tol": ParamDoc("CG residual tolerance"),
    "cg_warm_start": ParamDoc("ADMM's local CG starts from the previous y_i instead of 0"),
    "normalize_adv": ParamDoc("normalise advantages within each batch"),
    "mean_output": ParamDoc("output function of the Gaussian mean: linear | tanh"),
    "critic_lr": ParamDoc("critic learning rate"),
    "critic_epochs": ParamDoc("critic epochs per round"),
    "critic_minibatch": ParamDoc("critic minibatch size"),
    "critic_normalize_targets": ParamDoc("critic fits normalised value targets"),
    "obs_clip": ParamDoc("normalised observations are clipped to +- this"),
    "max_dense_d": ParamDoc("standard FedNPG sends a d x d H_i: refuse to run beyond this d"),
    "ppo_clip": ParamDoc("FedPPO ratio clip", 0.0, 1.0),
    "ppo_epochs": ParamDoc("FedPPO epochs per round"),
    "ppo_minibatch": ParamDoc("FedPPO minibatch size"),
    "ppo_lr": ParamDoc("FedPPO learning rate"),
}


def parameter_defaults(env_id: str) -> dict:
    """Every AgentConfig field but env_id, at the defaults of that task (tuples as lists)."""
    task = {k: v for k, v in task_defaults(env_id).items() if k != "iterations"}
    fields = dataclasses.asdict(AgentConfig(env_id=env_id, **task))
    return {k: list(v) if isinstance(v, tuple) else v for k, v in fields.items() if k != "env_id"}
