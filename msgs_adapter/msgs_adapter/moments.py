"""Running mean and variance as (count, mean, M2), mergeable across agents.

The parallel-variance formula (Chan et al.) is what SB3's RunningMeanStd.combine and
baselines' MPI running mean use: merging the moments of two sample sets gives exactly the
moments of their union, so the merge order only changes rounding.

On the wire (a message's ``stats`` block, federated observation normalisation) the
moments of k-dimensional samples are the 1 + 2k floats ``count, mean..., M2...``.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass
class Moments:
    count: float
    mean: np.ndarray
    m2: np.ndarray       # sum of squared deviations from the mean

    @classmethod
    def empty(cls, shape: tuple[int, ...] = ()) -> "Moments":
        return cls(0.0, np.zeros(shape), np.zeros(shape))

    @classmethod
    def of(cls, x: np.ndarray) -> "Moments":
        """Moments of the samples along axis 0."""
        mean = x.mean(axis=0)
        return cls(float(len(x)), mean, ((x - mean) ** 2).sum(axis=0))

    @classmethod
    def from_vector(cls, v: np.ndarray) -> "Moments":
        """Inverse of ``vector``; ValueError (one line) for a block no sample set can have."""
        v = np.asarray(v, dtype=np.float64)
        if v.ndim != 1 or v.size < 3 or v.size % 2 == 0:
            raise ValueError(f"moments need 1 + 2k values (count, mean, M2), got {v.size}")
        if not np.isfinite(v).all():
            raise ValueError("moments must be finite")
        k = (v.size - 1) // 2
        count, mean, m2 = float(v[0]), v[1:1 + k].copy(), v[1 + k:].copy()
        if not (count >= 0 and count == int(count)) or (m2 < 0).any():
            raise ValueError(f"moments with count {count:g} and M2 min {m2.min():g}: count must be a whole "
                             f"number >= 0 and M2 >= 0")
        return cls(count, mean, m2)

    def vector(self) -> np.ndarray:
        return np.concatenate([[self.count], np.ravel(self.mean), np.ravel(self.m2)])

    def merge(self, other: "Moments") -> "Moments":
        n = self.count + other.count
        if n == 0:
            return Moments(0.0, self.mean.copy(), self.m2.copy())
        delta = other.mean - self.mean
        mean = self.mean + delta * (other.count / n)
        m2 = self.m2 + other.m2 + delta * delta * (self.count * other.count / n)
        return Moments(n, mean, m2)

    @property
    def std(self) -> np.ndarray:
        var = self.m2 / self.count if self.count > 0 else np.ones_like(self.m2)
        return np.sqrt(var + 1e-8)
