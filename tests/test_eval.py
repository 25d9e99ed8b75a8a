"""fednpg eval and export: the trained policy as the agents ran it, outside the federation."""
from __future__ import annotations

import json
import os
import shutil
import sys
import warnings

import numpy as np
import pytest
import torch
import yaml

from fednpg import render
from fednpg.cli import main
from fednpg.config import from_dict
from fednpg.evaluate import load_policy
from fednpg.export import load_exported
from fednpg.runs import write_config
from fednpg.simulate import build, run_round
from fednpg_agent_node.rollout import ObsNormalizer
from fednpg_server_node import checkpoint

TINY = ["--env", "Swimmer-v4", "--agents", "2", "--iterations", "2", "--steps", "256", "--hidden", "8,8",
        "--workers", "1", "--quiet"]


def _simulate(path, *extra):
    assert main(["simulate", *TINY, *extra, "--out", str(path)]) == 0
    return path


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    """A 2-round run with observation normalisation (the default)."""
    return _simulate(tmp_path_factory.mktemp("eval") / "run")


def _eval_json(capsys, *argv) -> dict:
    assert main(["eval", *argv, "--json"]) == 0
    return json.loads(capsys.readouterr().out)


def test_eval_is_reproducible_for_a_seed_and_prints_both_modes(run, capsys):
    a = _eval_json(capsys, str(run), "--episodes", "2", "--seed", "3")
    assert a == _eval_json(capsys, str(run), "--episodes", "2", "--seed", "3")
    assert a["round"] == 2 and a["obs_norm"] == {"clip": 10.0}
    for mode in ("deterministic", "stochastic"):
        assert a[mode]["lengths"] == [1000, 1000] and a[mode]["terminated"] == 0  # Swimmer: the time limit
        assert a[mode]["mean"] == pytest.approx(np.mean(a[mode]["returns"]))
    assert a["deterministic"]["returns"] != a["stochastic"]["returns"]
    other = _eval_json(capsys, str(run), "--episodes", "2", "--seed", "4")
    assert other["deterministic"]["returns"] != a["deterministic"]["returns"]
    assert _eval_json(capsys, str(run), "--round", "1", "--episodes", "1")["round"] == 1
    assert main(["eval", str(run), "--episodes", "1"]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert len(lines) == 3 and "round 2" in lines[0] and "normalised" in lines[0]
    assert lines[1].startswith("deterministic (mean action):") and "+-" in lines[1]
    assert lines[1].endswith("ended by the env (not the time limit) in 0 of 1")


def test_eval_counts_the_episodes_a_hopper_ends_by_falling(tmp_path, capsys):
    """An untrained hopper falls within the first hundred steps: the env, not the time limit, ends it."""
    run = _simulate(tmp_path / "hopper", "--env", "Hopper-v4", "--iterations", "1")
    capsys.readouterr()  # simulate's own lines
    out = _eval_json(capsys, str(run), "--episodes", "3")
    for mode in ("deterministic", "stochastic"):
        assert out[mode]["terminated"] == 3 and max(out[mode]["lengths"]) < 1000


def test_a_checkpoint_holds_theta_and_moments_as_the_next_broadcast_carries_them(tmp_path):
    """Evaluating round K is running the policy that round K + 1's agents sampled with."""
    cfg = from_dict({"env": "Swimmer-v4", "agents": 2, "iterations": 1, "steps": 128, "hidden": [4]})
    write_config(tmp_path, cfg)
    pool, server = build(cfg)
    run_round(pool, server)
    checkpoint.save(checkpoint.path_for(tmp_path / "checkpoints", 1), server.state)
    pol, msg = load_policy(tmp_path), server.open_round()
    agents_norm = ObsNormalizer.of(msg.moments, cfg.agent.obs_clip)
    assert np.array_equal(pol.theta, msg.rows[0])
    assert np.array_equal(pol.norm.mean, agents_norm.mean) and np.array_equal(pol.norm.std, agents_norm.std)
    assert pol.norm.clip == agents_norm.clip


def _observations() -> np.ndarray:
    obs = np.random.default_rng(0).normal(size=(64, 8)) * 2.0
    obs[:4] *= 1e3  # far outside the moments: the clip must act
    return obs


def _exported_means(out, obs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Mean actions of the state_dict's module and of the TorchScript one."""
    x = torch.from_numpy(obs)
    with torch.no_grad(), warnings.catch_warnings():
        warnings.simplefilter("ignore", DeprecationWarning)  # torch 2.13 deprecates torch.jit.load
        return load_exported(out)(x).numpy(), torch.jit.load(str(out / "policy.ts"))(x).numpy()


def test_export_reproduces_the_flat_theta_policy_with_its_normalisation(run, tmp_path, capsys):
    out = tmp_path / "exp"
    assert main(["export", str(run), "--out", str(out)]) == 0
    assert sorted(p.name for p in out.iterdir()) == ["policy.json", "policy.pt", "policy.ts"]
    pol, obs = load_policy(run), _observations()
    assert pol.norm is not None
    expected = pol.mean(obs)
    for got in _exported_means(out, obs):
        assert got.dtype == np.float64 and np.abs(got - expected).max() < 1e-12
        # the export is only right with the normalisation: without it the actions differ
        assert np.abs(got - pol.policy.numpy_mean(pol.theta, obs)).max() > 1e-3
    spec = json.loads((out / "policy.json").read_text())
    assert (spec["env"], spec["obs_dim"], spec["act_dim"], spec["hidden"]) == ("Swimmer-v4", 8, 2, [8, 8])
    assert (spec["activation"], spec["output"], spec["round"]) == ("relu", "linear", 2)
    assert spec["log_std"] == pol.log_std.tolist() and spec["obs_norm"]["mean"] == pol.norm.mean.tolist()
    assert spec["obs_norm"]["clip"] == 10.0 and "torch" in spec["versions"]


def test_export_of_a_run_without_obs_norm_sees_raw_observations(tmp_path, capsys):
    run = _simulate(tmp_path / "plain", "--set", "obs_norm=false")
    assert main(["export", str(run), "--round", "1"]) == 0
    out = run / "export" / "round_000001"
    pol, obs = load_policy(run, 1), _observations()
    assert pol.norm is None and json.loads((out / "policy.json").read_text())["obs_norm"] is None
    for got in _exported_means(out, obs):
        assert np.abs(got - pol.policy.numpy_mean(pol.theta, obs)).max() < 1e-12


def _drop_checkpoints(run):
    for p in (run / "checkpoints").glob("round_*.npz"):
        p.unlink()


def _clone_of_results(run):
    """What a clone of results/ holds of a complete run: its final export, no checkpoints."""
    assert main(["export", str(run)]) == 0
    _drop_checkpoints(run)


def test_a_run_without_checkpoints_is_evaluated_from_its_export_bit_for_bit(run, tmp_path, capsys):
    mine = shutil.copytree(run, tmp_path / "run")
    _clone_of_results(mine)
    pol, theirs = load_policy(mine), load_policy(run)
    assert pol.round == 2 and pol.checkpoint == mine / "export" / "round_000002"
    assert np.array_equal(pol.theta, theirs.theta) and pol.norm.clip == theirs.norm.clip
    assert np.array_equal(pol.norm.mean, theirs.norm.mean) and np.array_equal(pol.norm.std, theirs.norm.std)
    capsys.readouterr()
    got, want = (_eval_json(capsys, str(r), "--episodes", "1", "--seed", "5") for r in (mine, run))
    assert got["deterministic"] == want["deterministic"] and got["stochastic"] == want["stochastic"]
    files = {p: p.read_bytes() for p in pol.checkpoint.iterdir()}
    assert main(["export", str(mine)]) == 0  # re-exporting the export would overwrite its record of where it came from
    assert "is the export this policy was read from: nothing written" in capsys.readouterr().out
    assert {p: p.read_bytes() for p in pol.checkpoint.iterdir()} == files


def test_an_export_without_obs_norm_loads_without_a_normaliser(tmp_path, capsys):
    run = _simulate(tmp_path / "plain", "--set", "obs_norm=false")
    want = load_policy(run)
    _clone_of_results(run)
    pol = load_policy(run)
    assert pol.norm is None and np.array_equal(pol.theta, want.theta)


def _export_file(run, name):
    return run / "export" / "round_000002" / name


def _edit_export_json(run, **changes):
    _clone_of_results(run)
    doc = json.loads(_export_file(run, "policy.json").read_text())
    doc.update(changes)
    _export_file(run, "policy.json").write_text(json.dumps(doc))


def _edit_export_tensor(run, name, edit):
    _clone_of_results(run)
    state = torch.load(_export_file(run, "policy.pt"), weights_only=True)
    state[name] = edit(state[name])
    torch.save(state, _export_file(run, "policy.pt"))


def _nan_weight(t):
    t = t.clone()
    t[0, 0] = float("nan")
    return t


def _replace_export_file(name, data):
    def spoil(run):
        _clone_of_results(run)
        _export_file(run, name).write_bytes(data)
    return spoil


def _export_of_other_hidden(run):
    _clone_of_results(run)
    _other_hidden(run)


def _export_under_other_obs_norm(run):
    _clone_of_results(run)
    (run / "config.yaml").write_text((run / "config.yaml").read_text().replace("obs_norm: true", "obs_norm: false"))


def _truncate_newest(run):
    p = checkpoint.path_for(run / "checkpoints", 2)
    p.write_bytes(p.read_bytes()[:300])


def _empty_newest(run):
    checkpoint.path_for(run / "checkpoints", 2).write_bytes(b"")


def _other_hidden(run):
    doc = yaml.safe_load((run / "config.yaml").read_text())
    doc["settings"]["hidden"] = [4]
    (run / "config.yaml").write_text(yaml.safe_dump(doc))


def _no_config(run):
    (run / "config.yaml").unlink()


@pytest.mark.parametrize("spoil,argv,message", [
    (lambda run: shutil.rmtree(run), [], "no such run directory"),
    (_no_config, [], "is not a run directory (no config.yaml)"),
    (_drop_checkpoints, [], "has no checkpoints (checkpoints/round_*.npz)"),
    (None, ["--round", "9"], "has no checkpoint of round 9; it has round(s) 1-2"),
    (_truncate_newest, [], "cannot read checkpoint"),
    (_empty_newest, [], "cannot read checkpoint"),
    (_other_hidden, [], "holds a theta of 164 parameters, but the run's config.yaml (Swimmer-v4, hidden [4]) makes a policy of 48"),
    (_clone_of_results, ["--round", "1"],
     "has no checkpoints (checkpoints/round_*.npz); its export/ holds round(s) 2"),
    (_replace_export_file("policy.pt", b"PK\x03\x04 not a zip"), [],
     "round_000002 is not a usable export: policy.pt cannot be read as a state_dict ("),
    (_replace_export_file("policy.json", b"[1, 2]"), [], "policy.json is not a fednpg-policy/1 description"),
    (lambda run: _edit_export_json(run, hidden=[16, 16]), [],
     "round_000002 holds a Swimmer-v4 policy (obs_dim 8, act_dim 2, hidden (16, 16), activation relu, output linear) "
     "that does not fit the run's config.yaml (Swimmer-v4, hidden [8, 8])"),
    (lambda run: _edit_export_json(run, obs_dim=10 ** 30), [], "does not fit the run's config.yaml"),
    (lambda run: _edit_export_json(run, obs_norm=None), [],
     "policy.json has no obs_norm, but policy.pt normalises its observations"),
    (lambda run: _edit_export_json(run, log_std=[0.0, 0.0]), [], "policy.json and policy.pt disagree on log_std"),
    (lambda run: _edit_export_tensor(run, "net.0.weight", _nan_weight), [],
     "policy.pt's net.0.weight has NaN or infinite entries"),
    (lambda run: _edit_export_tensor(run, "net.0.weight", lambda t: t.float()), [],
     "policy.pt's net.0.weight is not a float64 tensor of shape (8, 8)"),
    (lambda run: _edit_export_tensor(run, "obs_std", lambda t: -t), [], "has a std that is not positive"),
    (lambda run: _edit_export_tensor(run, "obs_clip", lambda t: t + 1), [],
     "its normaliser clips at 11, the run's config.yaml at 10"),
    (_export_of_other_hidden, [], "that does not fit the run's config.yaml (Swimmer-v4, hidden [4])"),
    (_export_under_other_obs_norm, [], "normalises its observations, but the run's config.yaml has obs_norm=false"),
])
def test_bad_input_is_one_line_error(run, tmp_path, capsys, spoil, argv, message):
    mine = shutil.copytree(run, tmp_path / "run")
    if spoil:
        spoil(mine)
    for command in (["eval", str(mine), "--episodes", "1"], ["export", str(mine)]):
        assert main([*command, *argv]) == 2
        err = capsys.readouterr().err.strip()
        assert err.startswith("fednpg: error: ") and message in err and len(err.splitlines()) == 1, err


def test_video_without_imageio_ffmpeg_names_the_package(run, capsys, monkeypatch):
    monkeypatch.setitem(sys.modules, "imageio_ffmpeg", None)  # as if not installed
    assert main(["eval", str(run), "--episodes", "1", "--video", "x.mp4"]) == 2
    err = capsys.readouterr().err.strip()
    assert "pip install imageio imageio-ffmpeg" in err and len(err.splitlines()) == 1


def test_video_without_a_working_gl_backend_says_so(run, tmp_path, capsys, monkeypatch):
    monkeypatch.setattr(render, "_imageio", lambda: None)
    monkeypatch.setenv("MUJOCO_GL", "no-such-backend")
    assert main(["eval", str(run), "--episodes", "1", "--video", str(tmp_path / "x.mp4")]) == 2
    err = capsys.readouterr().err.strip()
    assert "cannot render: no offscreen OpenGL works here (MUJOCO_GL=no-such-backend" in err
    assert len(err.splitlines()) == 1 and not (tmp_path / "x.mp4").exists()


@pytest.mark.slow
def test_video_of_the_first_deterministic_episode(run, tmp_path, capsys, monkeypatch):
    """About 100 s of software rendering (1001 frames); needs imageio-ffmpeg and EGL or OSMesa."""
    imageio = pytest.importorskip("imageio.v2")
    pytest.importorskip("imageio_ffmpeg")
    monkeypatch.setenv("MUJOCO_GL", os.environ.get("MUJOCO_GL", ""))  # select_gl sets it: restored after
    video = tmp_path / "ep.mp4"
    plain = _eval_json(capsys, str(run), "--episodes", "1")
    filmed = _eval_json(capsys, str(run), "--episodes", "1", "--video", str(video))
    assert filmed["deterministic"] == plain["deterministic"]  # rendering leaves the dynamics alone
    frames = imageio.mimread(video, memtest=False)
    assert len(frames) == 1000 and frames[0].shape == (480, 480, 3)
