"""What a run's own metrics say about its steps, for reports: the evidence of a sound
trust region (or of a divergence) that the reward alone shows too late."""
from __future__ import annotations

import math

import numpy as np

FINAL_SHARE = 0.1  # "final": the mean over the last 10% of rounds


def final(values: np.ndarray) -> float:
    """Mean over the last 10% of rounds (NaN rounds, with no episode ended, ignored)."""
    tail = values[-max(1, int(round(FINAL_SHARE * len(values)))):]
    return float(np.nanmean(tail)) if np.isfinite(tail).any() else math.nan


def step_diagnostics(metrics: list[dict[str, np.ndarray]], delta: float) -> dict[str, float]:
    """Over every round of every run: the share of measured steps with KL <= 1.5 delta, the
    largest KL, the line search's mean tries and its share of rounds with no step kept, the
    critic's final explained variance, the final ||theta|| and policy std (None if a run has
    none: older runs did not record it). Empty for runs without them."""
    if not metrics or "kl" not in metrics[0] or "kl_round" not in metrics[0]:
        return {}
    kl = np.concatenate([m["kl"][np.isfinite(m["kl"])] for m in metrics])
    std = [m["policy_std"][-1] for m in metrics if "policy_std" in m and np.isfinite(m["policy_std"][-1])]
    out = {"kl_within_1.5delta": float(np.mean(kl <= 1.5 * delta)) if kl.size else math.nan,
           "kl_max": float(kl.max()) if kl.size else math.nan,
           "ls_tries_mean": float(np.mean(np.concatenate([m["ls_tries"] for m in metrics]))),
           "no_step_share": float(np.mean(np.concatenate([m["ls_fraction"] == 0 for m in metrics]))),
           "explained_variance_final": float(np.nanmean([final(m["explained_variance"]) for m in metrics])),
           "theta_norm_final": float(np.mean([m["theta_norm"][-1] for m in metrics])),
           "policy_std_final": float(np.mean(std)) if len(std) == len(metrics) else math.nan}
    return {k: (v if math.isfinite(v) else None) for k, v in out.items()}
