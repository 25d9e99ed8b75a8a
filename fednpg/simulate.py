"""In-process federation: N FedAgent objects and one FedServer, exchanging Envelopes.

The ROS deployment drives the very same objects over DDS; tests/test_ros_federation.py
holds the two to the same theta sequence. The agents may run in worker processes
(``pool.py``), bit-identically. Every ``checkpoint_every`` rounds, and after the last, a
resume point (the server's state and every agent's, ``checkpoints/resume/round_K/``) is
written, so a run killed at any moment continues from there with ``resume=True`` and gives
the metrics an uninterrupted run would have given, bit for bit.
"""
from __future__ import annotations

import os
import shutil
from pathlib import Path

from fednpg_agent_node import state_io
from fednpg_agent_node.agent import limit_threads, policy_spec
from fednpg_server_node import checkpoint
from fednpg_server_node.live import LiveView
from fednpg_server_node.run_log import Progress, RunRecorder, server_lock
from fednpg_server_node.server import FedServer, RoundResult
from msgs_adapter.checks import ConfigError
from msgs_adapter.envelope import Envelope

from .config import RunConfig
from .pool import AgentPool
from .runs import extend_settings, note_launch, rounds_done, run_dir_lock, write_config
from .stopping import uninterrupted

KEEP_RESUME_POINTS = 2


def checkpoint_meta(cfg: RunConfig) -> dict:
    """What a server checkpoint says about its run; ``act_dim`` locates log_std in theta (metrics' policy_std)."""
    act_dim = policy_spec(cfg.env, cfg.agent.hidden, cfg.agent.mean_output).act_dim
    return {"algo": cfg.algo, "env": cfg.env, "agents": list(range(cfg.agents)), "seed": cfg.seed, "act_dim": act_dim}


def build(cfg: RunConfig, workers: int = 1) -> tuple[AgentPool, FedServer]:
    """The agents and a fresh server; theta^0 is the policy's seeded init."""
    spec = policy_spec(cfg.env, cfg.agent.hidden, cfg.agent.mean_output)
    pool = AgentPool(cfg.agent, list(range(cfg.agents)), cfg.seed, workers)
    try:
        return pool, FedServer.fresh(cfg.server, pool.ids, spec.init_theta(cfg.seed), spec.obs_dim)
    except BaseException:
        pool.close()
        raise


def run_round(pool: AgentPool, server: FedServer) -> RoundResult:
    """One round, every phase: broadcast, local steps, aggregation."""
    msg = server.open_round()
    while True:
        _deliver(pool, server, msg)
        nxt = server.close_phase()
        if isinstance(nxt, RoundResult):
            return nxt
        msg = nxt if nxt is not None else msg


def _deliver(pool: AgentPool, server: FedServer, msg: Envelope) -> None:
    """A broadcast to every agent, and their replies to the server. An agent behind the server
    (restored from an older state) asks for its dual state first, as over ROS."""
    for reply in pool.handle(msg):
        if reply.kind == "resync":
            dual = server.resync(reply)
            if isinstance(dual, str):
                raise RuntimeError(f"in-process resync refused: {dual}")
            _deliver(pool, server, dual)
            continue
        reason = server.offer(reply)
        if reason is not None:
            raise RuntimeError(f"in-process update rejected: {reason}")


def _points(out: Path) -> Path:
    return out / "checkpoints" / "resume"


def save_resume_point(out: Path, pool: AgentPool, server: FedServer, meta: dict) -> Path:
    """Written into a temp directory and renamed, so a point is complete or absent."""
    base = _points(out)
    final = base / f"round_{server.state.round:06d}"
    tmp = base / f".{final.name}.tmp"
    shutil.rmtree(tmp, ignore_errors=True)
    checkpoint.save(tmp / "server.npz", server.state, meta)
    for agent_id, st in pool.states().items():
        state_io.save(tmp / f"agent_{agent_id}.npz", st)
    shutil.rmtree(final, ignore_errors=True)
    os.replace(tmp, final)
    for old in sorted(base.glob("round_*"))[:-KEEP_RESUME_POINTS]:
        shutil.rmtree(old, ignore_errors=True)
    return final


def point_round(point: Path) -> int:
    """The round a resume point (``round_000120``) continues from."""
    return int(point.name.split("_")[1])


def latest_resume_point(out: Path) -> Path | None:
    """The newest point whose round metrics.csv holds in full (its row is written first, but a
    crash can still lose an unsynced row: the point before it is then taken)."""
    done = rounds_done(out)
    found = [p for p in sorted(_points(out).glob("round_*")) if point_round(p) <= done]
    return found[-1] if found else None


def resume_server(cfg: RunConfig, out: Path, pool: AgentPool, server: FedServer) -> FedServer:
    """The pool restored to the run's latest resume point, and the server that goes with it."""
    point = latest_resume_point(out)
    if point is None:
        raise ConfigError(f"{out} has no resume point (checkpoints/resume/round_*) at or before its last "
                          f"complete metrics row (round {rounds_done(out)}): nothing to resume")
    state, _ = checkpoint.load(point / "server.npz")
    pool.restore({i: state_io.load(point / f"agent_{i}.npz") for i in pool.ids})
    return FedServer(cfg.server, pool.ids, state)


def simulate(cfg: RunConfig, out: str | Path, progress: bool = True, workers: int = 1,
             resume: bool = False, live: LiveView | None = None) -> list[RoundResult]:
    """Run (or with ``resume``, continue) the federation; the results of the rounds run now.
    ``live``: a Foxglove view that shows each round as it closes."""
    limit_threads(1)
    out = Path(out)
    with run_dir_lock(out), server_lock(out):  # the latter: no server node may write it either
        if resume:
            extend_settings(out, cfg)
        else:
            write_config(out, cfg)
        pool, server = build(cfg, workers)
        with pool:
            if resume:
                server = resume_server(cfg, out, pool, server)
            return _rounds(cfg, out, pool, server, workers, resume, progress, live)


def _rounds(cfg: RunConfig, out: Path, pool: AgentPool, server: FedServer, workers: int, resume: bool,
            progress: bool, live: LiveView | None) -> list[RoundResult]:
    """The rounds from the server's up to ``cfg.iterations``, recorded, with their resume points."""
    results: list[RoundResult] = []
    meta = checkpoint_meta(cfg)
    rec = RunRecorder(out, cfg.keep_checkpoints, meta, append=resume, upto=server.state.round)
    if server.state.round < cfg.iterations:  # after metrics.csv is cut back to the round it starts from
        note_launch(out, server.state.round, workers)
    bar = Progress(cfg.iterations, start=server.state.round) if progress else None
    try:
        while server.state.round < cfg.iterations:
            res = run_round(pool, server)
            with uninterrupted():  # a stop signal waits for the round's row and resume point
                row = rec.record(res, server)
                if res.round % cfg.checkpoint_every == 0 or res.round == cfg.iterations:
                    save_resume_point(out, pool, server, meta)
            results.append(res)
            if bar:
                bar.show(row)
            if live:
                live.show(row, res, server.selected, pool.ids)
    finally:
        rec.close()
    return results
