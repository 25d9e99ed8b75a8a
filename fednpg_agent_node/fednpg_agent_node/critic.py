"""Local value function: trained by each agent on its own batches, never transmitted."""
from __future__ import annotations

import numpy as np
import torch
from torch import nn


class Critic:
    """MLP V(s) (tanh, float32) fitted to GAE returns with Adam in minibatches."""

    def __init__(self, obs_dim: int, hidden: tuple[int, ...], lr: float, epochs: int,
                 minibatch: int, seed: int):
        gen = torch.Generator().manual_seed(seed)
        layers: list[nn.Module] = []
        sizes = [obs_dim, *hidden]
        for i, o in zip(sizes[:-1], sizes[1:]):
            layers += [nn.Linear(i, o), nn.Tanh()]
        layers.append(nn.Linear(sizes[-1], 1))
        self.net = nn.Sequential(*layers)
        with torch.no_grad():
            for p in self.net.parameters():  # seeded re-init: reproducible across processes
                p.uniform_(-1.0, 1.0, generator=gen).mul_(1.0 / np.sqrt(max(p.shape[-1], 1)))
        self.opt = torch.optim.Adam(self.net.parameters(), lr=lr)
        self.epochs, self.minibatch = epochs, minibatch
        self.rng = np.random.default_rng(seed)

    def values(self, obs: np.ndarray) -> np.ndarray:
        with torch.no_grad():
            return self.net(torch.as_tensor(obs, dtype=torch.float32)).squeeze(-1).double().numpy()

    def fit(self, obs: np.ndarray, returns: np.ndarray) -> float:
        """Run the configured epochs; return the last epoch's mean squared error."""
        x = torch.as_tensor(obs, dtype=torch.float32)
        y = torch.as_tensor(returns, dtype=torch.float32)
        n, loss_sum = len(x), 0.0
        for _ in range(self.epochs):
            perm = torch.from_numpy(self.rng.permutation(n))
            loss_sum, batches = 0.0, 0
            for start in range(0, n, self.minibatch):
                idx = perm[start:start + self.minibatch]
                loss = ((self.net(x[idx]).squeeze(-1) - y[idx]) ** 2).mean()
                self.opt.zero_grad(set_to_none=True)
                loss.backward()
                self.opt.step()
                loss_sum, batches = loss_sum + loss.item(), batches + 1
            loss_sum /= max(batches, 1)
        return loss_sum
