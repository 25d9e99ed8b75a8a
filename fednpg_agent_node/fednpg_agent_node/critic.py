"""Local value function: trained by each agent on its own batches, never transmitted."""
from __future__ import annotations

import math

import numpy as np
import torch

from .policy import ACTIVATIONS
from msgs_adapter.moments import Moments


class Critic:
    """MLP V(s) fitted to GAE returns with Adam in minibatches, on sb3-contrib TRPO's schedule.

    Plain numpy (float64) with a hand-written backward pass: at these sizes torch's per-op
    overhead made the 160 Adam steps a round cost more than the rollout (measured: 115 ms
    on Swimmer, fused Adam 73 ms; this 48 ms, with another run on the other core). Init is SB3's (orthogonal, gain sqrt 2 on
    hidden layers, 1 on the value head, zero biases), drawn with torch's seeded generator.
    With ``normalize_targets`` the network learns (return - mean) / std under running
    moments of every return this agent has seen: Hopper's and Humanoid's returns are in
    the hundreds, and an unscaled regression at lr 1e-3 lags the policy by many rounds.
    """

    BETAS, EPS = (0.9, 0.999), 1e-8  # torch.optim.Adam's defaults

    def __init__(self, obs_dim: int, hidden: tuple[int, ...], activation: str, lr: float, epochs: int,
                 minibatch: int, seed: int, normalize_targets: bool = True):
        gen = torch.Generator().manual_seed(seed)
        sizes = [obs_dim, *hidden, 1]
        self.params: list[np.ndarray] = []
        for k, (i, o) in enumerate(zip(sizes[:-1], sizes[1:])):
            w = torch.empty(o, i, dtype=torch.float64)
            torch.nn.init.orthogonal_(w, gain=1.0 if k == len(sizes) - 2 else math.sqrt(2.0), generator=gen)
            self.params += [w.numpy().T.copy(), np.zeros(o)]   # x @ W + b
        self.act = ACTIVATIONS[activation]
        self.m = [np.zeros_like(p) for p in self.params]
        self.v = [np.zeros_like(p) for p in self.params]
        self.t = 0
        self.lr, self.epochs, self.minibatch = lr, epochs, minibatch
        self.rng = np.random.default_rng(seed)
        self.normalize = normalize_targets
        self.targets = Moments.empty()

    def state(self) -> dict:
        t = self.targets
        return {"params": _indexed(self.params), "m": _indexed(self.m), "v": _indexed(self.v), "t": self.t,
                "rng": self.rng.bit_generator.state,
                "targets": {"count": t.count, "mean": np.asarray(t.mean), "m2": np.asarray(t.m2)}}

    def restore(self, st: dict) -> None:
        for name in ("params", "m", "v"):
            mine = getattr(self, name)
            if len(st[name]) != len(mine) or any(st[name][str(i)].shape != p.shape for i, p in enumerate(mine)):
                raise ValueError(f"critic {name} in the state do not fit this critic's layers")
            setattr(self, name, [st[name][str(i)].copy() for i in range(len(mine))])
        self.t = int(st["t"])
        self.rng.bit_generator.state = st["rng"]
        tg = st["targets"]
        self.targets = Moments(float(tg["count"]), tg["mean"].copy(), tg["m2"].copy())

    def _forward(self, x: np.ndarray) -> tuple[np.ndarray, list[tuple[np.ndarray, np.ndarray]]]:
        """Output and, per hidden layer, (its input, the activation's slope)."""
        cache = []
        for k in range(0, len(self.params) - 2, 2):
            z = x @ self.params[k] + self.params[k + 1]
            h = self.act.numpy(z)
            cache.append((x, self.act.slope(z, h)))
            x = h
        cache.append((x, None))
        return (x @ self.params[-2] + self.params[-1])[:, 0], cache

    def _scale(self) -> tuple[float, float]:
        if not self.normalize or self.targets.count == 0:
            return 0.0, 1.0
        return float(self.targets.mean), float(self.targets.std)

    def values(self, obs: np.ndarray) -> np.ndarray:
        mean, std = self._scale()
        return self._forward(np.asarray(obs, dtype=np.float64))[0] * std + mean

    def fit(self, obs: np.ndarray, returns: np.ndarray) -> float:
        """Run the configured epochs; return the last epoch's mean squared error (in target units)."""
        self.targets = self.targets.merge(Moments.of(returns))
        mean, std = self._scale()
        x, y = np.asarray(obs, dtype=np.float64), (returns - mean) / std
        n, loss_sum = len(x), 0.0
        for _ in range(self.epochs):
            perm = self.rng.permutation(n)
            loss_sum, batches = 0.0, 0
            for start in range(0, n, self.minibatch):
                idx = perm[start:start + self.minibatch]
                loss_sum += self._step(x[idx], y[idx])
                batches += 1
            loss_sum /= max(batches, 1)
        return loss_sum

    def _step(self, x: np.ndarray, y: np.ndarray) -> float:
        """One Adam step on the mean squared error of a minibatch; returns that error."""
        out, cache = self._forward(x)
        err = out - y
        grads: list[np.ndarray] = [np.empty(0)] * len(self.params)
        g = (2.0 / len(y)) * err[:, None]           # d loss / d output
        for layer in range(len(cache) - 1, -1, -1):
            inp, _ = cache[layer]
            grads[2 * layer], grads[2 * layer + 1] = inp.T @ g, g.sum(axis=0)
            if layer:
                g = (g @ self.params[2 * layer].T) * cache[layer - 1][1]
        self.t += 1
        b1, b2 = self.BETAS
        c1, c2 = 1.0 - b1 ** self.t, 1.0 - b2 ** self.t
        for p, gr, m, v in zip(self.params, grads, self.m, self.v):
            m *= b1
            m += (1.0 - b1) * gr
            v *= b2
            v += (1.0 - b2) * gr * gr
            p -= self.lr * (m / c1) / (np.sqrt(v / c2) + self.EPS)
        return float(np.mean(err * err))


def _indexed(arrays: list[np.ndarray]) -> dict[str, np.ndarray]:
    return {str(i): a for i, a in enumerate(arrays)}


def explained_variance(pred: np.ndarray, target: np.ndarray) -> float:
    """1 - Var[target - pred] / Var[target] (SB3's): 1 is perfect, <= 0 no better than a constant."""
    var = float(np.var(target))
    return float("nan") if var == 0 else 1.0 - float(np.var(target - pred)) / var
