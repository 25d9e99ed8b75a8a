"""sb3-contrib TRPO, the paper's own base, with our MLP, T and gamma: the reference run of
scripts/bench_learning.py. Runs in the benchmark venv (.venv-bench), never imports the project.

Writes metrics.csv with one row per rollout: the mean return of the episodes completed in
that rollout, as our metrics.csv does, so the two curves are measured the same way.
``--envs N`` steps N copies of the env T steps each per update: TRPO with the batch of a
federation of N agents (N x T samples a round), which is what exact FedNPG averages.
"""
from __future__ import annotations

import argparse
import csv
import time
import warnings
from pathlib import Path

import gymnasium as gym
import numpy as np
import torch
from sb3_contrib import TRPO
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.env_util import make_vec_env


class PerRollout(BaseCallback):
    def __init__(self, path: Path):
        super().__init__()
        self.file = open(path, "w", newline="")
        self.csv = csv.writer(self.file)
        self.csv.writerow(["round", "wall_time_s", "env_steps", "mean_return", "episodes"])
        self.returns: list[float] = []
        self.t0 = time.perf_counter()
        self.rounds = 0

    def _on_step(self) -> bool:
        self.returns += [i["episode"]["r"] for i in self.locals["infos"] if "episode" in i]
        return True

    def _on_rollout_end(self) -> None:
        self.rounds += 1
        mean = repr(float(np.mean(self.returns))) if self.returns else ""
        self.csv.writerow([self.rounds, round(time.perf_counter() - self.t0, 3), self.num_timesteps, mean,
                           len(self.returns)])
        self.file.flush()
        self.returns = []


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__)
    p.add_argument("--env", required=True)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--timesteps", type=int, default=1_000_000)
    p.add_argument("--steps", type=int, required=True, help="T, env steps per update")
    p.add_argument("--hidden", required=True, help="e.g. 64,64")
    p.add_argument("--envs", type=int, default=1, help="envs stepped per update (a fleet's N)")
    p.add_argument("--out", required=True)
    a = p.parse_args()
    torch.set_num_threads(1)
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    hidden = [int(h) for h in a.hidden.split(",")]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        # make_vec_env wraps each copy in SB3's Monitor, whose info["episode"] the callback reads
        env = make_vec_env(a.env, n_envs=a.envs, seed=a.seed) if a.envs > 1 else gym.make(a.env)
    model = TRPO("MlpPolicy", env, n_steps=a.steps, gamma=0.99, seed=a.seed, device="cpu", verbose=0,
                 policy_kwargs={"net_arch": {"pi": hidden, "vf": hidden}, "activation_fn": torch.nn.ReLU})
    cb = PerRollout(out / "metrics.csv")
    model.learn(total_timesteps=a.timesteps, callback=cb)
    cb.file.close()


if __name__ == "__main__":
    main()
