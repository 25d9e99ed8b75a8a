"""The simulator end to end: run directory, determinism, baselines agreeing, CLI errors."""
from __future__ import annotations

import csv

import numpy as np
import pytest

from fednpg.cli import main
from fednpg.config import from_dict, load_yaml
from fednpg.simulate import build, run_round, simulate
from fednpg_server_node import checkpoint


def rows(run):
    with open(run / "metrics.csv") as f:
        return [{k: v for k, v in r.items() if k != "wall_time_s"} for r in csv.DictReader(f)]


# what every NPG agent adds per round under the default line search: y^T H y, then a gain and
# a KL for each of the 10 step lengths
LINE_SEARCH_BYTES = 8 * (1 + 2 * 10)
OBS_BYTES = 8 * (1 + 2 * 8)  # each first reply's observation moments: count, mean, M2 of Swimmer's 8 dims
SMALL = {"env": "Swimmer-v4", "agents": 2, "iterations": 2, "steps": 300, "hidden": [16, 16],
         "keep_checkpoints": 0}


def test_same_seed_same_run_different_seed_different_run(tmp_path):
    for name, seed in (("a", 0), ("b", 0), ("c", 1)):
        simulate(from_dict({**SMALL, "seed": seed}), tmp_path / name, progress=False)
    assert rows(tmp_path / "a") == rows(tmp_path / "b")
    assert rows(tmp_path / "a") != rows(tmp_path / "c")
    for k in (1, 2):
        ta = checkpoint.load(checkpoint.path_for(tmp_path / "a" / "checkpoints", k))[0].theta
        tb = checkpoint.load(checkpoint.path_for(tmp_path / "b" / "checkpoints", k))[0].theta
        assert np.array_equal(ta, tb)


def test_run_directory_contents(tmp_path):
    assert main(["simulate", "--agents", "2", "--iterations", "3", "--steps", "200", "--hidden", "8,8",
                 "--out", str(tmp_path / "r"), "--quiet", "--set", "keep_checkpoints=2"]) == 0
    run = tmp_path / "r"
    text = (run / "config.yaml").read_text()
    assert "seed: 0" in text and "torch:" in text and "rho: 0.1" in text
    metrics = rows(run)
    assert [r["round"] for r in metrics] == ["1", "2", "3"]
    d = 8 * 8 + 8 + 8 * 8 + 8 + 8 * 2 + 2 + 2
    assert all(int(r["uplink_bytes_per_agent"]) == 2 * d * 8 + LINE_SEARCH_BYTES + OBS_BYTES for r in metrics)
    assert sorted(p.name for p in (run / "checkpoints").iterdir()) == ["resume", "round_000002.npz",
                                                                       "round_000003.npz"]
    assert sorted(p.name for p in (run / "checkpoints" / "resume").iterdir()) == ["round_000003"]
    assert main(["plot", str(run)]) == 0
    assert all((run / "plots" / f"{name}.png").stat().st_size > 1000 for name in ("rewards", "diagnostics"))
    # policy_std is the mean of exp(log_std), theta's last act_dim (Swimmer: 2) entries, and it moves
    thetas = [checkpoint.load(checkpoint.path_for(run / "checkpoints", k))[0].theta for k in (2, 3)]
    assert [float(r["policy_std"]) for r in metrics[1:]] == [float(np.exp(t[-2:]).mean()) for t in thetas]
    assert metrics[1]["policy_std"] != metrics[2]["policy_std"]


@pytest.mark.parametrize("algo,per_agent", [
    ("fednpg-cg", lambda d, it: (1 + it) * d * 8 + LINE_SEARCH_BYTES + OBS_BYTES),
    ("fedppo", lambda d, it: d * 8 + OBS_BYTES),
    ("fednpg", lambda d, it: (d + d * d) * 8 + LINE_SEARCH_BYTES + OBS_BYTES)])
def test_baselines_run_and_count_their_bytes(tmp_path, algo, per_agent):
    res = simulate(from_dict({**SMALL, "algo": algo, "cg_iters": 4}), tmp_path / algo, progress=False)
    d = 8 * 16 + 16 + 16 * 16 + 16 + 16 * 2 + 2 + 2
    for r in res:
        assert set(r.uplink_bytes.values()) == {per_agent(d, r.cg_iterations)}
        assert np.isfinite(r.theta).all() and r.step_norm > 0


def test_fednpg_and_distributed_cg_give_the_same_updates():
    """Exact CG (as many iterations as d) reproduces the explicit-Hessian solve."""
    base = {"env": "Swimmer-v4", "agents": 2, "steps": 200, "hidden": [4], "seed": 3}
    thetas = {}
    for algo in ("fednpg", "fednpg-cg"):
        cfg = from_dict({**base, "algo": algo, "cg_iters": 200, "cg_tol": 1e-30})
        pool, server = build(cfg)
        thetas[algo] = [run_round(pool, server).theta for _ in range(3)]
    for a, b in zip(thetas["fednpg"], thetas["fednpg-cg"]):
        assert np.allclose(a, b, rtol=1e-7, atol=1e-9)
    assert not np.allclose(thetas["fednpg"][0], thetas["fednpg"][2])


@pytest.mark.parametrize("algo", ["admm", "fednpg-cg"])
def test_selection_runs_with_fewer_participants(tmp_path, algo):
    """The later phases (CG vectors, line search) name who must answer: the others keep still."""
    res = simulate(from_dict({**SMALL, "agents": 4, "fraction": 0.5, "iterations": 4, "algo": algo, "cg_iters": 3}),
                   tmp_path / "s", progress=False)
    assert all(len(r.participants) == 2 for r in res)
    assert len({tuple(r.participants) for r in res}) > 1


def test_selection_keeps_the_agents_and_the_server_in_step():
    """Under agent selection the server's cached y_i are the agents' own, and the duals of all
    agents sum to zero (the invariant behind y = mean y_i), at every round."""
    pool, server = build(from_dict({**SMALL, "agents": 4, "fraction": 0.5}))
    agents = pool.agents
    for k in range(1, 6):
        res = run_round(pool, server)
        admm = {a.id: a.strategy.admm for a in agents}
        heard = [s for s in admm.values() if s.lam is not None]  # an agent commits y_i at the next broadcast
        assert bool(heard) == (k > 1)
        if heard:
            assert np.abs(sum(s.lam for s in heard)).max() < 1e-9
        for a in agents:
            held = admm[a.id].pending if a.id in res.participants else admm[a.id].y_i
            if a.id in server.state.y_agents:
                assert np.array_equal(server.state.y_agents[a.id], held)
    assert np.allclose(server.state.y, np.mean(list(server.state.y_agents.values()), axis=0))


@pytest.mark.parametrize("argv,message", [
    (["--agents", "0"], "agents must be a positive integer"),
    (["--eta", "1.5"], "eta must be in (0.0, 1.0]"),
    (["--rho", "-1"], "rho must be a positive finite number"),
    (["--algo", "sgd"], "algo must be one of admm, fednpg, fednpg-cg, fedppo"),
    (["--env", "NoSuchEnv-v0"], "env 'NoSuchEnv-v0' cannot be made"),
    (["--set", "colour=blue"], "unknown setting(s): colour"),
    (["--set", "critic_lr=1e-x"], "critic_lr must be a positive finite number, got '1e-x'"),
    (["--fraction", "0"], "fraction must be in (0.0, 1.0]"),
    (["--hidden", "64,64", "--set", "max_dense_d=10", "--algo", "fednpg"], "exceeds max_dense_d=10"),
])
def test_bad_config_is_one_line_error(tmp_path, capsys, argv, message):
    assert main(["simulate", "--out", str(tmp_path / "x"), "--quiet", *argv]) == 2
    err = capsys.readouterr().err.strip()
    assert message in err and len(err.splitlines()) == 1, err


def test_a_set_value_that_is_not_yaml_is_an_argument_error_not_a_traceback(tmp_path, capsys):
    with pytest.raises(SystemExit) as done:
        main(["simulate", "--out", str(tmp_path / "x"), "--set", "hidden=[64"])
    assert done.value.code == 2
    assert capsys.readouterr().err.splitlines()[-1] == (
        "fednpg simulate: error: argument --set: 'hidden=[64': the value is not YAML (while parsing a flow sequence)")


def test_bad_yaml_config(tmp_path, capsys):
    cfg = tmp_path / "c.yaml"
    cfg.write_text("agents: [1, 2\n")
    assert main(["simulate", "--config", str(cfg), "--out", str(tmp_path / "x")]) == 2
    assert "cannot read config" in capsys.readouterr().err


def test_a_number_in_exponent_form_is_a_number_in_flags_and_files(tmp_path, capsys):
    """PyYAML (YAML 1.1) reads 1e-5 as a string; Humanoid's critic_lr is written so in the paper."""
    (tmp_path / "c.yaml").write_text("critic_lr: 2e-5\nrho: 1E-2\n")
    assert from_dict(load_yaml(tmp_path / "c.yaml")).agent.critic_lr == 2e-5
    argv = ["simulate", "--config", str(tmp_path / "c.yaml"), "--set", "ppo_lr=3e-4", "--agents", "1",
            "--iterations", "1", "--steps", "50", "--hidden", "4", "--quiet", "--workers", "1",
            "--out", str(tmp_path / "r")]
    assert main(argv) == 0
    saved = load_yaml(tmp_path / "r" / "config.yaml")["settings"]
    assert (saved["critic_lr"], saved["rho"], saved["ppo_lr"]) == (2e-5, 0.01, 3e-4)


def test_plot_of_a_non_run_is_one_line_error(tmp_path, capsys):
    assert main(["plot", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert "is not a run directory" in err and len(err.strip().splitlines()) == 1


def test_existing_run_is_not_overwritten(tmp_path, capsys):
    argv = ["simulate", "--agents", "1", "--iterations", "1", "--steps", "50", "--hidden", "4", "--quiet",
            "--out", str(tmp_path / "r")]
    assert main(argv) == 0
    before = (tmp_path / "r" / "metrics.csv").read_text()
    assert main(argv) == 2
    assert "already holds a run" in capsys.readouterr().err
    assert (tmp_path / "r" / "metrics.csv").read_text() == before


@pytest.mark.parametrize("algo", ["admm", "fednpg-cg", "fedppo"])
def test_observation_normalisation_merges_every_batch_and_costs_o_obs_dim(tmp_path, algo):
    """With obs_norm the server's moments count every observation every agent sampled, every
    agent normalises with them from round 2 on (so the run changes), and the uplink grows by
    exactly one moments block (1 + 2 x 8 floats for Swimmer's 8 observation dims)."""
    cfg = {**SMALL, "iterations": 3, "algo": algo, "cg_iters": 4}
    plain = simulate(from_dict({**cfg, "obs_norm": False}), tmp_path / "plain", progress=False)
    normed = simulate(from_dict(cfg), tmp_path / "normed", progress=False)  # the default
    st = checkpoint.load(checkpoint.path_for(tmp_path / "normed" / "checkpoints", 3))[0]
    assert st.obs.count == 3 * 2 * 300 and st.obs.mean.shape == (8,)
    assert np.array_equal(plain[0].theta, normed[0].theta)    # round 1 samples raw observations
    assert not np.array_equal(plain[-1].theta, normed[-1].theta)
    for p, n in zip(plain, normed):
        if p.cg_iterations == n.cg_iterations:
            assert {a: b - OBS_BYTES for a, b in n.uplink_bytes.items()} == p.uplink_bytes
    assert checkpoint.load(checkpoint.path_for(tmp_path / "plain" / "checkpoints", 3))[0].obs is None


def test_a_runs_config_yaml_is_a_config(tmp_path):
    """--config runs/X/config.yaml runs X's settings again (flags still override them)."""
    assert main(["simulate", "--agents", "2", "--iterations", "2", "--steps", "200", "--hidden", "8,8", "--seed", "3",
                 "--out", str(tmp_path / "a"), "--quiet", "--workers", "1"]) == 0
    assert main(["simulate", "--config", str(tmp_path / "a" / "config.yaml"), "--iterations", "3",
                 "--out", str(tmp_path / "b"), "--quiet", "--workers", "1"]) == 0
    a, b = rows(tmp_path / "a"), rows(tmp_path / "b")
    assert len(b) == 3 and b[:2] == a


def test_every_round_0_checkpoint_locates_log_std_for_policy_std(tmp_path):
    """The fednpg_init command (and the ros2 launch file, which call write_initial_checkpoint
    without act_dim in their meta) write a round-0 checkpoint from which the ROS server can
    still record policy_std: act_dim comes from the policy, not the caller."""
    from fednpg_agent_node.initial import main as init_main

    path = tmp_path / "round_000000.npz"
    assert init_main(["--out", str(path), "--env", "Swimmer-v4", "--hidden", "8,8", "--agents", "2"]) == 0
    assert checkpoint.load(path)[1]["act_dim"] == 2
