"""What one agent's batch defines: the policy gradient g_i, the KL Hessian H_i, the KL."""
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

    def kl_to(self, theta_new: np.ndarray) -> float:
        """Measured mean KL(pi_theta || pi_theta_new) on this batch's states."""
        with torch.no_grad():
            return float(self.policy.kl(torch.from_numpy(self.theta), torch.from_numpy(theta_new), self.obs))

    def release(self) -> None:
        """Drop the cached activations (memory) once the round's solve is done."""
        self._fisher = None
