"""In-process federation: N FedAgent objects and one FedServer, exchanging Envelopes.

The ROS deployment drives the very same objects over DDS; tests/test_ros_matches_sim.py
holds the two to the same theta sequence.
"""
from __future__ import annotations

from pathlib import Path

from fednpg_agent_node.agent import FedAgent, limit_threads
from fednpg_server_node.run_log import Progress, RunRecorder
from fednpg_server_node.server import FedServer, RoundResult

from .config import RunConfig
from .runs import write_config


def checkpoint_meta(cfg: RunConfig) -> dict:
    return {"algo": cfg.algo, "env": cfg.env, "agents": list(range(cfg.agents)), "seed": cfg.seed}


def build(cfg: RunConfig) -> tuple[list[FedAgent], FedServer]:
    """The agents and a fresh server; theta^0 is the policy's seeded init."""
    agents = [FedAgent(i, cfg.agent, cfg.seed) for i in range(cfg.agents)]
    theta0 = agents[0].spec.init_theta(cfg.seed)
    return agents, FedServer.fresh(cfg.server, [a.id for a in agents], theta0, agents[0].spec.obs_dim)


def run_round(agents: list[FedAgent], server: FedServer) -> RoundResult:
    """One round, every phase: broadcast, local steps, aggregation."""
    msg = server.open_round()
    while True:
        for agent in agents:
            reply = agent.handle(msg)
            if reply is not None:
                reason = server.offer(reply)
                if reason is not None:
                    raise RuntimeError(f"in-process update rejected: {reason}")
        nxt = server.close_phase()
        if isinstance(nxt, RoundResult):
            return nxt
        msg = nxt if nxt is not None else msg


def simulate(cfg: RunConfig, out: str | Path, progress: bool = True) -> list[RoundResult]:
    limit_threads(1)
    agents, server = build(cfg)
    out = Path(out)
    write_config(out, cfg)
    rec = RunRecorder(out, cfg.keep_checkpoints, checkpoint_meta(cfg))
    bar = Progress(cfg.iterations) if progress else None
    results = []
    try:
        for _ in range(cfg.iterations):
            res = run_round(agents, server)
            row = rec.record(res, server)
            results.append(res)
            if bar:
                bar.show(row)
    finally:
        rec.close()
    return results
