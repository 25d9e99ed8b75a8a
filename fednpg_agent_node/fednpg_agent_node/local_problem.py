"""What one agent's batch defines: g_i, the KL Hessian H_i, and the surrogate and KL along a line."""
from __future__ import annotations

import numpy as np
import torch

from .linalg import FisherOperator
from .policy import GaussianPolicy


class LocalProblem:
    """The batch's quantities at theta. Advantages are already normalised if configured."""

    def __init__(self, policy: GaussianPolicy, theta: np.ndarray, obs: np.ndarray,
                 act: np.ndarray, adv: np.ndarray, damping: float):
        self.policy = policy
        self.theta = theta.copy()
        self.obs = torch.from_numpy(np.ascontiguousarray(obs))
        self.act = torch.from_numpy(np.ascontiguousarray(act))
        self.adv = torch.from_numpy(np.ascontiguousarray(adv))
        self.damping = damping
        self._fisher: FisherOperator | None = None

    def gradient(self) -> np.ndarray:
        """g_i = mean_t grad log pi(a_t|s_t) A_t (per-sample mean, as in TRPO/SB3)."""
        th = torch.from_numpy(self.theta).requires_grad_(True)
        surrogate = (self.policy.log_prob(th, self.obs, self.act) * self.adv).mean()
        (g,) = torch.autograd.grad(surrogate, th)
        return g.numpy()

    @property
    def fisher(self) -> FisherOperator:
        """v -> (H_i + damping I) v; built on first use, reused by every CG iteration."""
        if self._fisher is None:
            self._fisher = FisherOperator(self.policy, self.theta, self.obs.numpy(), self.damping)
        return self._fisher

    def curvature(self, v: np.ndarray) -> float:
        """v^T (H_i + damping I) v: the KL's quadratic model along v, as TRPO sizes its step."""
        return float(v @ self.fisher(v))

    def line(self, v: np.ndarray, steps: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Surrogate gain and mean KL(pi_theta || pi_theta+s v) on this batch, for each s in ``steps``.

        The gain is mean_t (ratio_t - 1) A_t, TRPO's importance-sampled improvement of the
        surrogate over theta (where it is mean_t A_t). In numpy, as the rollouts: ten
        candidates cost less than one critic epoch. A step so long that the ratio overflows
        is reported as one no rule accepts (gain -1e300, KL 1e300), never as NaN.
        """
        pol, a_dim = self.policy, self.policy.spec.act_dim
        obs, act, adv = self.obs.numpy(), self.act.numpy(), self.adv.numpy()
        mu0, ls0 = self.fisher.mean, self.theta[-a_dim:]
        logp0 = pol.numpy_log_prob(mu0, ls0, act)
        gains, kls = np.empty(len(steps)), np.empty(len(steps))
        with np.errstate(over="ignore", invalid="ignore", divide="ignore"):
            for j, s in enumerate(steps):
                cand = self.theta + float(s) * v
                mu, ls = pol.numpy_mean(cand, obs), cand[-a_dim:]
                gains[j] = float(((np.exp(pol.numpy_log_prob(mu, ls, act) - logp0) - 1.0) * adv).mean())
                kls[j] = pol.numpy_kl(mu0, ls0, mu, ls)
        bad = ~(np.isfinite(gains) & np.isfinite(kls))
        gains[bad], kls[bad] = -1e300, 1e300
        return gains, kls

    def kl_to(self, theta_new: np.ndarray) -> float:
        """Measured mean KL(pi_theta || pi_theta_new) on this batch's states."""
        with torch.no_grad():
            return float(self.policy.kl(torch.from_numpy(self.theta), torch.from_numpy(theta_new), self.obs))

    def saturation(self) -> float:
        """Share of action-mean outputs with |tanh| > 0.99 (NaN for a linear mean)."""
        if self.policy.spec.output != "tanh":
            return float("nan")
        return float(np.mean(np.abs(self.fisher.mean) > 0.99))
