"""``fednpg eval``: a run's trained policy in its env, as the agents ran it.

The policy is rebuilt from the run's config.yaml and a server checkpoint (or, for a run whose
checkpoints are gone, as in a clone of results/, its ``fednpg export``), and its input
goes through the agents' own ObsNormalizer with the checkpoint's merged moments (what the
next broadcast carries with that theta): the returns are those of the policy the federation
trained. The env, its time limit and the action clipping are the rollout's too.
"""
from __future__ import annotations

import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable

import numpy as np

from fednpg_agent_node.agent import policy_spec
from fednpg_agent_node.policy import GaussianPolicy, PolicySpec
from fednpg_agent_node.rollout import ObsNormalizer, make_env
from fednpg_server_node import checkpoint
from fednpg_server_node.checkpoint import CheckpointError
from msgs_adapter.checks import ConfigError

from .config import RunConfig
from .export import read_export
from .render import video_writer
from .runs import export_dir, exported_rounds, read_config, server_checkpoint


@dataclass(frozen=True)
class TrainedPolicy:
    """A run's policy at one round: theta, and the normaliser its agents put in front of it."""

    run: Path
    checkpoint: Path
    round: int
    cfg: RunConfig
    policy: GaussianPolicy
    theta: np.ndarray
    norm: ObsNormalizer | None

    @property
    def spec(self) -> PolicySpec:
        return self.policy.spec

    @property
    def log_std(self) -> np.ndarray:
        return self.theta[-self.spec.act_dim:]

    def mean(self, obs: np.ndarray) -> np.ndarray:
        """Mean action(s) of raw observation(s), (obs_dim,) or (B, obs_dim), as the rollout computes them."""
        return self.policy.numpy_mean(self.theta, self.norm(obs) if self.norm else obs)


def load_policy(run: str | Path, rnd: int | None = None) -> TrainedPolicy:
    """The policy of ``run``'s checkpoint of round ``rnd`` (default: the newest), else of its export
    of that round; a one-line ConfigError or CheckpointError when the run, the checkpoint or the
    two together do not fit."""
    run = Path(run)
    if not run.is_dir():
        raise ConfigError(f"{run}: no such run directory")
    cfg = read_config(run)
    try:
        path = server_checkpoint(run, rnd)
    except CheckpointError as err:
        exported = exported_rounds(run)
        want = exported[-1] if rnd is None and exported else rnd
        if want in exported:
            return _exported_policy(run, cfg, want)
        if exported:
            raise CheckpointError(f"{err}; its export/ holds round(s) {', '.join(map(str, exported))}") from None
        raise
    state, _ = checkpoint.load(path)
    spec = policy_spec(cfg.env, cfg.agent.hidden, cfg.agent.mean_output)
    if state.theta.size != spec.d:
        raise CheckpointError(f"{path} holds a theta of {state.theta.size} parameters, but the run's config.yaml "
                              f"({cfg.env}, hidden {list(cfg.agent.hidden)}) makes a policy of {spec.d}")
    if (state.obs is not None) != cfg.server.obs_norm:
        raise CheckpointError(f"{path} {'has' if state.obs is not None else 'has no'} observation moments, but the "
                              f"run's config.yaml has obs_norm={str(cfg.server.obs_norm).lower()}")
    if state.obs is not None and state.obs.mean.shape != (spec.obs_dim,):
        raise CheckpointError(f"{path} has moments of {state.obs.mean.size} observation dims, {cfg.env} has "
                              f"{spec.obs_dim}")
    return TrainedPolicy(run, path, state.round, cfg, GaussianPolicy(spec), state.theta,
                         ObsNormalizer.of(state.obs, cfg.agent.obs_clip))


def _exported_policy(run: Path, cfg: RunConfig, rnd: int) -> TrainedPolicy:
    """The policy of ``run``'s export of round ``rnd``, for a run without its checkpoints (a clone
    of results/ commits a complete run's final export, not its checkpoints): the exported float64
    copies of theta and the normaliser, so it acts as the checkpoint did, bit for bit."""
    out = export_dir(run, rnd)
    spec = policy_spec(cfg.env, cfg.agent.hidden, cfg.agent.mean_output)
    theta, norm = read_export(out, cfg.env, spec, cfg.agent.obs_clip if cfg.server.obs_norm else None)
    return TrainedPolicy(run, out, rnd, cfg, GaussianPolicy(spec), theta, norm)


Episodes = tuple[list[float], list[int], list[bool]]  # returns, lengths, and which ended by termination


def run_episodes(pol: TrainedPolicy, episodes: int, seed: int, deterministic: bool,
                 on_frame: Callable[[np.ndarray], Any] | None = None,
                 on_end: Callable[[Any], Any] | None = None) -> Episodes:
    """(returns, lengths, terminated) of ``episodes`` episodes from an env seeded with ``seed``: mean
    actions if ``deterministic``, else sampled from N(mean, exp(log_std)) with a stream seeded
    the same. ``on_frame`` is given every rendered frame of the first episode, ``on_end`` the env
    as each episode ends (to read its final state)."""
    env, max_steps = make_env(pol.cfg.env, seed, "rgb_array" if on_frame else None)
    rng = np.random.default_rng(seed)
    std, low, high = np.exp(pol.log_std), env.action_space.low, env.action_space.high
    returns, lengths, ended = [], [], []
    try:
        for k in range(episodes):
            show = on_frame if k == 0 else None
            obs, _ = env.reset()
            ret, steps, done = 0.0, 0, False
            while not done:
                if show:
                    show(env.render())
                a = pol.mean(obs)
                if not deterministic:
                    a = a + rng.standard_normal(a.shape) * std
                obs, r, term, _, _ = env.step(np.clip(a, low, high))
                ret, steps = ret + float(r), steps + 1
                done = term or steps >= max_steps
            returns.append(ret)
            lengths.append(steps)
            ended.append(bool(term))  # the env ended it (a hopper fell), not the time limit
            if on_end:
                on_end(env)
    finally:
        env.close()
    return returns, lengths, ended


def _summary(returns: list[float], lengths: list[int], ended: list[bool]) -> dict[str, Any]:
    return {"mean": float(np.mean(returns)), "std": float(np.std(returns)), "returns": returns,
            "mean_length": float(np.mean(lengths)), "lengths": lengths, "terminated": sum(ended)}


def evaluate(pol: TrainedPolicy, episodes: int, seed: int, video: str | None = None) -> dict[str, Any]:
    """Deterministic and stochastic returns over ``episodes`` episodes each; ``video``: an mp4
    of the first deterministic episode (rendering does not change the dynamics; check that it
    can work first, ``render.require_video``)."""
    det = _recorded(pol, episodes, seed, Path(video)) if video else run_episodes(pol, episodes, seed, True)
    out = {"run": str(pol.run), "round": pol.round, "checkpoint": str(pol.checkpoint), "env": pol.cfg.env,
           "episodes": episodes, "seed": seed,
           "obs_norm": None if pol.norm is None else {"clip": pol.norm.clip},
           "deterministic": _summary(*det),
           "stochastic": _summary(*run_episodes(pol, episodes, seed, False))}
    if video:
        out["video"] = video
    return out


def _recorded(pol: TrainedPolicy, episodes: int, seed: int, path: Path) -> Episodes:
    env, _ = make_env(pol.cfg.env, 0)
    fps = int(env.metadata.get("render_fps") or 30)
    env.close()
    writer = video_writer(path, fps)
    print(f"rendering the first deterministic episode to {path}", file=sys.stderr)
    try:
        try:
            return run_episodes(pol, episodes, seed, True, writer.append_data)
        finally:
            writer.close()
    except (OSError, RuntimeError, ValueError) as err:  # ffmpeg gone, disk full, a GL failure mid-way
        raise ConfigError(f"cannot write video {path}: {repr(err).splitlines()[0]}") from None


def report(result: dict[str, Any]) -> str:
    """The human-readable lines of ``evaluate``'s result."""
    norm = result["obs_norm"]
    lines = [f"{result['run']} round {result['round']} ({Path(result['checkpoint']).name}), {result['env']}, "
             f"observations {'normalised, clip ' + format(norm['clip'], 'g') if norm else 'raw'}, "
             f"{result['episodes']} episode(s), seed {result['seed']}"]
    for key, label in (("deterministic", "deterministic (mean action)"), ("stochastic", "stochastic")):
        s = result[key]
        lines.append(f"{label + ':':<28} return {s['mean']:10.2f} +- {s['std']:.2f}, length {s['mean_length']:.0f} "
                     f"({min(s['lengths'])}-{max(s['lengths'])}), ended by the env (not the time limit) in "
                     f"{s['terminated']} of {len(s['lengths'])}")
    if "video" in result:
        lines.append(f"wrote {result['video']} (first deterministic episode)")
    return "\n".join(lines)
