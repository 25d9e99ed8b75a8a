"""The numpy critic: its hand-written backward pass is torch's gradient, and it fits."""
from __future__ import annotations

import numpy as np
import pytest
import torch

from fednpg_agent_node.critic import Critic, explained_variance


@pytest.mark.parametrize("activation", ["relu", "tanh"])
def test_first_adam_step_follows_torchs_gradient(activation):
    """Adam's first step is -lr * g / (|g| + eps): it exposes the sign and the zeros of g."""
    rng = np.random.default_rng(1)
    critic = Critic(4, (5, 5), activation, 1e-3, 1, 16, seed=1)
    x, y = rng.standard_normal((16, 4)), rng.standard_normal(16)
    ps = [torch.tensor(p, requires_grad=True) for p in critic.params]
    h = torch.tensor(x)
    for k in range(0, len(ps) - 2, 2):
        h = getattr(torch, activation)(h @ ps[k] + ps[k + 1])
    (((h @ ps[-2] + ps[-1])[:, 0] - torch.tensor(y)) ** 2).mean().backward()
    before = [p.copy() for p in critic.params]
    critic._step(x, y)
    for b, p, pt in zip(before, critic.params, ps):
        g = pt.grad.numpy()
        assert np.allclose((b - p) / 1e-3, g / (np.abs(g) + 1e-8), atol=1e-4)


def test_fits_returns_in_the_hundreds():
    rng = np.random.default_rng(0)
    obs = rng.standard_normal((1024, 6))
    ret = 300 + 50 * np.sin(obs[:, 0]) + 20 * obs[:, 1] ** 2
    critic = Critic(6, (32, 32), "relu", 1e-3, 10, 128, seed=0)
    assert explained_variance(critic.values(obs), ret) < 0.1
    for _ in range(5):
        critic.fit(obs, ret)
    assert explained_variance(critic.values(obs), ret) > 0.9
