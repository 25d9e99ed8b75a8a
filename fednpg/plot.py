"""Paper-style PNGs: reward curves (mean and 95% band over seeds) and per-agent uplink."""
from __future__ import annotations

import csv
import json
import warnings
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from msgs_adapter.checks import ConfigError  # noqa: E402

from .runs import read_config  # noqa: E402


def read_metrics(run: Path) -> dict[str, np.ndarray]:
    """metrics.csv as float columns (empty cells are NaN)."""
    with open(run / "metrics.csv") as f:
        rows = list(csv.DictReader(f))
    if not rows:
        raise ConfigError(f"{run}/metrics.csv has no rounds yet")
    cols = {}
    for key in rows[0]:
        try:
            cols[key] = np.array([float(r[key]) if r[key] != "" else np.nan for r in rows])
        except ValueError:
            continue  # text columns (skipped)
    return cols


def group_runs(runs: list[Path]) -> dict[str, list[Path]]:
    """Runs with identical settings but the seed are one curve, labelled by what differs."""
    configs = {r: read_config(r).comparable() for r in runs}
    keys = sorted({k for c in configs.values() for k in c})
    differing = [k for k in keys if len({json.dumps(c.get(k)) for c in configs.values()}) > 1]
    groups: dict[str, list[Path]] = {}
    for run, c in configs.items():
        label = " ".join(f"{k}={c[k]}" for k in differing) or f"{c['algo']} N={c['agents']}"
        groups.setdefault(label, []).append(run)
    return groups


# Student's t 97.5% quantiles for 1..30 degrees of freedom: with 3 seeds the 95% interval of
# the mean is 4.30 standard errors wide each side, not 1.96.
T975 = (12.706, 4.303, 3.182, 2.776, 2.571, 2.447, 2.365, 2.306, 2.262, 2.228, 2.201, 2.179, 2.160, 2.145,
        2.131, 2.120, 2.110, 2.101, 2.093, 2.086, 2.080, 2.074, 2.069, 2.064, 2.060, 2.056, 2.052, 2.048,
        2.045, 2.042)


def t975(n: int) -> float:
    """The t quantile for a 95% interval of a mean of ``n`` samples (normal beyond 31)."""
    return T975[n - 2] if 2 <= n <= len(T975) + 1 else 1.96


def band(curves: list[np.ndarray]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Mean and 95% t-interval of the mean over seeds, on the shortest common length."""
    n = min(len(c) for c in curves)
    stack = np.vstack([c[:n] for c in curves])
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # rounds where no run finished an episode
        mean = np.nanmean(stack, axis=0)
    if len(curves) < 2:
        return mean, mean, mean
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        half = t975(len(curves)) * np.nanstd(stack, axis=0, ddof=1) / np.sqrt(len(curves))
    return mean, mean - half, mean + half


def _filled(ret: np.ndarray) -> np.ndarray:
    """Carry the last return over rounds in which no episode finished."""
    out = ret.copy()
    for i in range(1, len(out)):
        if np.isnan(out[i]):
            out[i] = out[i - 1]
    return out


def smooth(x: np.ndarray, window: int = 20) -> np.ndarray:
    """Trailing mean over ``window`` rounds, NaN rounds (no episode ended) left out (the
    reward plots fill them with the last return first): Hopper's batches end one or two
    episodes each."""
    ok = np.isfinite(x)
    c = np.cumsum(np.insert(np.where(ok, x, 0.0), 0, 0.0))
    k = np.cumsum(np.insert(ok, 0, False).astype(float))
    lo = np.maximum(np.arange(len(x)) + 1 - window, 0)
    hi = np.arange(1, len(x) + 1)
    with np.errstate(invalid="ignore", divide="ignore"):
        return (c[hi] - c[lo]) / (k[hi] - k[lo])


def reward_curve(metrics: dict[str, np.ndarray], window: int = 20) -> np.ndarray:
    """A run's rewards as the reward plots draw them: the last return carried over rounds
    without a finished episode, then the trailing mean over ``window`` rounds."""
    return smooth(_filled(metrics["mean_return"]), window)


def smoothing_window(rounds: int) -> int:
    """2% of a run's rounds (20 of 1,000): one batch's return is noisy enough that a band of
    per-round values over two or three seeds hides the curves; a short run is left as it is."""
    return max(1, rounds // 50)


def plot_runs(runs: list[Path], out: Path | None = None) -> list[Path]:
    for run in runs:
        if not (run / "metrics.csv").is_file() or not (run / "config.yaml").is_file():
            raise ConfigError(f"{run} is not a run directory (it needs metrics.csv and config.yaml)")
    out = out or runs[0] / "plots"
    out.mkdir(parents=True, exist_ok=True)
    groups = group_runs(runs)
    fig_r, ax_r = plt.subplots(figsize=(6.4, 4.2))
    fig_c, ax_c = plt.subplots(figsize=(6.4, 4.2))
    read = {r: read_metrics(r) for r in runs}  # once: the window needs every run's length
    window = smoothing_window(max(len(m["round"]) for m in read.values()))
    for label, members in groups.items():
        metrics = [read[r] for r in members]
        rounds = metrics[0]["round"]
        mean, lo, hi = band([reward_curve(m, window) for m in metrics])
        x = rounds[:len(mean)]
        line, = ax_r.plot(x, mean, label=f"{label} ({len(members)} seed{'s' * (len(members) > 1)})")
        ax_r.fill_between(x, lo, hi, color=line.get_color(), alpha=0.2)
        up, _, _ = band([np.cumsum(m["uplink_bytes_per_agent"]) for m in metrics])
        ax_c.plot(rounds[:len(up)], up, label=label)
    ax_r.set(xlabel="iteration", title="Rewards (95% t-interval of the mean over seeds)",
             ylabel="mean episode return" + (f", mean of {window} rounds" if window > 1 else ""))
    ax_c.set(xlabel="iteration", ylabel="cumulative uplink bytes per agent", yscale="log",
             title="Communication overhead")
    paths = []
    for fig, ax, name in ((fig_r, ax_r, "rewards.png"), (fig_c, ax_c, "communication.png")):
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
        fig.tight_layout()
        fig.savefig(out / name, dpi=120)
        plt.close(fig)
        paths.append(out / name)
    return [*paths, plot_diagnostics(groups, out / "diagnostics.png")]


# metrics.csv columns that show a learner going wrong before the return does (docs/algorithm.md)
DIAGNOSTICS = (("kl", "KL of each step"), ("explained_variance", "critic's explained variance"),
               ("theta_norm", "||theta||"), ("policy_std", "policy std, mean over actions"))


def plot_diagnostics(groups: dict[str, list[Path]], path: Path) -> Path:
    """The runs' own evidence per round, mean and 95% band over seeds: the step's KL against
    delta and 1.5 delta, the critic, the weights, the policy's noise. A column a run did not
    record (older runs have no policy_std) leaves its panel without that curve. Groups of
    different deltas show KL / delta, each against its own trust region."""
    fig, axes = plt.subplots(2, 2, figsize=(10, 6.4), sharex=True)
    drawn: set[str] = set()
    deltas = {label: read_config(members[0]).server.delta for label, members in groups.items()}
    per_delta = len(set(deltas.values())) > 1
    for i, (label, members) in enumerate(groups.items()):
        metrics = [read_metrics(r) for r in members]
        color = f"C{i}"
        for ax, (key, _) in zip(axes.flat, DIAGNOSTICS, strict=True):
            scale = deltas[label] if key == "kl" and per_delta else 1.0
            curves = [m[key] / scale for m in metrics if key in m and np.isfinite(m[key]).any()]
            if len(curves) < len(metrics):
                continue
            mean, lo, hi = band(curves)
            x = metrics[0]["round"][:len(mean)]
            ax.plot(x, mean, color=color, lw=0.8, label=label)
            ax.fill_between(x, lo, hi, color=color, alpha=0.2)
            drawn.add(key)
    delta = 1.0 if per_delta else next(iter(deltas.values()))
    for factor, style in ((1.0, "--"), (1.5, ":")):
        axes[0, 0].axhline(factor * delta, color="k", ls=style, lw=0.8, label=f"{factor:g} delta")
    axes[0, 0].set_yscale("log")
    for ax, (key, title) in zip(axes.flat, DIAGNOSTICS, strict=True):
        ax.set_title(title + (" / its delta" if key == "kl" and per_delta else ""), fontsize=10)
        ax.grid(alpha=0.3)
        if key not in drawn:
            ax.text(0.5, 0.5, "not recorded by these runs", ha="center", transform=ax.transAxes, color="0.4")
    for ax in axes[1]:
        ax.set_xlabel("iteration")
    legend = {}  # every group, also one drawn only in some panels (its KL not recorded), then the deltas
    for ax in axes.flat:
        for handle, name in zip(*ax.get_legend_handles_labels()):
            legend.setdefault(name, handle)
    labels = [name for name in groups if name in legend] + [name for name in legend if name not in groups]
    handles = [legend[name] for name in labels]
    fig.legend(handles, labels, loc="lower center", ncol=min(len(labels), 3), fontsize=7)
    fig.tight_layout(rect=(0, 0.04 * (1 + len(labels) // 3), 1, 1))
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path
