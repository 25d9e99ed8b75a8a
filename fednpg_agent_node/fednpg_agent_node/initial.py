"""The round-0 server checkpoint: theta^0 is the agents' policy init, which the
model-agnostic server cannot make itself. ``fednpg run`` and the launch file both use it."""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

from fednpg_server_node import checkpoint
from fednpg_server_node.config import ServerConfig
from fednpg_server_node.server import FedServer
from msgs_adapter.checks import ConfigError

from .agent import policy_spec


def write_initial_checkpoint(path: str | Path, env_id: str, hidden: tuple[int, ...], seed: int,
                             server: ServerConfig, agents: list[int], meta: dict) -> Path:
    """``act_dim`` goes into the meta whatever the caller's says: it locates log_std in theta,
    for the server's policy_std column (the model-agnostic server cannot know it)."""
    spec = policy_spec(env_id, hidden)
    state = FedServer.fresh(server, agents, spec.init_theta(seed), spec.obs_dim).state
    return checkpoint.save(path, state, {**meta, "agents": agents, "act_dim": spec.act_dim})


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="fednpg_init", description=__doc__)
    p.add_argument("--out", required=True, help="checkpoint file to write")
    p.add_argument("--env", default="Swimmer-v4")
    p.add_argument("--hidden", default="64,64")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--agents", type=int, default=4)
    p.add_argument("--algo", default="admm")
    p.add_argument("--obs-norm", action=argparse.BooleanOptionalAction, default=True,
                   help="federated observation normalisation (default on)")
    a = p.parse_args(argv)
    try:
        hidden = tuple(int(x) for x in a.hidden.split(","))
        cfg = ServerConfig(algo=a.algo, seed=a.seed, obs_norm=a.obs_norm)
        path = write_initial_checkpoint(a.out, a.env, hidden, a.seed, cfg, list(range(a.agents)),
                                        {"algo": a.algo, "env": a.env, "seed": a.seed})
    except (ConfigError, ValueError) as err:
        print(f"fednpg_init: error: {err}", file=sys.stderr)
        return 2
    print(path)
    return 0


if __name__ == "__main__":
    sys.exit(main())
