"""FedPPO's local step: clipped-surrogate epochs from the broadcast theta.

What is averaged: each agent sends delta_i = theta_i - theta (d floats), the server adds
mean(delta_i). The agent's Adam moments are local and persist across rounds.
"""
from __future__ import annotations

import numpy as np
import torch

from ..policy import GaussianPolicy


class PPOLearner:
    def __init__(self, policy: GaussianPolicy, d: int, lr: float, clip: float, epochs: int,
                 minibatch: int, seed: int, max_grad_norm: float = 0.5):
        self.policy = policy
        self.param = torch.zeros(d, dtype=torch.float64, requires_grad=True)
        self.opt = torch.optim.Adam([self.param], lr=lr)
        self.clip, self.epochs, self.minibatch = clip, epochs, minibatch
        self.max_grad_norm = max_grad_norm
        self.rng = np.random.default_rng(seed)

    def state(self) -> dict:
        """Adam's moments and step count, and the minibatch stream (theta comes with each broadcast)."""
        adam = {str(k): {n: (v.numpy().copy() if v.ndim else float(v)) for n, v in s.items()}
                for k, s in self.opt.state_dict()["state"].items()}
        return {"adam": adam, "rng": self.rng.bit_generator.state}

    def restore(self, st: dict) -> None:
        adam = {int(k): {n: torch.tensor(v) if isinstance(v, float) else torch.from_numpy(v.copy())
                         for n, v in s.items()} for k, s in st["adam"].items()}
        self.opt.load_state_dict({"state": adam, "param_groups": self.opt.state_dict()["param_groups"]})
        self.rng.bit_generator.state = st["rng"]

    def delta(self, theta: np.ndarray, obs: torch.Tensor, act: torch.Tensor, adv: torch.Tensor) -> np.ndarray:
        with torch.no_grad():
            self.param.copy_(torch.from_numpy(theta))
            logp_old = self.policy.log_prob(self.param, obs, act)
        n = len(obs)
        for _ in range(self.epochs):
            perm = torch.from_numpy(self.rng.permutation(n))
            for start in range(0, n, self.minibatch):
                idx = perm[start:start + self.minibatch]
                a = adv[idx]
                a = (a - a.mean()) / (a.std() + 1e-8) if len(idx) > 1 else a
                ratio = torch.exp(self.policy.log_prob(self.param, obs[idx], act[idx]) - logp_old[idx])
                loss = -torch.min(ratio * a, ratio.clamp(1 - self.clip, 1 + self.clip) * a).mean()
                self.opt.zero_grad(set_to_none=True)
                loss.backward()
                torch.nn.utils.clip_grad_norm_([self.param], self.max_grad_norm)
                self.opt.step()
        return self.param.detach().numpy() - theta
