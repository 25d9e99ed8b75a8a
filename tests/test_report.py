"""scripts/experiments/report.py: each verdict follows its stated rule, and can go either way."""
from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

import numpy as np
import pytest
import yaml

from fednpg.config import from_dict

SCRIPT = Path(__file__).resolve().parents[1] / "scripts" / "experiments" / "report.py"
_spec = importlib.util.spec_from_file_location("experiments_report", SCRIPT)
rp = importlib.util.module_from_spec(_spec)
sys.modules[_spec.name] = rp  # dataclasses look their module up
_spec.loader.exec_module(rp)

F = rp.Finals


def test_above_needs_the_whole_interval_above_zero():
    assert rp.above(F((10.0, 11.0, 12.0)), F((1.0, 2.0, 3.0))).startswith("yes")
    # difference 1; Welch: 2.9 degrees of freedom, rounded down to 2, half-width 4.303 * sqrt(1/3 + 4/3) = 5.6
    assert rp.above(F((10.0, 11.0, 12.0)), F((8.0, 10.0, 12.0))).startswith("higher, not significant")
    assert rp.above(F((1.0, 2.0, 3.0)), F((10.0, 11.0, 12.0))).startswith("no (")


def test_one_seed_gives_no_verdict_but_shows_the_values():
    text = rp.above(F((123.7,)), F((126.7, 125.0)))
    assert text.startswith("no verdict") and "123.7 (1 seed)" in text and "125.8 ± 1.2 (2 seeds)" in text
    assert rp.within_spread(F(()), F((1.0, 2.0))).startswith("no verdict")


def test_a_claim_the_budget_runs_on_one_seed_says_so_and_shows_the_difference():
    """Humanoid's Figure 3 is one seed by the plan: no verdict, and not one that looks pending."""
    text = rp.above(F((526.7,), planned=1), F((436.8,), planned=1))
    assert text.startswith("no verdict, the budget runs one seed here") and text.endswith("difference +89.9")
    assert "2 seeds a side are needed" in rp.above(F((526.7,)), F((436.8,)))


def _step(at: int, height: float = 100.0, rounds: int = 200) -> np.ndarray:
    """A reward curve at 0 before round ``at`` (1-based) and at ``height`` from it on."""
    return np.where(np.arange(1, rounds + 1) >= at, height, 0.0)


NAMES = ("N = 8", "N = 1")


def test_faster_counts_rounds_to_90_percent_of_the_lower_final():
    quick = (F((100.0, 100.0, 100.0)), [_step(20), _step(30), _step(40)])
    slow = (F((80.0, 80.0)), [_step(150, height=72.0), _step(160)])  # the level, 90% of 80: reached exactly
    text = rp.faster(quick, slow, NAMES)
    assert text.startswith("yes (N = 1 - N = 8 rounds: +125.0, 95% interval [")
    assert text.endswith("rounds to a reward of 72.0 (90% of the lower mean final): "
                         "N = 8 30.0 ± 10.0 (3 seeds), N = 1 155.0 ± 7.1 (2 seeds)")
    assert rp.faster(slow, quick, NAMES).startswith("no (")


def test_a_seed_that_never_gets_there_counts_at_its_last_round_and_its_side_is_named():
    assert rp.rounds_to(np.full(200, 50.0), 72.0) == (200, False)
    assert rp.rounds_to(np.array([np.nan, 95.0]), 90.0) == (2, True)  # no episode ended yet: not reached
    never = (F((100.0, 100.0)), [_step(20), np.full(200, 50.0)])
    text = rp.faster(never, (F((80.0, 80.0)), [_step(150), _step(160)]), NAMES)
    assert text.startswith("fewer rounds, not significant (N = 1 - N = 8 rounds: +45.0")
    assert text.endswith("N = 8 110.0 ± 127.3 (2 seeds), N = 1 155.0 ± 7.1 (2 seeds); "
                         "N = 8: 1 of 2 seeds never reached it, counted at the last round")


def test_faster_needs_two_seeds_a_side_and_a_positive_reward():
    slow = (F((80.0, 80.0)), [_step(150), _step(160)])
    assert rp.faster((F((100.0,)), [_step(20)]), slow, NAMES).startswith("no verdict, 2 seeds a side")
    assert rp.faster((F((-5.0, -6.0)), [_step(20)] * 2), slow, NAMES).startswith(
        "no verdict, a final reward is not positive")


def test_the_faster_verdict_reads_each_runs_metrics_and_puts_n8_first(tmp_path):
    def runs(*curves: np.ndarray) -> list[str]:
        out = []
        for curve in curves:
            run = tmp_path / f"run{len(list(tmp_path.iterdir()))}"
            run.mkdir()
            rows = "".join(f"{r},{v}\n" for r, v in enumerate(curve, 1))
            (run / "metrics.csv").write_text("round,mean_return\n" + rows)
            out.append(str(run))
        return out
    # 49 rounds: the plots' window is one round, so the step's own round is the answer
    table = rp.Experiment({"configs": [
        {**_config({"agents": 8, "algo": "admm"}, [100.0, 100.0]), "runs": runs(_step(5, rounds=49), _step(7, rounds=49))},
        {**_config({"agents": 1, "algo": "admm"}, [100.0, 100.0]), "runs": runs(_step(30, rounds=49), _step(32, rounds=49))},
        *(_config({"agents": n, "algo": "fednpg-cg"}, []) for n in (1, 8))]})
    fig = rp.Experiment({"configs": [_config({"algo": a}, []) for a in ("admm", "fednpg-cg", "fedppo")]})
    select = rp.Experiment({"configs": [_config({"fraction": f}, []) for f in (1.0, 0.75, 0.5)]})
    hopper = rp.Experiment({"configs": [_config({"agents": n, "algo": a}, []) for n in (1, 8) for a in ("admm", "fednpg-cg")]})
    lines = rp.verdicts({"table2_swimmer": table, "table2_hopper": hopper, **{name: fig for name in rp.FIG3},
                         rp.SELECTION: select})
    line = next(ln for ln in lines if ln.startswith("- Swimmer, FedNPG-ADMM, N = 8 faster than N = 1: "))
    assert line.split(": ", 1)[1].startswith("yes (N = 1 - N = 8 rounds: +25.0")
    assert line.endswith("N = 8 6.0 ± 1.4 (2 seeds), N = 1 31.0 ± 1.4 (2 seeds)")


def test_within_spread_is_one_std_of_fednpg():
    fednpg = F((121.0, 123.0, 125.0))  # std 2
    assert rp.within_spread(F((120.0, 122.0, 124.0)), fednpg).startswith("yes")
    assert rp.within_spread(F((118.0, 120.0, 122.0)), fednpg).startswith("no, below")
    assert rp.within_spread(F((126.0, 126.0, 126.0)), fednpg).startswith("no, above")


def test_selection_drop_limit_is_six_percent():
    full = F((100.0, 100.0))
    assert rp.selection_drop(F((95.0, 95.0)), full).startswith("yes: +5.0% drop")
    assert rp.selection_drop(F((93.0, 93.0)), full).startswith("no: +7.0% drop")
    assert rp.selection_drop(F((99.0,)), full).startswith("no verdict")


def test_target_says_by_how_much_it_falls_short():
    assert rp.target(F((123.7,)), 128.5).endswith("short by 4.8 (3.7%)")
    assert rp.target(F((130.0, 131.0)), 128.5).endswith("met")


def _config(settings: dict, finals: list, paper: dict | None = None) -> dict:
    return {"settings": settings, "config": "x", "seeds": list(range(len(finals))), "runs": [],
            "final_reward_per_seed": finals, "seeds_planned": 3, "paper": paper, "uplink_bytes_per_agent_per_round": 78192.0,
            "wall_time_s_per_run": 60.0, "steps": {}}


def test_table2_puts_the_paper_beside_ours_and_algorithm_1s_step_apart():
    exp = rp.Experiment({"configs": [
        _config({"agents": 8, "algo": "admm"}, [124.0, 126.0], {"mean": 128.5, "std": 1.9}),
        _config({"agents": 8, "algo": "admm", "step": "paper"}, [122.5]),
        _config({"agents": 8, "algo": "fednpg-cg"}, [127.0, None], {"mean": 124.8, "std": 2.4}),
    ]})
    row = rp.table2(exp, "Swimmer-v4")[-2]
    assert row.startswith("| 8 | 127.0 (1 seed) | 124.8 ± 2.4 | 125.0 ± 1.4 (2 seeds) | 128.5 ± 1.9 | 122.5 (1 seed) |")


def test_missing_runs_are_a_one_line_error(tmp_path, capsys):
    assert rp.main(["--out", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert "no runs under" in err and err.count("\n") == 1


def test_a_point_the_budget_refines_is_found_by_the_values_the_report_asks_for():
    """The cpu and paper budgets run FedNPG with cg_iters=100 in the grid: the report's
    FedNPG columns and verdicts must find those runs, not say "not run yet"."""
    exp = rp.Experiment({"configs": [
        _config({"agents": 8, "algo": "admm"}, [124.0, 126.0]),
        _config({"agents": 8, "algo": "fednpg-cg", "cg_iters": 100}, [121.0, 123.0], {"mean": 124.8, "std": 2.4}),
    ]})
    assert exp.finals(agents=8, algo="fednpg-cg").values == (121.0, 123.0)
    assert exp.paper(agents=8, algo="fednpg-cg") == "124.8 ± 2.4"
    assert exp.config(agents=8, algo="admm", step="paper") is None  # a point the budget does not run
    assert rp.table2(exp, "Swimmer-v4")[-2].startswith("| 8 | 122.0 ± 1.4 (2 seeds) | 124.8 ± 2.4 |")


def test_selection_drop_gives_no_verdict_when_the_full_reward_is_not_positive():
    """1 - part/full flips sign for a negative full reward: -20 against -10 is no 100% gain."""
    assert rp.selection_drop(F((-20.0, -20.0)), F((-10.0, -10.0))).startswith("no verdict")
    assert rp.selection_drop(F((5.0, 5.0)), F((0.0, 0.0))).startswith("no verdict")
    assert rp.selection_drop(F((-5.0, -5.0)), F((100.0, 100.0))).startswith("no: +105.0% drop")
    exp = rp.Experiment({"configs": [_config({"fraction": 1.0}, [-10.0, -10.0]),
                                     _config({"fraction": 0.5}, [-20.0, -20.0])]})
    assert rp.selection(exp)[-2].endswith("| - |")


def test_the_tanh_output_gets_its_own_columns_and_verdicts_only_where_it_is_run():
    hopper = rp.Experiment({"configs": [
        _config({"agents": n, "algo": a, **o}, [v, v + 2.0], {"mean": 2719.0, "std": 173.0} if not o else None)
        for n in (1, 8) for a in ("admm", "fednpg-cg")
        for o, v in (({}, 2000.0 + n), ({"mean_output": "tanh"}, 2600.0 + n))]})
    table = rp.table2(hopper, "Hopper-v4")
    head, row8 = table[2], table[-2]
    assert "Tanh output" in head and "Algorithm 1's step" not in head
    assert row8.startswith("| 8 | 2009 ± 1 (2 seeds) | 2719 ± 173 | 2009 ± 1 (2 seeds) | 2719 ± 173 "
                           "| 2609 ± 1 (2 seeds) | 2609 ± 1 (2 seeds) |")
    swimmer = rp.Experiment({"configs": [_config({"agents": 8, "algo": "admm"}, [124.0, 126.0], {"mean": 128.5, "std": 1.9})]})
    assert "Tanh" not in rp.table2(swimmer, "Swimmer-v4")[2]
    table = rp.Experiment({"configs": [_config({"agents": n, "algo": a}, []) for n in (1, 8) for a in ("admm", "fednpg-cg")]})
    fig = rp.Experiment({"configs": [_config({"algo": a}, []) for a in ("admm", "fednpg-cg", "fedppo")]})
    select = rp.Experiment({"configs": [_config({"fraction": f}, []) for f in (1.0, 0.75, 0.5)]})
    lines = rp.verdicts({"table2_swimmer": table, "table2_hopper": hopper, **{name: fig for name in rp.FIG3},
                         rp.SELECTION: select})
    tanh = [ln for ln in lines if "Tanh output" in ln]
    assert len(tanh) == 7 and all(ln.startswith("- Hopper, Tanh output") or ln.startswith("- Target, Hopper, Tanh")
                                  for ln in tanh)
    assert any(ln == "- Target, Hopper, Tanh output, N = 8 FedNPG-ADMM >= the paper's: 2609 ± 1 (2 seeds) against "
               "2719: short by 110.0 (4.0%)" for ln in tanh)


def test_a_claim_is_given_only_where_the_budget_runs_both_sides():
    """The horizon budget runs the Tanh output at N = 8 ADMM only: its one line is the target,
    not claims that would read "not run yet" for ever."""
    hopper = rp.Experiment({"configs": [
        *(_config({"agents": n, "algo": a}, [2000.0, 2100.0], {"mean": 2719.0, "std": 173.0})
          for n in (1, 8) for a in ("admm", "fednpg-cg")),
        _config({"agents": 8, "algo": "admm", "mean_output": "tanh"}, [2400.0, 1500.0])]})
    table = rp.Experiment({"configs": [_config({"agents": n, "algo": a}, []) for n in (1, 8) for a in ("admm", "fednpg-cg")]})
    fig = rp.Experiment({"configs": [_config({"algo": a}, []) for a in ("admm", "fednpg-cg", "fedppo")]})
    select = rp.Experiment({"configs": [_config({"fraction": f}, []) for f in (1.0, 0.75, 0.5)]})
    lines = rp.verdicts({"table2_swimmer": table, "table2_hopper": hopper, **{name: fig for name in rp.FIG3},
                         rp.SELECTION: select})
    assert [ln.split(":")[0] for ln in lines if "Tanh" in ln] == ["- Target, Hopper, Tanh output, N = 8 FedNPG-ADMM >= the paper's"]
    assert sum(ln.startswith("- Hopper, N = ") for ln in lines) == 2  # the linear mean's claims stay
    head = rp.table2(hopper, "Hopper-v4")[2]
    assert "FedNPG-ADMM, Tanh output" in head and "FedNPG, Tanh output" not in head  # no column of "-"


def test_a_run_of_another_column_never_stands_in_for_the_default():
    """Only a Tanh run at N = 1: the linear mean's N = 1 is not run, not the Tanh run's number."""
    exp = rp.Experiment({"configs": [_config({"agents": 1, "algo": "admm", "mean_output": "tanh"}, [900.0]),
                                     _config({"agents": 1, "algo": "fednpg-cg", "cg_iters": 100}, [1000.0])]})
    assert exp.config(agents=1, algo="admm") is None and exp.finals(agents=1, algo="admm").values == ()
    assert exp.config(agents=1, algo="admm", mean_output="tanh")["final_reward_per_seed"] == [900.0]
    assert exp.finals(agents=1, algo="fednpg-cg").values == (1000.0,)  # a refinement still counts


DOC = f"# Results\n\nprose before\n\n{rp.BEGIN}\nold numbers\n{rp.END}\n\nprose after\n"


def test_the_report_replaces_only_what_lies_between_the_markers_and_can_be_spliced_again():
    text = "# The paper beside ours\n\nintro\n\n## Verdicts\n\n- a verdict\n"
    once = rp.splice(DOC, text, ["img/results/horizon/selection_swimmer_rewards.png"])
    assert once.startswith("# Results\n\nprose before\n\n") and once.endswith("\n\nprose after\n")
    assert "old numbers" not in once and "The paper beside ours" not in once  # the document keeps its own title
    assert "### Verdicts" in once and "- a verdict" in once
    assert "\n\n![selection_swimmer_rewards](img/results/horizon/selection_swimmer_rewards.png)" in once  # not a table row
    assert rp.splice(once, text, ["img/results/horizon/selection_swimmer_rewards.png"]) == once


@pytest.mark.parametrize("doc", ["no markers", f"{rp.END}\n{rp.BEGIN}\n", DOC + rp.BEGIN])
def test_a_document_without_its_markers_in_order_is_refused(doc):
    with pytest.raises(rp.ConfigError, match="report.py: begin"):
        rp.splice(doc, "# t\n", [])


def test_into_a_document_without_markers_is_a_one_line_error_and_copies_no_plot(tmp_path, capsys, monkeypatch):
    doc = tmp_path / "docs" / "RESULTS.md"
    doc.parent.mkdir()
    doc.write_text("# Results, no markers\n")
    (tmp_path / "runs" / "horizon").mkdir(parents=True)
    monkeypatch.setattr(rp, "report", lambda root, budget: "# title\n")
    assert rp.main(["--out", str(tmp_path / "runs"), "--into", str(doc)]) == 2
    err = capsys.readouterr().err
    assert "needs one" in err and err.count("\n") == 1
    assert doc.read_text() == "# Results, no markers\n" and not (doc.parent / "img").exists()


def test_into_a_document_writes_the_report_there_and_copies_the_reward_plots_beside_it(tmp_path, monkeypatch):
    doc = tmp_path / "docs" / "RESULTS.md"
    doc.parent.mkdir()
    doc.write_text(DOC)
    plots = tmp_path / "runs" / "horizon" / "selection_swimmer" / "plots"
    plots.mkdir(parents=True)
    (plots / "rewards.png").write_bytes(b"png")
    monkeypatch.setattr(rp, "report", lambda root, budget: "# title\n\n- 3 of 57 runs complete\n")
    assert rp.main(["--out", str(tmp_path / "runs"), "--into", str(doc)]) == 0
    text = doc.read_text()
    assert "- 3 of 57 runs complete" in text and "old numbers" not in text
    assert "(img/results/horizon/selection_swimmer_rewards.png)" in text
    assert (doc.parent / "img" / "results" / "horizon" / "selection_swimmer_rewards.png").read_bytes() == b"png"


def _runs_with_versions(tmp_path, records):
    runs = []
    for k, versions in enumerate(records):
        (run := tmp_path / f"r{k}").mkdir()
        (run / "config.yaml").write_text(yaml.safe_dump({"settings": {}, "versions": versions}))
        runs.append(run)
    return runs


def test_machines_counts_the_runs_by_where_each_started_and_names_what_a_record_lacks(tmp_path):
    full = {"cpu": "Xeon", "cpu_id": "cpu family 6, model 207", "cpu_kernels": "torch AVX512", "torch": "2.13.0",
            "numpy": "2.4.6", "python": "3.11.7"}
    runs = _runs_with_versions(tmp_path, [full, full, {"cpu": "Xeon", "torch": "2.13.0", "numpy": "2.4.6"},
                                          {**full, "numpy": "2.5.0"}])
    text = rp.machines(runs)
    # a numpy of its own is a machine of its own: it decides the bits too (python does not)
    assert text.count("run on ") + text.count("runs on ") == 3
    assert "2 runs on (Xeon; cpu family 6, model 207; torch AVX512), torch 2.13.0, numpy 2.4.6; 1 run on " in text
    assert "1 run on (Xeon; cpu_id and cpu_kernels not recorded), torch 2.13.0, numpy 2.4.6" in text


@pytest.mark.parametrize("versions", [["torch 2.13.0"], "torch", None, {"cpu": None, "cpu_id": 6, "torch": 2.13}])
def test_a_malformed_versions_record_is_read_as_what_it_holds(tmp_path, versions):
    text = rp.machines(_runs_with_versions(tmp_path, [versions]))
    assert text.startswith("Machines, as each run's config.yaml recorded its start") and "1 run on (" in text
    if isinstance(versions, dict):
        assert "1 run on (6; cpu and cpu_kernels not recorded), torch 2.13." in text


def test_the_header_names_the_machines_of_the_complete_runs_only(tmp_path):
    run = _runs_with_versions(tmp_path, [{"cpu": "Xeon", "torch": "2.13.0"}])[0]
    doc = yaml.safe_load((run / "config.yaml").read_text())
    doc.update(settings=from_dict({"agents": 2, "iterations": 2}).to_dict(), launches=[{"round": 0, "workers": 2}])
    (run / "config.yaml").write_text(yaml.safe_dump(doc))
    (run / "metrics.csv").write_text("round,wall_time_s\n1,1800.0\n2,3600.0\n")
    head = "\n".join(rp.header("horizon", [run], 57))
    assert "1 of 57 runs complete; 1:00:00 of wall time summed over them, 2:00:00 of core time (each " in head
    assert "left out" not in head
    (run / "config.yaml").write_text(yaml.safe_dump({**doc, "launches": "two"}))
    assert "1:00:00 of wall time summed over them, 0:00:00 of core time (each round's wall time times the agent " \
        "worker processes busy in it, 1 without a usable record left out)" in "\n".join(rp.header("horizon", [run], 57))
    assert "Machines, as each run's config.yaml recorded its start" in head and "1 run on (Xeon; " in head
    assert "Machines" not in "\n".join(rp.header("horizon", [], 57))
