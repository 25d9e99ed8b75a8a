"""Sampling T steps with pi_theta on a local MuJoCo env, and GAE.

The env is gymnasium's unwrapped MuJoCo env with our own time limit: the standard
wrappers (order enforcing, passive checker, TimeLimit) cost about a third of the step
time here, and the episode boundary is the same as TimeLimit's (spec.max_episode_steps).
The env persists across rounds, as in SB3: an episode may span two batches.
"""
from __future__ import annotations

import pickle
import warnings
from dataclasses import dataclass

import gymnasium as gym
import mujoco
import numpy as np

from msgs_adapter.checks import ConfigError
from msgs_adapter.moments import Moments

from .policy import GaussianPolicy


def make_env(env_id: str, seed: int, render_mode: str | None = None) -> tuple[gym.Env, int]:
    """Return (unwrapped env reset with ``seed``, max episode steps); ``render_mode``
    ("rgb_array") is for ``fednpg eval --video`` and leaves the dynamics alone."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # gymnasium flags the paper's v4 envs as deprecated
        try:
            env = gym.make(env_id, render_mode=render_mode)
        except (gym.error.Error, ImportError, ModuleNotFoundError) as err:
            raise ConfigError(f"env {env_id!r} cannot be made: {str(err).splitlines()[0]}") from None
    if not isinstance(env.action_space, gym.spaces.Box) or len(env.observation_space.shape or ()) != 1:
        raise ConfigError(f"env {env_id!r} needs a flat Box observation and a Box action space")
    max_steps = env.spec.max_episode_steps or 1000
    raw = env.unwrapped
    raw.reset(seed=seed)
    raw.action_space.seed(seed)
    return raw, int(max_steps)


@dataclass(frozen=True)
class ObsNormalizer:
    """The policy's input transform for one round, (obs - mean) / std clipped to +-clip as in
    SB3's VecNormalize, from the server's merged moments: frozen for the round and the same
    on every agent, so every agent runs the identical policy."""

    mean: np.ndarray
    std: np.ndarray
    clip: float

    @classmethod
    def of(cls, moments: Moments | None, clip: float) -> "ObsNormalizer | None":
        """None (raw observations) without moments or before any were merged (round 1)."""
        if moments is None or moments.count == 0:
            return None
        return cls(moments.mean, moments.std, clip)

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        return np.clip((obs - self.mean) / self.std, -self.clip, self.clip)


@dataclass
class Batch:
    obs: np.ndarray          # (T, obs_dim), as the policy saw them (normalised if it was)
    act: np.ndarray          # (T, act_dim), unclipped samples (what the log-prob is of)
    rew: np.ndarray          # (T,)
    terminal: np.ndarray     # (T,) true termination: no bootstrap
    boundary: np.ndarray     # (T,) the episode ended here (terminated or truncated)
    final_obs: np.ndarray    # (T, obs_dim) obs after the step when boundary, else unused
    last_obs: np.ndarray     # obs after the last step (bootstrap of the unfinished tail)
    episode_returns: list[float]
    raw_moments: Moments     # of the T raw observations: this agent's share of the next normaliser


class Sampler:
    """One agent's env, episode bookkeeping and action noise (seeded, so reproducible)."""

    def __init__(self, env_id: str, policy: GaussianPolicy, seed: int):
        self.env, self.max_steps = make_env(env_id, seed)
        self.policy = policy
        self.rng = np.random.default_rng(seed)
        self.low, self.high = self.env.action_space.low, self.env.action_space.high
        self.obs, _ = self.env.reset()
        self.ep_len, self.ep_ret = 0, 0.0

    def state(self) -> dict:
        """What continues into the next round: the episode under way (the whole MjData, so
        derived quantities a reward reads, e.g. Humanoid's centre of mass, are kept too),
        the env's reset noise stream and our action noise stream."""
        return {"mjdata": np.frombuffer(pickle.dumps(self.env.data), dtype=np.uint8),
                "env_rng": self.env.np_random.bit_generator.state, "rng": self.rng.bit_generator.state,
                "obs": self.obs, "ep_len": self.ep_len, "ep_ret": self.ep_ret}

    def restore(self, st: dict) -> None:
        mujoco.mj_copyData(self.env.data, self.env.model, pickle.loads(st["mjdata"].tobytes()))
        self.env.np_random.bit_generator.state = st["env_rng"]
        self.rng.bit_generator.state = st["rng"]
        self.obs, self.ep_len, self.ep_ret = st["obs"], int(st["ep_len"]), float(st["ep_ret"])

    def sample(self, theta: np.ndarray, steps: int, norm: ObsNormalizer | None = None) -> Batch:
        spec = self.policy.spec
        raw_buf = np.empty((steps, spec.obs_dim))
        act_buf = np.empty((steps, spec.act_dim))
        rew = np.empty(steps)
        terminal = np.zeros(steps, dtype=bool)
        boundary = np.zeros(steps, dtype=bool)
        final_obs = np.zeros((steps, spec.obs_dim))
        std = np.exp(theta[-spec.act_dim:])
        noise = self.rng.standard_normal((steps, spec.act_dim)) * std
        returns: list[float] = []
        mean_fn, env, obs = self.policy.numpy_mean, self.env, self.obs
        for t in range(steps):
            raw_buf[t] = obs
            a = mean_fn(theta, norm(obs) if norm else obs) + noise[t]
            act_buf[t] = a
            obs, r, term, _, _ = env.step(np.clip(a, self.low, self.high))
            rew[t] = r
            self.ep_len += 1
            self.ep_ret += r
            if term or self.ep_len >= self.max_steps:
                terminal[t], boundary[t] = term, True
                final_obs[t] = obs
                returns.append(self.ep_ret)
                obs, _ = env.reset()
                self.ep_len, self.ep_ret = 0, 0.0
        self.obs = obs
        seen = np.copy if norm is None else norm  # elementwise, so exactly what the policy saw step by step
        return Batch(seen(raw_buf), act_buf, rew, terminal, boundary, seen(final_obs), seen(obs), returns,
                     Moments.of(raw_buf))


def gae(rew: np.ndarray, values: np.ndarray, next_values: np.ndarray, terminal: np.ndarray,
        boundary: np.ndarray, gamma: float, lam: float) -> np.ndarray:
    """Generalised advantage estimates.

    ``next_values[t]`` is V of the state after step t (the final obs at a truncation,
    ignored at a termination); the lambda-recursion is cut at every episode boundary.
    """
    adv = np.zeros_like(rew)
    running = 0.0
    for t in range(len(rew) - 1, -1, -1):
        nv = 0.0 if terminal[t] else next_values[t]
        delta = rew[t] + gamma * nv - values[t]
        running = delta + gamma * lam * (0.0 if boundary[t] else running)
        adv[t] = running
    return adv
