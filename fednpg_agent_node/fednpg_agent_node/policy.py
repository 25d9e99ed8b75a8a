"""Gaussian MLP policy whose parameters are one flat float64 vector theta.

The layers are views into theta, so the gradient and Fisher-vector products come out
flat (what goes on the wire) with no flatten/unflatten copies, and a numpy twin of the
forward pass keeps per-step rollout overhead far below MuJoCo's cost.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Callable

import numpy as np
import torch

from msgs_adapter.checks import one_of

LOG_2PI = math.log(2.0 * math.pi)


@dataclass(frozen=True)
class Activation:
    """One activation, written once for every place that needs it: the torch forward pass
    (policy and critic), the numpy rollout twin, the Fisher operator's derivative, and the
    nn.Module layer of an exported policy (``fednpg export``)."""

    torch: Callable[[torch.Tensor], torch.Tensor]
    numpy: Callable[[np.ndarray], np.ndarray]
    slope: Callable[[np.ndarray, np.ndarray], np.ndarray]  # d act / dz, from z and act(z)
    module: type[torch.nn.Module]


ACTIVATIONS: dict[str, Activation] = {
    "relu": Activation(torch.relu, lambda z: np.maximum(z, 0.0), lambda z, x: (z > 0).astype(np.float64),
                       torch.nn.ReLU),
    "tanh": Activation(torch.tanh, np.tanh, lambda z, x: 1.0 - x * x, torch.nn.Tanh),
    "linear": Activation(lambda z: z, lambda z: z, lambda z, x: np.ones_like(z), torch.nn.Identity),
}
MEAN_OUTPUTS = ("linear", "tanh")


@dataclass(frozen=True)
class PolicySpec:
    """Shapes of the MLP: obs_dim -> hidden... -> act_dim, plus a state-independent log_std.

    ``activation`` is the hidden layers' (the paper's ReLU); ``output`` is the mean's
    output function (docs/algorithm.md: linear by default, tanh as the paper may mean).
    """

    obs_dim: int
    act_dim: int
    hidden: tuple[int, ...]
    activation: str = "relu"
    output: str = "linear"

    def __post_init__(self) -> None:
        one_of("activation", self.activation, tuple(ACTIVATIONS))
        one_of("mean_output", self.output, MEAN_OUTPUTS)

    @property
    def activations(self) -> list[Activation]:
        """Per layer: the hidden activation, then the mean's output function."""
        return [ACTIVATIONS[self.activation]] * len(self.hidden) + [ACTIVATIONS[self.output]]

    @property
    def layer_shapes(self) -> list[tuple[int, int]]:
        sizes = [self.obs_dim, *self.hidden, self.act_dim]
        return [(sizes[i + 1], sizes[i]) for i in range(len(sizes) - 1)]

    @property
    def d(self) -> int:
        return sum(o * i + o for o, i in self.layer_shapes) + self.act_dim

    def slices(self) -> list[tuple[slice, slice]]:
        """(weight, bias) slices of theta per layer; log_std is the last act_dim entries."""
        out, pos = [], 0
        for o, i in self.layer_shapes:
            w = slice(pos, pos + o * i)
            pos += o * i
            b = slice(pos, pos + o)
            pos += o
            out.append((w, b))
        return out

    def init_theta(self, seed: int) -> np.ndarray:
        """Orthogonal init (gain sqrt 2 hidden, 0.01 output), zero biases, log_std = 0.

        Single-threaded: torch's QR rounds differently with more threads, and every
        process that makes theta^0 must make the same one.
        """
        threads = torch.get_num_threads()
        torch.set_num_threads(1)
        try:
            return self._orthogonal(seed)
        finally:
            torch.set_num_threads(threads)

    def _orthogonal(self, seed: int) -> np.ndarray:
        gen = torch.Generator().manual_seed(seed)
        theta = np.zeros(self.d)
        shapes = self.layer_shapes
        for k, ((o, i), (ws, _)) in enumerate(zip(shapes, self.slices())):
            w = torch.empty(o, i, dtype=torch.float64)
            torch.nn.init.orthogonal_(w, gain=0.01 if k == len(shapes) - 1 else math.sqrt(2), generator=gen)
            theta[ws] = w.numpy().ravel()
        return theta


class GaussianPolicy:
    """Forward passes of pi_theta in torch (batched, differentiable) and numpy (one step)."""

    def __init__(self, spec: PolicySpec):
        self.spec = spec
        self._slices = spec.slices()
        self._shapes = spec.layer_shapes
        self._acts = spec.activations

    # ---- torch, differentiable w.r.t. the flat theta -------------------------------
    def mean(self, theta: torch.Tensor, obs: torch.Tensor) -> torch.Tensor:
        x = obs
        for (ws, bs), (o, i), act in zip(self._slices, self._shapes, self._acts):
            x = act.torch(torch.addmm(theta[bs], x, theta[ws].view(o, i).t()))
        return x

    def log_std(self, theta: torch.Tensor) -> torch.Tensor:
        return theta[-self.spec.act_dim:]

    def log_prob(self, theta: torch.Tensor, obs: torch.Tensor, act: torch.Tensor) -> torch.Tensor:
        mu, log_std = self.mean(theta, obs), self.log_std(theta)
        z = (act - mu) * torch.exp(-log_std)
        return -0.5 * (z * z).sum(-1) - log_std.sum() - 0.5 * self.spec.act_dim * LOG_2PI

    def kl(self, theta_old: torch.Tensor, theta: torch.Tensor, obs: torch.Tensor) -> torch.Tensor:
        """Mean over states of KL(pi_old(.|s) || pi_theta(.|s))."""
        with torch.no_grad():
            mu0, ls0 = self.mean(theta_old, obs), self.log_std(theta_old)
        mu, ls = self.mean(theta, obs), self.log_std(theta)
        var0, var = torch.exp(2 * ls0), torch.exp(2 * ls)
        per_dim = ls - ls0 + (var0 + (mu0 - mu) ** 2) / (2 * var) - 0.5
        return per_dim.sum(-1).mean()

    # ---- numpy: one observation (rollouts) or a batch (the line search) ------------------
    def numpy_log_prob(self, mu: np.ndarray, log_std: np.ndarray, act: np.ndarray) -> np.ndarray:
        """log pi(a|s) per row, up to the constant -act_dim log(2 pi) / 2 (it cancels in ratios)."""
        return -0.5 * (((act - mu) * np.exp(-log_std)) ** 2).sum(axis=-1) - log_std.sum()

    def numpy_kl(self, mu0: np.ndarray, ls0: np.ndarray, mu: np.ndarray, ls: np.ndarray) -> float:
        """Mean over rows of KL(N(mu0, e^ls0) || N(mu, e^ls)), as ``kl``."""
        per_dim = ls - ls0 + (np.exp(2 * ls0) + (mu0 - mu) ** 2) / (2 * np.exp(2 * ls)) - 0.5
        return float(per_dim.sum(axis=-1).mean())

    def numpy_mean(self, theta: np.ndarray, obs: np.ndarray) -> np.ndarray:
        """Action mean(s) for one observation (obs_dim,) or a batch (B, obs_dim)."""
        x = obs
        for (ws, bs), (o, i), act in zip(self._slices, self._shapes, self._acts):
            w = theta[ws].reshape(o, i)
            x = act.numpy((w @ x if x.ndim == 1 else x @ w.T) + theta[bs])
        return x
