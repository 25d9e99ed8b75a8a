"""Local value function: trained by each agent on its own batches, never transmitted."""
from __future__ import annotations

import math

import numpy as np
import torch
from torch import nn

from .policy import ACTIVATIONS
from .stats import Moments


class Critic:
    """MLP V(s) (float32) fitted to GAE returns with Adam in minibatches, as sb3-contrib's TRPO.

    With ``normalize_targets`` the network learns (return - mean) / std under running
    moments of every return this agent has seen: Hopper's and Humanoid's returns are in
    the hundreds, and an unscaled regression at lr 1e-3 lags the policy by many rounds.
    Init is SB3's: orthogonal, gain sqrt 2 on hidden layers and 1 on the value head.
    """

    def __init__(self, obs_dim: int, hidden: tuple[int, ...], activation: str, lr: float, epochs: int,
                 minibatch: int, seed: int, normalize_targets: bool = True):
        gen = torch.Generator().manual_seed(seed)
        sizes = [obs_dim, *hidden, 1]
        self.layers = nn.ModuleList(nn.Linear(i, o) for i, o in zip(sizes[:-1], sizes[1:]))
        with torch.no_grad():  # seeded init: reproducible across processes
            for k, layer in enumerate(self.layers):
                gain = 1.0 if k == len(self.layers) - 1 else math.sqrt(2.0)
                nn.init.orthogonal_(layer.weight, gain=gain, generator=gen)
                layer.bias.zero_()
        self.act = ACTIVATIONS[activation].torch
        self.opt = torch.optim.Adam(self.layers.parameters(), lr=lr)
        self.epochs, self.minibatch = epochs, minibatch
        self.rng = np.random.default_rng(seed)
        self.normalize = normalize_targets
        self.targets = Moments.empty()

    def _net(self, x: torch.Tensor) -> torch.Tensor:
        for layer in self.layers[:-1]:
            x = self.act(layer(x))
        return self.layers[-1](x).squeeze(-1)

    def _scale(self) -> tuple[float, float]:
        if not self.normalize or self.targets.count == 0:
            return 0.0, 1.0
        return float(self.targets.mean), float(self.targets.std)

    def values(self, obs: np.ndarray) -> np.ndarray:
        mean, std = self._scale()
        with torch.no_grad():
            v = self._net(torch.as_tensor(obs, dtype=torch.float32)).double().numpy()
        return v * std + mean

    def fit(self, obs: np.ndarray, returns: np.ndarray) -> float:
        """Run the configured epochs; return the last epoch's mean squared error (in target units)."""
        self.targets = self.targets.merge(Moments.of(returns))
        mean, std = self._scale()
        x = torch.as_tensor(obs, dtype=torch.float32)
        y = torch.as_tensor((returns - mean) / std, dtype=torch.float32)
        n, loss_sum = len(x), 0.0
        for _ in range(self.epochs):
            perm = torch.from_numpy(self.rng.permutation(n))
            loss_sum, batches = 0.0, 0
            for start in range(0, n, self.minibatch):
                idx = perm[start:start + self.minibatch]
                loss = ((self._net(x[idx]) - y[idx]) ** 2).mean()
                self.opt.zero_grad(set_to_none=True)
                loss.backward()
                self.opt.step()
                loss_sum, batches = loss_sum + loss.item(), batches + 1
            loss_sum /= max(batches, 1)
        return loss_sum


def explained_variance(pred: np.ndarray, target: np.ndarray) -> float:
    """1 - Var[target - pred] / Var[target] (SB3's): 1 is perfect, <= 0 no better than a constant."""
    var = float(np.var(target))
    return float("nan") if var == 0 else 1.0 - float(np.var(target - pred)) / var
