"""sb3-contrib TRPO, the paper's own base, with our MLP, T and gamma: the reference run of
scripts/bench_learning.py. Runs in the benchmark venv (.venv-bench), never imports the project.

Writes metrics.csv with one row per rollout: the mean return of the episodes completed in
that rollout, as our metrics.csv does, so the two curves are measured the same way.
``--envs N`` steps N copies of the env T steps each per update: TRPO with the batch of a
federation of N agents (N x T samples a round), which is what exact FedNPG averages.

A run at the paper's horizon (2,000 updates at 8 x 1,024 is 16.4M steps, about 1.7 h here)
outlives a session, so every ``--checkpoint-every`` updates the model (policy, critic, its
optimiser, the step count) is saved, and ``--resume`` continues from it. Unlike ``fednpg
simulate --resume`` this is not bit for bit: SB3 cannot save the envs' MuJoCo state, so they
start new episodes (reseeded from the seed and the updates done) and the episodes under way are
lost.
"""
from __future__ import annotations

import argparse
import csv
import os
import sys
import time
import warnings
from pathlib import Path

import gymnasium as gym
import numpy as np
import torch
from sb3_contrib import TRPO
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.env_util import make_vec_env


HEADER = ["round", "wall_time_s", "env_steps", "mean_return", "episodes"]
MODEL = "model.zip"  # the resume point: its step count says how many rows of metrics.csv it stands for


class PerRollout(BaseCallback):
    """One metrics row per rollout; the resume point every ``every`` updates, at the start of a
    rollout (the update before it done), so a resumed run rewrites no row."""

    def __init__(self, out: Path, every: int, rounds: int = 0, wall_s: float = 0.0):
        super().__init__()
        self.out, self.every, self.rounds, self.wall0 = out, every, rounds, wall_s
        self.file = open(out / "metrics.csv", "a" if rounds else "w", newline="")
        self.csv = csv.writer(self.file)
        if not rounds:
            self.csv.writerow(HEADER)
        self.returns: list[float] = []
        self.t0 = time.perf_counter()

    def _on_step(self) -> bool:
        self.returns += [i["episode"]["r"] for i in self.locals["infos"] if "episode" in i]
        return True

    def _on_rollout_start(self) -> None:
        if self.rounds and self.rounds % self.every == 0:
            self.model.save(self.out / "model.tmp.zip")
            os.replace(self.out / "model.tmp.zip", self.out / MODEL)

    def _on_rollout_end(self) -> None:
        self.rounds += 1
        mean = repr(float(np.mean(self.returns))) if self.returns else ""
        self.csv.writerow([self.rounds, round(self.wall0 + time.perf_counter() - self.t0, 3), self.num_timesteps,
                           mean, len(self.returns)])
        self.file.flush()
        self.returns = []


def resume_point(out: Path) -> tuple[TRPO, int, float]:
    """(the saved model, the updates it has done, the wall time then); metrics.csv is cut back
    to those updates' rows (a kill after the save leaves rows the resumed run writes again)."""
    if not (out / MODEL).is_file():
        sys.exit(f"bench_sb3_trpo: error: cannot resume: no {out / MODEL} (a resume point is saved every "
                 f"--checkpoint-every updates)")
    try:
        model = TRPO.load(out / MODEL, device="cpu")
        with open(out / "metrics.csv", newline="") as f:
            rows = list(csv.reader(f))
    except (OSError, ValueError) as err:
        sys.exit(f"bench_sb3_trpo: error: cannot resume from {out}: {type(err).__name__}: {err}")
    rounds = model.num_timesteps // (model.n_steps * model.n_envs)
    if len(rows) < rounds + 1 or rows[0] != HEADER:
        sys.exit(f"bench_sb3_trpo: error: cannot resume from {out}: metrics.csv has fewer than the model's "
                 f"{rounds} rows")
    with open(out / "metrics.csv", "w", newline="") as f:
        csv.writer(f).writerows(rows[:rounds + 1])
    return model, rounds, float(rows[rounds][1])


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__)
    p.add_argument("--env", required=True)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--timesteps", type=int, default=1_000_000)
    p.add_argument("--steps", type=int, required=True, help="T, env steps per update")
    p.add_argument("--hidden", required=True, help="e.g. 64,64")
    p.add_argument("--envs", type=int, default=1, help="envs stepped per update (a fleet's N)")
    p.add_argument("--out", required=True)
    p.add_argument("--checkpoint-every", type=int, default=50, help="updates between resume points")
    p.add_argument("--resume", action="store_true", help="continue from --out's last resume point")
    a = p.parse_args()
    if a.checkpoint_every < 1:
        p.error(f"--checkpoint-every must be at least 1, got {a.checkpoint_every}")
    torch.set_num_threads(1)
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    model, rounds, wall = resume_point(out) if a.resume else (None, 0, 0.0)
    if model is not None and (model.n_envs, model.n_steps) != (a.envs, a.steps):
        sys.exit(f"bench_sb3_trpo: error: {out} ran --envs {model.n_envs} --steps {model.n_steps}; resume it with those")
    hidden = [int(h) for h in a.hidden.split(",")]
    # a resumed run's envs start new episodes, not the first run's again, nor another seed's
    seed = int(np.random.SeedSequence([a.seed, rounds]).generate_state(1)[0] >> 1) if rounds else a.seed
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        # make_vec_env wraps each copy in SB3's Monitor, whose info["episode"] the callback reads
        env = make_vec_env(a.env, n_envs=a.envs, seed=seed) if a.envs > 1 else gym.make(a.env)
    if model is not None:
        model.set_env(env)
        model.set_random_seed(seed)
        print(f"bench_sb3_trpo: resumed {out} after update {rounds} ({model.num_timesteps} steps)", flush=True)
    else:
        model = TRPO("MlpPolicy", env, n_steps=a.steps, gamma=0.99, seed=a.seed, device="cpu", verbose=0,
                     policy_kwargs={"net_arch": {"pi": hidden, "vf": hidden}, "activation_fn": torch.nn.ReLU})
    cb = PerRollout(out, a.checkpoint_every, rounds, wall)
    model.learn(total_timesteps=max(a.timesteps - model.num_timesteps, 0), callback=cb,
                reset_num_timesteps=not rounds)
    cb.file.close()


if __name__ == "__main__":
    main()
