"""The Fisher (KL Hessian) operator, matrix-free.

H_i is only ever applied to vectors: CG needs nothing else, and d x d matrices are out
of reach for the paper's Humanoid policy (d = 727,074).
"""
from __future__ import annotations

import numpy as np

from .policy import GaussianPolicy


class FisherOperator:
    """v -> (H + damping I) v, H the Hessian of the mean KL at theta over a batch of states.

    For a Gaussian with state-independent log-std, H = E_s[J^T diag(1/sigma^2) J] on the
    mean network plus 2 I on the log-std block (cross terms vanish at theta_old). J v is a
    hand-written forward-mode pass and J^T u a backward pass through activations cached
    once per batch: plain numpy matmuls, about 5x faster than torch double backprop at
    Swimmer size. tests/test_fisher.py holds it to torch's Hessian of the KL.
    """

    def __init__(self, policy: GaussianPolicy, theta: np.ndarray, obs: np.ndarray, damping: float = 0.0):
        self.policy, self.damping = policy, damping
        self.theta, self.obs = theta, np.asarray(obs, dtype=np.float64)
        self.slices, self.shapes = policy.spec.slices(), policy.spec.layer_shapes
        self.act_dim = policy.spec.act_dim
        self.weights = [theta[ws].reshape(o, i) for (ws, _), (o, i) in zip(self.slices, self.shapes)]
        # forward pass, keeping each layer's input and the derivative of its activation
        self.inputs, self.gates = [], []
        x = self.obs
        for (_, bs), w, act in zip(self.slices, self.weights, policy.spec.activations):
            self.inputs.append(x)
            z = x @ w.T + theta[bs]
            x = act.numpy(z)
            self.gates.append(act.slope(z, x))
        self.mean = x
        self.weight = np.exp(-2.0 * theta[-self.act_dim:]) / len(self.obs)

    def jvp(self, v: np.ndarray) -> np.ndarray:
        """J v: the change of the batch's action means along v, shape (B, act_dim)."""
        dx = None
        for (ws, bs), w, x, gate, (o, i) in zip(self.slices, self.weights, self.inputs, self.gates, self.shapes):
            dz = x @ v[ws].reshape(o, i).T + v[bs]
            if dx is not None:
                dz += dx @ w.T
            dx = dz * gate
        return dx

    def vjp(self, u: np.ndarray) -> np.ndarray:
        """J^T u for u of shape (B, act_dim); the log-std entries are zero."""
        out = np.zeros_like(self.theta)
        gz = u * self.gates[-1]
        for k in range(len(self.weights) - 1, -1, -1):
            ws, bs = self.slices[k]
            out[ws] = (gz.T @ self.inputs[k]).ravel()
            out[bs] = gz.sum(axis=0)
            if k:
                gz = (gz @ self.weights[k]) * self.gates[k - 1]
        return out

    def __call__(self, v: np.ndarray) -> np.ndarray:
        hv = self.vjp(self.jvp(v) * self.weight)
        hv[-self.act_dim:] += 2.0 * v[-self.act_dim:]
        if self.damping:
            hv += self.damping * v
        return hv

    def jacobian(self, out_dim: int) -> np.ndarray:
        """Per-state gradients of action-mean ``out_dim``: the (B, d) block of J."""
        jac = np.zeros((len(self.obs), self.theta.size))
        gz = np.zeros((len(self.obs), self.act_dim))
        gz[:, out_dim] = self.gates[-1][:, out_dim]
        for k in range(len(self.weights) - 1, -1, -1):
            ws, bs = self.slices[k]
            jac[:, ws] = (gz[:, :, None] * self.inputs[k][:, None, :]).reshape(len(gz), -1)
            jac[:, bs] = gz
            if k:
                gz = (gz @ self.weights[k]) * self.gates[k - 1]
        return jac

    def dense(self) -> np.ndarray:
        """The explicit d x d matrix (standard FedNPG baseline, small d only)."""
        h = np.zeros((self.theta.size, self.theta.size))
        for a in range(self.act_dim):
            jac = self.jacobian(a)
            h += self.weight[a] * (jac.T @ jac)
        idx = np.arange(self.theta.size - self.act_dim, self.theta.size)
        h[idx, idx] += 2.0
        if self.damping:
            h[np.diag_indices_from(h)] += self.damping
        return h
