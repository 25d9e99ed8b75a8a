"""The agent's half of the line search: the curvature and the line it reports must agree
with the KL they model, and never be NaN."""
from __future__ import annotations

import numpy as np
import pytest

from fednpg_agent_node.local_problem import LocalProblem
from fednpg_agent_node.policy import GaussianPolicy, PolicySpec


@pytest.fixture(params=["linear", "tanh"])
def problem(request):
    spec = PolicySpec(5, 2, (8, 8), output=request.param)
    rng = np.random.default_rng(0)
    theta = spec.init_theta(0) + 0.1 * rng.standard_normal(spec.d)
    obs, act = rng.standard_normal((64, 5)), rng.standard_normal((64, 2))
    adv = rng.standard_normal(64)
    return LocalProblem(GaussianPolicy(spec), theta, obs, act, (adv - adv.mean()) / adv.std(), damping=0.0)


def test_the_line_is_the_quadratic_model_for_short_steps(problem):
    rng = np.random.default_rng(1)
    v = rng.standard_normal(problem.theta.size)
    g, c = problem.gradient(), problem.curvature(v)
    s = np.array([0.0, 1e-4, 2e-4])
    gains, kls = problem.line(v, s)
    assert gains[0] == 0.0 and kls[0] == 0.0
    assert gains[1:] == pytest.approx(s[1:] * (g @ v), rel=1e-2)       # d gain / ds = g^T v
    assert kls[1:] == pytest.approx(0.5 * s[1:] ** 2 * c, rel=1e-2)     # KL ~ s^2 v^T H v / 2


def test_a_step_so_long_it_overflows_is_reported_as_unacceptable(problem):
    v = np.full(problem.theta.size, -1.0)  # log-std -> -1e6: the ratio and the KL overflow
    gains, kls = problem.line(v, np.array([1e6, 1e-3]))
    assert np.isfinite(gains).all() and np.isfinite(kls).all()
    assert gains[0] == -1e300 and kls[0] == 1e300 and kls[1] < 1.0
