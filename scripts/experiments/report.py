"""The paper's tables beside ours, and a verdict on each of its claims, from one budget's runs.

    python scripts/experiments/report.py [--budget horizon] [--out DIR] [--into docs/RESULTS.md]

Reads every complete run of the five experiments (refreshing each one's summary.json and
plots, as run.py does when a set ends) and writes ``OUT/BUDGET/report.md``: Table 2 for
Swimmer and Hopper with the paper's numbers beside ours (the default step rule and Algorithm
1's own; the linear mean and, where the budget runs it, the paper's Tanh output), Figure 3's
rewards and uplink, Figure 4's selection drop, the runs' step evidence (KL, line search,
critic), wall time, the machines the runs started on, and the verdicts. It can run while run.py works: runs
still going are left out and each table says how many seeds it holds. ``--into DOC`` also
puts the report, verdicts and tables, between DOC's ``report.py`` markers (BEGIN and END
below), and copies each experiment's reward plot next to it, so the document's numbers are
the runs' own, never copied by hand.

Why a script: 50 runs make a table by hand error-prone, and a verdict should follow one
stated rule, not the reader's eye. The rules:

- *ADMM within FedNPG's spread at N*: ADMM's mean lies in FedNPG's mean +- one std over
  seeds (how Table 2 reads).
- *N = 8 above N = 1*, *NPG above FedPPO*: Welch's 95% interval of the difference of the
  means lies above 0 (``yes``); a higher mean whose interval holds 0 is ``higher, not
  significant``.
- *N = 8 faster than N = 1* (the claim's other half): per seed, the first round at which the
  reward plots' trailing mean reaches REACH_SHARE of the lower of the two configurations' mean
  final rewards (a seed that never does counts as its last round, and the verdict says so);
  then Welch's interval, as above, on N = 1's rounds minus N = 8's.
- *Selection drop < 6%*: 1 - mean(fraction) / mean(100%), on the means over seeds (no verdict
  when mean(100%) is not positive).
- Targets: our N = 8 ADMM against the paper's Table 2 mean.

A comparison needs two seeds a side; with fewer it says so instead of giving a verdict.
"""
from __future__ import annotations

import math
import os
import shutil
import sys
from collections import Counter
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
import run as xr  # noqa: E402  (the runner next to this script: the plan and the summaries)

from fednpg.config import load_yaml  # noqa: E402
from fednpg.runs import NUMERIC_DEPENDENCIES  # noqa: E402
from fednpg.plot import read_metrics, reward_curve, smoothing_window, t975  # noqa: E402
from msgs_adapter.checks import ConfigError  # noqa: E402

BEGIN, END = "<!-- report.py: begin -->", "<!-- report.py: end -->"
SELECTION_LIMIT = 0.06  # the paper's "less than 6%"
REACH_SHARE = 0.9  # "faster": rounds to 90% of the lower final reward, where both curves still climb
TABLE2 = ("table2_swimmer", "table2_hopper")
FIG3 = ("fig3_swimmer", "fig3_humanoid")
SELECTION = "selection_swimmer"
ALGO_NAMES = {"admm": "FedNPG-ADMM", "fednpg-cg": "FedNPG (distributed CG)", "fedppo": "FedPPO",
              "fednpg": "FedNPG (explicit H)"}


@dataclass(frozen=True)
class Finals:
    """One configuration's final rewards, one per seed, and how many seeds the budget plans."""
    values: tuple[float, ...]
    planned: int = 3

    @property
    def n(self) -> int:
        return len(self.values)

    @property
    def mean(self) -> float:
        return float(np.mean(self.values)) if self.values else math.nan

    @property
    def std(self) -> float:
        return float(np.std(self.values, ddof=1)) if self.n > 1 else math.nan

    def __str__(self) -> str:
        if not self.values:
            return "not run yet"
        digits = 0 if abs(self.mean) >= 1000 else 1
        spread = f" ± {self.std:.{digits}f}" if self.n > 1 else ""
        return f"{self.mean:.{digits}f}{spread} ({self.n} seed{'s' if self.n > 1 else ''})"


def welch(a: Finals, b: Finals) -> tuple[float, float]:
    """Difference of the means a - b and the half-width of its 95% interval (Welch)."""
    va, vb = a.std ** 2 / a.n, b.std ** 2 / b.n
    se = math.sqrt(va + vb)
    if se == 0:
        return a.mean - b.mean, 0.0
    df = (va + vb) ** 2 / (va ** 2 / (a.n - 1) + vb ** 2 / (b.n - 1))
    return a.mean - b.mean, t975(int(df) + 1) * se


def too_few(a: Finals, b: Finals) -> str:
    if min(a.planned, b.planned) < 2:  # Humanoid: the budget's cut, so it will stay this way
        gap = f", difference {a.mean - b.mean:+.1f}" if a.n and b.n else ""
        return f"no verdict, the budget runs one seed here (the paper 10): {a} against {b}{gap}"
    return f"no verdict, 2 seeds a side are needed: {a} against {b}"


def above(a: Finals, b: Finals, more: str = "higher", what: str = "difference") -> str:
    """Verdict on 'a above b'; ``more`` names a higher mean whose interval holds 0, ``what`` the difference."""
    if a.n < 2 or b.n < 2:
        return too_few(a, b)
    diff, half = welch(a, b)
    span = f"{what} {diff:+.1f}, 95% interval [{diff - half:+.1f}, {diff + half:+.1f}]"
    if diff - half > 0:
        return f"yes ({span})"
    return f"{more}, not significant ({span})" if diff > 0 else f"no ({span})"


def within_spread(admm: Finals, fednpg: Finals) -> str:
    """Verdict on 'ADMM within FedNPG's spread'."""
    if admm.n < 2 or fednpg.n < 2:
        return too_few(admm, fednpg)
    gap = admm.mean - fednpg.mean
    verdict = "yes" if abs(gap) <= fednpg.std else ("no, above" if gap > 0 else "no, below")
    return f"{verdict} (ADMM - FedNPG = {gap:+.1f}; FedNPG's std {fednpg.std:.1f})"


def rounds_to(curve: np.ndarray, level: float) -> tuple[int, bool]:
    """The first round whose value reaches ``level``, and whether one did (else the last round)."""
    hits = np.flatnonzero(curve >= level)  # NaN (no episode ended yet) never reaches it
    return (int(hits[0]) + 1, True) if hits.size else (len(curve), False)


def faster(fast: tuple[Finals, list[np.ndarray]], slow: tuple[Finals, list[np.ndarray]],
           names: tuple[str, str]) -> str:
    """Verdict on 'the first (finals, curves), named names[0], gets there in fewer rounds than the second'."""
    (f_fin, f_curves), (s_fin, s_curves) = fast, slow
    if f_fin.n < 2 or s_fin.n < 2:
        return too_few(f_fin, s_fin)
    if min(len(f_curves), len(s_curves)) < 2:
        return "no verdict, the runs' reward curves are missing"
    level = REACH_SHARE * min(f_fin.mean, s_fin.mean)
    if level <= 0:
        return f"no verdict, a final reward is not positive: {f_fin} against {s_fin}"
    hits = [[rounds_to(c, level) for c in curves] for curves in (f_curves, s_curves)]
    f_rounds, s_rounds = (Finals(tuple(float(r) for r, _ in hit)) for hit in hits)
    missed = [f"{name}: {n} of {len(hit)} seeds never reached it, counted at the last round"
              for name, hit in zip(names, hits) if (n := sum(not ok for _, ok in hit))]
    verdict = above(s_rounds, f_rounds, "fewer rounds", f"{names[1]} - {names[0]} rounds:")
    return (f"{verdict}; rounds to a reward of {level:.1f} ({REACH_SHARE:.0%} of the lower mean final): "
            f"{names[0]} {f_rounds}, {names[1]} {s_rounds}" + "".join(f"; {m}" for m in missed))


def selection_drop(part: Finals, full: Finals) -> str:
    """Verdict on 'selecting a fraction of the agents costs less than 6%'."""
    if part.n < 2 or full.n < 2:
        return too_few(part, full)
    if full.mean <= 0:  # a relative drop means nothing there: -20 against -10 would be a "-100% drop"
        return f"no verdict, the 100% reward is not positive: {part} against {full}"
    drop = 1 - part.mean / full.mean
    return f"{'yes' if drop < SELECTION_LIMIT else 'no'}: {100 * drop:+.1f}% drop"


def target(ours: Finals, paper: float) -> str:
    """Our mean against the paper's Table 2 value: met, or short by how much (one seed says so)."""
    if not ours.n:
        return "not run yet"
    gap = ours.mean / paper - 1
    verdict = "met" if gap >= 0 else f"short by {paper - ours.mean:.1f} ({-100 * gap:.1f}%)"
    return f"{ours} against {paper:g}: {verdict}"


# ---- reading the summaries ---------------------------------------------------------------------------
class Experiment:
    """One experiment's summary, looked up by grid values."""

    def __init__(self, summary: dict[str, Any]) -> None:
        self.configs = summary["configs"]

    def config(self, **point: Any) -> dict[str, Any] | None:
        """The configuration of exactly these grid values, else the one that refines them (the
        cpu and paper budgets run FedNPG as ``algo: fednpg-cg, cg_iters: 100``); None if none.
        A run of another column (VARIANT_KEYS) never stands in for one asked without it."""
        exact = [c for c in self.configs if c["settings"] == point]
        if exact:
            return exact[0]
        wider = [c for c in self.configs if all(k in c["settings"] and c["settings"][k] == v for k, v in point.items())
                 and not any(k in c["settings"] for k in VARIANT_KEYS if k not in point)]
        if len(wider) > 1:
            raise ConfigError(f"{point} matches {len(wider)} configurations: "
                              f"{', '.join(c['config'] for c in wider)}")
        return wider[0] if wider else None

    def finals(self, **point: Any) -> Finals:
        c = self.config(**point)
        return Finals(tuple(f for f in c["final_reward_per_seed"] if f is not None), c["seeds_planned"]) \
            if c else Finals(())

    def curves(self, **point: Any) -> list[np.ndarray]:
        """Each complete seed's rewards as its experiment's reward plot draws them."""
        c = self.config(**point)
        metrics = [read_metrics(Path(r)) for r in c["runs"]] if c else []
        window = smoothing_window(max((len(m["round"]) for m in metrics), default=0))
        return [reward_curve(m, window) for m in metrics]

    def paper(self, **point: Any) -> str:
        c = self.config(**point)
        p = c and c["paper"]
        return f"{p['mean']:g} ± {p['std']:g}" if p else "-"


def _bytes(c: dict[str, Any] | None) -> str:
    x = c and c["uplink_bytes_per_agent_per_round"]
    return f"{x:,.0f}" if x else "-"


# Table 2's columns beyond the paper's two, each shown only where the budget runs it: (header,
# algorithm, the setting that sets the runs apart).
VARIANT_COLUMNS = (("ADMM with Algorithm 1's step, ours", "admm", {"step": "paper"}),
                   ("FedNPG, Tanh output, ours", "fednpg-cg", {"mean_output": "tanh"}),
                   ("FedNPG-ADMM, Tanh output, ours", "admm", {"mean_output": "tanh"}))
# Settings that make a run another column of Table 2, not a refinement of the paper's.
VARIANT_KEYS = frozenset(k for _, _, setting in VARIANT_COLUMNS for k in setting)
# The mean's output functions a budget may run side by side: the default, and the paper's table's.
OUTPUTS = (({}, ""), ({"mean_output": "tanh"}, ", Tanh output"))


def runs_any(exp: Experiment, **setting: Any) -> bool:
    return any(all(c["settings"].get(k) == v for k, v in setting.items()) for c in exp.configs)


def runs_all(exp: Experiment, setting: dict[str, str], *points: dict[str, Any]) -> bool:
    """The budget runs every one of ``points`` under ``setting`` (a claim needs both its sides)."""
    return all(exp.config(**p, **setting) for p in points)


def outputs(exp: Experiment) -> list[tuple[dict[str, str], str]]:
    """The output functions ``exp`` runs, each with its label for a verdict line."""
    return [(o, label) for o, label in OUTPUTS if runs_any(exp, **o)]


def table2(exp: Experiment, env: str) -> list[str]:
    ns = sorted({c["settings"]["agents"] for c in exp.configs})
    extra = [v for v in VARIANT_COLUMNS if runs_any(exp, algo=v[1], **v[2])]
    lines = [f"### Table 2, {env}", "",
             "| N | FedNPG, ours | FedNPG, paper | FedNPG-ADMM, ours | FedNPG-ADMM, paper | "
             + "".join(f"{head} | " for head, _, _ in extra) + "uplink B/agent/round, ADMM | uplink, FedNPG-CG |",
             "|---|---|---|---|---|" + "---|" * len(extra) + "---|---|"]
    for n in ns:
        cells = [exp.finals(agents=n, algo=algo, **setting) if exp.config(agents=n, algo=algo, **setting) else "-"
                 for _, algo, setting in extra]
        lines.append(f"| {n} | {exp.finals(agents=n, algo='fednpg-cg')} | {exp.paper(agents=n, algo='fednpg-cg')} "
                     f"| {exp.finals(agents=n, algo='admm')} | {exp.paper(agents=n, algo='admm')} | "
                     + "".join(f"{c} | " for c in cells)
                     + f"{_bytes(exp.config(agents=n, algo='admm'))} "
                     f"| {_bytes(exp.config(agents=n, algo='fednpg-cg'))} |")
    return lines + [""]


def fig3(exp: Experiment, env: str) -> list[str]:
    lines = [f"### Figure 3, {env}, N = 8", "", "| algorithm | final reward, ours | uplink B/agent/round | "
             "wall time per run |", "|---|---|---|---|"]
    for c in exp.configs:
        wall = c["wall_time_s_per_run"]
        lines.append(f"| {ALGO_NAMES.get(c['settings']['algo'], c['settings']['algo'])} "
                     f"| {exp.finals(**c['settings'])} | {_bytes(c)} | {xr.clock(wall) if wall else '-'} |")
    return lines + [""]


def selection(exp: Experiment) -> list[str]:
    full = exp.finals(fraction=1.0)
    lines = ["### Figure 4, agent selection, Swimmer-v4, N = 8, FedNPG-ADMM", "",
             "| agents per round | final reward, ours | change vs 100% |", "|---|---|---|"]
    for c in exp.configs:
        f = exp.finals(**c["settings"])
        change = f"{100 * (f.mean / full.mean - 1):+.1f}%" if f.n and full.n and full.mean > 0 \
            and c["settings"]["fraction"] != 1.0 else "-"
        lines.append(f"| {c['settings']['fraction']:.0%} | {f} | {change} |")
    return lines + [""]


EVIDENCE = (("kl_within_1.5delta", "{:.1%}"), ("kl_max", "{:.3g}"), ("ls_tries_mean", "{:.2f}"),
            ("no_step_share", "{:.1%}"), ("explained_variance_final", "{:.2f}"), ("theta_norm_final", "{:.1f}"),
            ("policy_std_final", "{:.3f}"))  # fednpg.diagnostics.step_diagnostics's keys, as printed


def evidence(exps: dict[str, Experiment]) -> list[str]:
    """Every configuration's step diagnostics, so a verdict can be traced to its cause."""
    lines = ["### The runs' own evidence", "",
             "Over every round of every seed: the share of steps with KL <= 1.5 delta and the largest, the "
             "line search's mean tries and share of rounds without a step, the critic's final explained "
             "variance, the final ||theta|| and the policy's final std (mean over action dimensions; '-' for "
             "runs made before it was recorded).", "",
             "| experiment | config | seeds | KL <= 1.5 delta | max KL | tries | no step | EV | ||theta|| | std |",
             "|---|---|---|---|---|---|---|---|---|---|"]
    for name, exp in exps.items():
        for c in exp.configs:
            s = c.get("steps") or {}
            if not c["seeds"] or all(Path(r).is_symlink() for r in c["runs"]):
                continue  # not run yet, or another experiment's run, listed there
            cells = [fmt.format(s[key]) if s.get(key) is not None else "-" for key, fmt in EVIDENCE]
            lines.append(f"| {name} | {c['config']} | {len(c['seeds'])} | " + " | ".join(cells) + " |")
    return lines + [""]


def verdicts(exps: dict[str, Experiment]) -> list[str]:
    """One line per claim; ``exps`` holds all five experiments, as report() reads them."""
    lines = ["## Verdicts on the paper's claims", ""]
    for name in TABLE2:
        exp, env = exps[name], name.split("_")[1].capitalize()
        for out, label in outputs(exp):
            for n in sorted({c["settings"]["agents"] for c in exp.configs}):
                if runs_all(exp, out, {"agents": n, "algo": "admm"}, {"agents": n, "algo": "fednpg-cg"}):
                    lines.append(f"- {env}{label}, N = {n}, ADMM within FedNPG's spread: "
                                 + within_spread(exp.finals(agents=n, algo="admm", **out),
                                                 exp.finals(agents=n, algo="fednpg-cg", **out)))
            for algo in ("admm", "fednpg-cg"):
                if runs_all(exp, out, {"agents": 8, "algo": algo}, {"agents": 1, "algo": algo}):
                    lines.append(f"- {env}{label}, {ALGO_NAMES[algo]}, N = 8 above N = 1: "
                                 + above(exp.finals(agents=8, algo=algo, **out),
                                         exp.finals(agents=1, algo=algo, **out)))
                    lines.append(f"- {env}{label}, {ALGO_NAMES[algo]}, N = 8 faster than N = 1: "
                                 + faster(*((exp.finals(agents=n, algo=algo, **out), exp.curves(agents=n, algo=algo, **out))
                                            for n in (8, 1)), names=("N = 8", "N = 1")))
    for f in (0.75, 0.5):
        lines.append(f"- Selection at {f:.0%}, drop < 6%: "
                     + selection_drop(exps[SELECTION].finals(fraction=f), exps[SELECTION].finals(fraction=1.0)))
    for name in FIG3:
        exp, env = exps[name], name.split("_")[1].capitalize()
        for algo in ("admm", "fednpg-cg"):
            lines.append(f"- {env}, {ALGO_NAMES[algo]} above FedPPO: "
                         + above(exp.finals(algo=algo), exp.finals(algo="fedppo")))
    for name, env in (("table2_swimmer", "Swimmer"), ("table2_hopper", "Hopper")):
        if (c := exps[name].config(agents=8, algo="admm")) and c["paper"]:
            for out, label in outputs(exps[name]):
                lines.append(f"- Target, {env}{label}, N = 8 FedNPG-ADMM >= the paper's: "
                             + target(exps[name].finals(agents=8, algo="admm", **out), c["paper"]["mean"]))
    return lines + [""]


def machine(run: Path) -> str:
    """Where a run started, as its config.yaml recorded it: the CPU (name, family and model, the
    kernels BLAS and torch chose) and the numeric packages, which decide its bits together; the
    CPU fields it lacks are named, so an incomplete record does not read as another machine."""
    recorded = load_yaml(run / "config.yaml").get("versions")
    v = {str(k): str(x) for k, x in recorded.items() if x is not None} if isinstance(recorded, dict) else {}
    missing = [k for k in ("cpu", "cpu_id", "cpu_kernels") if k not in v]
    where = "; ".join(v[k] for k in ("cpu", "cpu_id", "cpu_kernels") if k in v)
    if missing:
        where += ("; " if where else "") + f"{' and '.join(missing)} not recorded"
    packages = [f"{k} {v[k]}" for k in NUMERIC_DEPENDENCIES if k in v and not k.startswith("cpu")]
    return ", ".join([f"({where})", *packages])


def machines(runs: list[Path]) -> str:
    """One sentence: how many of ``runs`` started on each machine, the most used first."""
    counts = Counter(machine(r) for r in runs)
    return "Machines, as each run's config.yaml recorded its start (a resume on another is logged): " + "; ".join(
        f"{n} run{'s' if n > 1 else ''} on {m}" for m, n in counts.most_common()) + "."


def header(budget: str, complete: list[Path], planned: int) -> list[str]:
    """The report's first lines: how many runs, their cost, the rule, the machines."""
    walls = sum(w for r in complete if (w := xr.wall_time(r)) is not None)
    priced = [c for r in complete if (c := xr.core_time(r)) is not None]
    unpriced = f", {len(complete) - len(priced)} without a usable record left out" if len(priced) < len(complete) else ""
    head = [f"# The paper beside ours: the {budget} budget", "",
            f"{len(complete)} of {planned} runs complete; {xr.clock(walls)} of wall time summed over them, "
            f"{xr.clock(sum(priced))} of core time (each round's wall time times the agent worker processes busy in "
            f"it{unpriced}). Final "
            "reward: per seed the mean of mean_return over the last 10% of rounds, then mean ± std (ddof 1) over "
            "seeds; the paper's are over seeds 0-9. Each experiment's plots (each seed's trailing mean over 2% of "
            "the rounds, 95% t-intervals over seeds) are in its plots/ directory.", ""]
    return head + ([machines(complete), ""] if complete else [])


def report(root: Path, budget: str) -> str:
    """report.md's text, from the complete runs under ``root`` (a budget directory)."""
    experiments = {e.name: e for e in xr.load_experiments()}
    runs = xr.plan(list(experiments.values()), budget, {}, root.parent)
    exps, complete, planned = {}, [], 0
    for name in (*TABLE2, *FIG3, SELECTION):
        exp = experiments[name]
        summary = xr.summarize(exp, runs[name], budget, root / name)
        exps[name] = Experiment(summary)
        owned = [r for r in runs[name] if not r.shared]
        planned += len(owned)
        for r in owned:
            if xr.is_complete(r):
                complete.append(r.path)
    head = header(budget, complete, planned)
    body = [*table2(exps["table2_swimmer"], "Swimmer-v4"), *table2(exps["table2_hopper"], "Hopper-v4"),
            *fig3(exps["fig3_swimmer"], "Swimmer-v4"), *fig3(exps["fig3_humanoid"], "Humanoid-v4"),
            *selection(exps[SELECTION]), *evidence(exps)]
    return "\n".join([*head, *verdicts(exps), "## Tables", "", *body])


def around(doc: str) -> tuple[str, str]:
    """What comes before and after the report in ``doc``: its markers must occur once each, in order."""
    if doc.count(BEGIN) != 1 or doc.count(END) != 1 or doc.index(BEGIN) > doc.index(END):
        raise ConfigError(f"the document needs one {BEGIN} line and, after it, one {END} line")
    head, rest = doc.split(BEGIN)
    return head + BEGIN, END + rest.split(END, 1)[1]


def splice(doc: str, text: str, plots: list[str]) -> str:
    """``doc`` with the report between its markers: its headings one level down (the
    document has its own title), ``plots`` linked after it."""
    head, tail = around(doc)
    body = [("#" + ln if ln.startswith("#") else ln) for ln in text.splitlines()[1:]]
    images = ["", *(f"![{Path(p).stem}]({p})" for p in plots)] if plots else []  # a line after a table joins it
    return "\n".join([head, *body, *images, "", tail])


def copy_plots(root: Path, doc: Path, budget: str) -> list[str]:
    """Each experiment's reward plot, copied beside ``doc``; the links, relative to it."""
    dest = doc.parent / "img" / "results" / budget
    links = []
    for name in (*TABLE2, *FIG3, SELECTION):
        src = root / name / "plots" / "rewards.png"
        if src.is_file():
            dest.mkdir(parents=True, exist_ok=True)
            shutil.copyfile(src, dest / f"{name}_rewards.png")
            links.append(str((dest / f"{name}_rewards.png").relative_to(doc.parent)))
    return links


def main(argv: list[str] | None = None) -> int:
    p = xr.OneLineParser(prog="report.py", description=__doc__.splitlines()[0])
    p.add_argument("--budget", default="horizon", choices=xr.BUDGETS)
    p.add_argument("--out", help="root of the run directories (default: the budget's, as run.py's)")
    p.add_argument("--into", type=Path, metavar="DOC", help="also put the report between DOC's report.py markers")
    args = p.parse_args(argv)
    root = Path(args.out or xr.default_out(args.budget)) / args.budget
    try:
        if not root.is_dir():
            raise ConfigError(f"no runs under {root}: run scripts/experiments/run.py all --budget {args.budget} first")
        if args.into is not None:  # before the long part, and before any plot is copied
            if not args.into.is_file():
                raise ConfigError(f"--into {args.into}: no such file")
            doc = args.into.read_text()
            around(doc)
        text = report(root, args.budget)
        (root / "report.md").write_text(text)
        print(text)
        print(f"wrote {root / 'report.md'}", file=sys.stderr)
        if args.into is not None:
            tmp = args.into.with_name(args.into.name + ".tmp")
            tmp.write_text(splice(doc, text, copy_plots(root, args.into, args.budget)))
            os.replace(tmp, args.into)  # a crash leaves the old document, never half of one
            print(f"wrote the report into {args.into}", file=sys.stderr)
    except (ConfigError, OSError) as err:
        print(f"report.py: error: {err}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
