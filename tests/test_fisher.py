"""The matrix-free Fisher and CG against independent computations."""
from __future__ import annotations

import numpy as np
import pytest
import torch

from fednpg_agent_node.linalg import FisherOperator
from fednpg_agent_node.policy import GaussianPolicy, PolicySpec
from fednpg_server_node.cg import CGIteration, conjugate_gradient


@pytest.fixture
def tiny():
    spec = PolicySpec(obs_dim=3, act_dim=2, hidden=(5, 4))
    rng = np.random.default_rng(0)
    theta = rng.standard_normal(spec.d) * 0.5
    theta[-2:] = [-0.3, 0.4]  # unequal stds, so the 1/sigma^2 weighting is exercised
    obs = rng.standard_normal((11, 3))
    return GaussianPolicy(spec), theta, obs


def kl_hessian(policy, theta, obs):
    """torch's own Hessian of the mean KL at theta_old = theta (the Fisher)."""
    th0, o = torch.from_numpy(theta), torch.from_numpy(obs)
    return torch.autograd.functional.hessian(lambda t: policy.kl(th0, t, o), th0.clone()).numpy()


def test_fvp_matches_kl_hessian(tiny):
    policy, theta, obs = tiny
    h = kl_hessian(policy, theta, obs)
    fvp = FisherOperator(policy, theta, obs, damping=0.0)
    rng = np.random.default_rng(1)
    for _ in range(3):
        v = rng.standard_normal(theta.size)
        assert np.allclose(fvp(v), h @ v, rtol=1e-10, atol=1e-12)
    assert np.allclose(fvp.dense(), h, rtol=1e-10, atol=1e-12)


def test_damping_adds_identity(tiny):
    policy, theta, obs = tiny
    v = np.random.default_rng(2).standard_normal(theta.size)
    plain = FisherOperator(policy, theta, obs)(v)
    assert np.allclose(FisherOperator(policy, theta, obs, damping=0.5)(v), plain + 0.5 * v)


def test_jacobian_matches_torch(tiny):
    policy, theta, obs = tiny
    fvp = FisherOperator(policy, theta, obs)
    jac = torch.func.jacrev(lambda t: policy.mean(t, torch.from_numpy(obs)))(torch.from_numpy(theta)).numpy()
    for a in range(2):
        assert np.allclose(fvp.jacobian(a), jac[:, a, :], atol=1e-12)


def test_numpy_forward_matches_torch(tiny):
    policy, theta, obs = tiny
    t = policy.mean(torch.from_numpy(theta), torch.from_numpy(obs)).numpy()
    n = np.vstack([policy.numpy_mean(theta, o) for o in obs])
    assert np.allclose(t, n, atol=1e-14)


def test_cg_matches_direct_solve():
    rng = np.random.default_rng(4)
    a = rng.standard_normal((30, 30))
    a = a @ a.T + 0.5 * np.eye(30)
    b = rng.standard_normal(30)
    cg = conjugate_gradient(lambda v: a @ v, b, iters=200, tol=1e-26)
    assert np.allclose(cg.x, np.linalg.solve(a, b), rtol=1e-8, atol=1e-10)
    warm = conjugate_gradient(lambda v: a @ v, b, x0=cg.x + 1e-3, iters=200, tol=1e-26)
    assert np.allclose(warm.x, cg.x, atol=1e-9)


def test_cg_warm_start_from_solution_needs_no_iteration():
    a = np.diag([1.0, 2.0, 3.0])
    b = np.array([1.0, 1.0, 1.0])
    x = np.linalg.solve(a, b)
    assert conjugate_gradient(lambda v: a @ v, b, x0=x, iters=10, tol=1e-20).iterations == 0


def test_cg_stops_on_indefinite_operator():
    a = np.diag([1.0, -1.0])
    cg = CGIteration(np.array([1.0, 1.0]), iters=10)
    while (p := cg.direction()) is not None:
        cg.feed(a @ p)
    assert cg.broken and np.isfinite(cg.x).all()
