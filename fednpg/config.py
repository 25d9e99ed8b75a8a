"""A run's full configuration: task, federation size, agent and server settings.

Resolution order: the paper's defaults for the task, then a YAML file, then explicit
flags. Every key is checked; a bad one is a one-line ConfigError naming it.
"""
from __future__ import annotations

import dataclasses
import platform
import re
from dataclasses import dataclass, field
from importlib import metadata
from pathlib import Path
from typing import Any

import yaml

from fednpg_agent_node.config import AgentConfig, task_defaults
from fednpg_server_node.config import ServerConfig
from msgs_adapter.checks import ConfigError, positive

AGENT_KEYS = {f.name for f in dataclasses.fields(AgentConfig)} - {"env_id", "algo"}
SERVER_KEYS = {f.name for f in dataclasses.fields(ServerConfig)} - {"algo", "seed"}
RUN_KEYS = {"env", "agents", "iterations", "seed", "algo", "keep_checkpoints", "checkpoint_every", "name"}
# cg_iters/cg_tol exist on both sides: one setting drives the local and the distributed CG;
# rho too: the agents' ADMM penalty, and the server's mirror of their dual steps.
ALL_KEYS = AGENT_KEYS | SERVER_KEYS | RUN_KEYS


@dataclass
class RunConfig:
    env: str = "Swimmer-v4"
    agents: int = 4
    iterations: int = 10
    seed: int = 0
    algo: str = "admm"
    keep_checkpoints: int = 5          # newest per-round server checkpoints kept; 0 keeps all
    checkpoint_every: int = 10         # simulator: a resume point (server and agents) every this many rounds
    name: str = ""
    agent: AgentConfig = field(default_factory=AgentConfig)
    server: ServerConfig = field(default_factory=ServerConfig)

    def to_dict(self) -> dict[str, Any]:
        """Flat, YAML-friendly: the same keys ``from_dict`` reads."""
        out: dict[str, Any] = {k: getattr(self, k) for k in sorted(RUN_KEYS)}
        out.update({k: getattr(self.agent, k) for k in sorted(AGENT_KEYS)})
        out.update({k: getattr(self.server, k) for k in sorted(SERVER_KEYS)})
        out["hidden"] = list(self.agent.hidden)
        return out

    def comparable(self) -> dict[str, Any]:
        """Settings that define an experiment: everything but the seed and the name."""
        d = self.to_dict()
        d.pop("seed"), d.pop("name")
        return d


# Settings whose value is a float: PyYAML follows YAML 1.1, which reads 1e-5 as the string
# '1e-5' (it wants 1.0e-5), so such a string given for one of these is the number it spells.
FLOAT_KEYS = frozenset(f.name for cls in (AgentConfig, ServerConfig) for f in dataclasses.fields(cls)
                       if type(f.default) is float)
_EXPONENT = re.compile(r"[-+]?(?:\d+\.?\d*|\.\d+)[eE][-+]?\d+")


def _as_numbers(values: dict[str, Any]) -> dict[str, Any]:
    return {k: float(v) if k in FLOAT_KEYS and isinstance(v, str) and _EXPONENT.fullmatch(v) else v
            for k, v in values.items()}


def from_dict(values: dict[str, Any]) -> RunConfig:
    """Build and validate a RunConfig from flat keys (task defaults fill the rest)."""
    unknown = sorted(set(values) - ALL_KEYS)
    if unknown:
        raise ConfigError(f"unknown setting(s): {', '.join(unknown)} (known: {', '.join(sorted(ALL_KEYS))})")
    values = _as_numbers(values)
    env = values.get("env", RunConfig.env)
    if not isinstance(env, str) or not env:
        raise ConfigError(f"env must be a gymnasium id like Swimmer-v4, got {env!r}")
    merged = {k: v for k, v in task_defaults(env).items() if k in ALL_KEYS}
    merged.update({k: v for k, v in values.items() if v is not None})
    run = {k: merged[k] for k in RUN_KEYS if k in merged}
    for key in ("agents", "iterations", "checkpoint_every"):
        if key in run:
            positive(key, run[key], integer=True)
    keep = run.get("keep_checkpoints", 5)
    if isinstance(keep, bool) or not isinstance(keep, int) or keep < 0:
        raise ConfigError(f"keep_checkpoints must be a non-negative integer, got {keep!r}")
    algo = merged.get("algo", RunConfig.algo)
    agent = AgentConfig(env_id=env, algo=algo, **{k: merged[k] for k in AGENT_KEYS if k in merged})
    server = ServerConfig(algo=algo, seed=merged.get("seed", 0),
                          **{k: merged[k] for k in SERVER_KEYS if k in merged})
    return RunConfig(**run, agent=agent, server=server)


# Settings added after runs were first recorded, with the behaviour those runs had: a saved
# config.yaml without the key describes a run made that way (replay, resume, experiments).
LEGACY_DEFAULTS: dict[str, Any] = {"step": "paper", "mean_output": "tanh", "critic_normalize_targets": False,
                                   "obs_norm": False}


def saved_settings(settings: dict[str, Any]) -> dict[str, Any]:
    """A recorded run's config.yaml settings, the keys it predates at their old behaviour."""
    return {**LEGACY_DEFAULTS, **settings}


def from_saved(settings: dict[str, Any]) -> RunConfig:
    return from_dict(saved_settings(settings))


def load_yaml(path: str | Path) -> dict[str, Any]:
    try:
        data = yaml.safe_load(Path(path).read_text()) or {}
    except (OSError, yaml.YAMLError) as err:
        raise ConfigError(f"cannot read config {path}: {str(err).splitlines()[0]}") from None
    if not isinstance(data, dict):
        raise ConfigError(f"config {path} must be a mapping of setting: value")
    return data


def cpu() -> dict[str, str]:
    """The CPU: its name; its family and model (x86) or implementer and part (ARM), as a VM's
    name can be generic; and the kernels numpy's OpenBLAS and torch chose by its features,
    which a hypervisor can hide. Each can change a run's bits."""
    out: dict[str, str] = {}
    try:
        first = Path("/proc/cpuinfo").read_text().split("\n\n")[0].splitlines()
    except OSError:
        first = []
    field = {k.strip(): v.strip() for k, _, v in (x.partition(":") for x in first)}
    out["cpu"] = field.get("model name") or platform.processor() or platform.machine()
    ids = [f"{k} {field[k]}" for k in ("cpu family", "model", "CPU implementer", "CPU part") if k in field]
    if ids:
        out["cpu_id"] = ", ".join(ids)
    import torch  # here: the config module is read by tools that never load torch otherwise
    from threadpoolctl import threadpool_info
    blas = sorted(f"{i['internal_api']} {i['architecture']}" for i in threadpool_info() if i.get("architecture"))
    out["cpu_kernels"] = ", ".join([f"torch {torch.backends.cpu.get_cpu_capability()}", *blas])
    return out


def versions() -> dict[str, str]:
    """Package versions (and the CPU) recorded with every run."""
    out = {"python": platform.python_version(), **cpu()}
    for pkg in ("torch", "gymnasium", "mujoco", "mujoco-core", "numpy", "mcap", "ros-jazzy-rclpy", "fednpg-ros"):
        try:
            out[pkg] = metadata.version(pkg)
        except metadata.PackageNotFoundError:
            pass
    return out
