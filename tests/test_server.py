"""The server state machine: aggregation, rejections, selection, quorum, checkpoints."""
from __future__ import annotations

import math

import numpy as np
import pytest

from fednpg_server_node import checkpoint
from fednpg_server_node.aggregation import trust_region_step
from fednpg_server_node.config import ServerConfig
from fednpg_server_node.server import FedServer, RoundResult
from msgs_adapter.checks import ConfigError
from msgs_adapter.envelope import Envelope, make

from answering import take

D = 6


def server(algo="admm", agents=(0, 1, 2), **kw) -> tuple[FedServer, list[str]]:
    """Algorithm 1's step unless a test asks for the line search (tested on its own below),
    and raw observations."""
    kw.setdefault("step", "paper")
    kw.setdefault("obs_norm", False)  # the moments block has its own tests (test_obs_norm.py)
    log: list[str] = []
    srv = FedServer.fresh(ServerConfig(algo=algo, **kw), list(agents), np.zeros(D), log=log.append)
    return srv, log


def update(agent, rnd, y, g, algo="admm", **extra) -> Envelope:
    return make("update", algo, rnd, [np.asarray(y, float), np.asarray(g, float)], agent=agent,
                eps=1, ret=float(agent), steps=10, **extra)


def test_admm_round_averages_and_steps():
    srv, _ = server()
    srv.open_round()
    rng = np.random.default_rng(0)
    ys = [rng.standard_normal(D) for _ in range(3)]
    gs = [y + 0.1 for y in ys]
    for a in range(3):
        assert take(srv, update(a, 1, ys[a], gs[a])) is None
    assert srv.phase_complete()
    res = srv.close_phase()
    assert isinstance(res, RoundResult)
    y = np.mean(ys, axis=0)
    alpha = math.sqrt(2 * 3 * 0.01 / (np.sum(gs, axis=0) @ y))
    assert np.allclose(res.theta, alpha * y) and np.allclose(res.y, y)
    assert res.uplink_bytes == {0: 2 * D * 8, 1: 2 * D * 8, 2: 2 * D * 8}
    assert res.mean_return == pytest.approx(1.0) and res.env_steps == 30


@pytest.mark.parametrize("denom_sign", [-1.0, 0.0, np.nan])
def test_non_positive_denominator_takes_no_step(denom_sign):
    theta = np.ones(3)
    y = np.array([1.0, 0.0, 0.0])
    g = np.array([denom_sign, 5.0, 5.0])
    step = trust_region_step(theta, y, g, 2, 0.01, 1.0)
    assert np.array_equal(step.theta, theta) and step.alpha == 0.0
    assert "not positive" in step.skipped


def test_rejections_are_counted_and_never_aggregated():
    srv, log = server(agents=(0, 1))
    srv.open_round()
    good0, good1 = update(0, 1, np.ones(D), np.ones(D)), update(1, 1, np.ones(D), np.ones(D))
    bad = {
        "unknown agent": update(7, 1, np.ones(D), np.ones(D)),
        "stale": update(0, 0, 1e6 * np.ones(D), np.ones(D)),
        "wrong algo": update(0, 1, np.ones(D), np.ones(D), algo="fedppo"),
        "wrong size": update(0, 1, np.ones(D + 1), np.ones(D + 1)),
        "wrong phase": make("delta", "admm", 1, np.ones(D), agent=0),
    }
    for category, msg in bad.items():
        reason = take(srv, msg)
        assert reason is not None and reason.startswith(category), (category, reason)
    assert take(srv, good0) is None
    assert take(srv, update(0, 1, 1e6 * np.ones(D), np.ones(D))).startswith("duplicate")
    assert take(srv, good1) is None
    assert take(srv, good1) is None and srv.uplink[1] == good1.payload_bytes  # a resend: taken once, no rejection
    res = srv.close_phase()
    assert np.allclose(res.y, np.ones(D))  # none of the bad vectors got in
    assert sum(srv.state.rejected.values()) == 6 and srv.state.rejected["duplicate"] == 1
    assert len([line for line in log if line.startswith("rejected:")]) == 6


def test_missing_agent_round_closes_with_the_others():
    srv, log = server()
    srv.open_round()
    take(srv, update(0, 1, np.ones(D), np.ones(D)))
    take(srv, update(2, 1, 3 * np.ones(D), np.ones(D)))
    assert not srv.phase_complete() and srv.missing() == [1]
    res = srv.close_phase()  # the driver's deadline passed
    assert res.participants == [0, 2] and np.allclose(res.y, 2 * np.ones(D))
    assert any("no answer from agent(s) [1]" in line for line in log)
    assert srv.open_round().round == 2


def test_admm_averages_the_latest_y_i_of_every_agent_heard_from():
    """An agent that does not answer keeps its last y_i in the average, and the next
    broadcast names the agents whose new y_i went in (so each agent knows which it is)."""
    srv, _ = server()
    assert "used" not in srv.open_round().extra
    ys = [np.full(D, 1.0), np.full(D, 2.0), np.full(D, 6.0)]
    for a in range(3):
        take(srv, update(a, 1, ys[a], np.ones(D)))
    srv.close_phase()
    assert srv.open_round().extra["used"] == "0,1,2"
    take(srv, update(0, 2, np.full(D, 4.0), np.ones(D)))
    res = srv.close_phase()
    assert res.participants == [0] and np.allclose(res.y, (4.0 + 2.0 + 6.0) / 3)
    assert srv.open_round().extra["used"] == "0"


def test_quorum_not_met_rebroadcasts_same_round():
    srv, log = server(min_agents=2)
    first = srv.open_round()
    take(srv, update(0, 1, np.ones(D), np.ones(D)))
    assert srv.close_phase() is None
    assert srv.current_round == 1 and srv.broadcast is first and "re-broadcasting" in log[-1]
    take(srv, update(1, 1, np.ones(D), np.ones(D)))
    assert isinstance(srv.close_phase(), RoundResult)


def test_quorum_under_selection_is_at_most_the_selected_count_and_says_so():
    """fraction 0.5 of 4 agents selects 2; min_agents 3 asks for both, and the log (and the ROS
    server's error after quorum_timeout_s) names that quorum, not one no round could reach."""
    srv, log = server(agents=range(4), fraction=0.5, min_agents=3, seed=0)
    msg = srv.open_round()
    sel = [int(a) for a in msg.extra["agents"].split(",")]
    take(srv, update(sel[0], 1, np.ones(D), np.ones(D)))
    assert srv.quorum == 2 and srv.close_phase() is None
    assert "1 of 2 agents answered, quorum is 2 (min_agents 3, 2 selected)" in log[-1], log[-1]
    take(srv, update(sel[1], 1, np.ones(D), np.ones(D)))
    assert isinstance(srv.close_phase(), RoundResult)


def test_selection_is_seeded_and_sized():
    picks = []
    for _ in range(2):
        srv, _ = server(agents=range(8), fraction=0.5, seed=3)
        rounds = []
        for k in range(4):
            msg = srv.open_round()
            sel = [int(a) for a in msg.extra["agents"].split(",")]
            rounds.append(sel)
            for a in sel:
                take(srv, update(a, k + 1, np.ones(D), np.ones(D)))
            srv.close_phase()
        picks.append(rounds)
    assert picks[0] == picks[1]
    assert all(len(s) == 4 for s in picks[0]) and len({tuple(s) for s in picks[0]}) > 1


def test_unselected_agent_is_rejected():
    srv, _ = server(agents=range(4), fraction=0.5, seed=0)
    msg = srv.open_round()
    left_out = sorted(set(range(4)) - {int(a) for a in msg.extra["agents"].split(",")})
    assert take(srv, update(left_out[0], 1, np.ones(D), np.ones(D))).startswith("not selected")


def test_checkpoint_restores_exactly(tmp_path):
    srv, _ = server(agents=range(6), fraction=0.5, seed=11)
    rng = np.random.default_rng(0)

    def play(s, rnd):
        msg = s.open_round()
        for a in map(int, msg.extra["agents"].split(",")):
            take(s, update(a, rnd, rng.standard_normal(D), np.ones(D)))
        return s.close_phase(), msg

    play(srv, 1)
    path = checkpoint.save(tmp_path / "c.npz", srv.state, {"algo": "admm"})
    state, meta = checkpoint.load(path)
    assert meta == {"algo": "admm"} and state.round == 1
    twin = FedServer(ServerConfig(algo="admm", fraction=0.5, seed=11, step="paper", obs_norm=False), list(range(6)),
                     state)
    assert np.array_equal(twin.state.theta, srv.state.theta) and np.array_equal(twin.state.y, srv.state.y)
    assert state.used == srv.state.used and sorted(state.y_agents) == sorted(srv.state.y_agents)
    rng_state = rng.bit_generator.state
    a, _ = play(srv, 2)
    rng.bit_generator.state = rng_state
    b, _ = play(twin, 2)
    assert np.array_equal(a.theta, b.theta) and np.array_equal(a.y, b.y)  # the y_i cache came back too


def test_corrupt_checkpoint_is_a_one_line_error(tmp_path):
    bad = tmp_path / "bad.npz"
    bad.write_bytes(b"not a checkpoint")
    with pytest.raises(ValueError, match="cannot read checkpoint"):
        checkpoint.load(bad)


def test_distributed_cg_equals_direct_solve():
    rng = np.random.default_rng(5)
    hs = []
    for _ in range(3):
        a = rng.standard_normal((D, D))
        hs.append(a @ a.T + np.eye(D))
    gs = [rng.standard_normal(D) for _ in range(3)]
    srv, _ = server("fednpg-cg", cg_iters=D, cg_tol=1e-30)
    srv.open_round()
    for a in range(3):
        take(srv, make("grad", "fednpg-cg", 1, gs[a], agent=a, eps=0, steps=1))
    out, trips = srv.close_phase(), 0
    while not isinstance(out, RoundResult):
        trips += 1
        for a in range(3):
            assert take(srv, make("fvp", "fednpg-cg", 1, hs[a] @ out.rows[0], agent=a, it=out.extra["it"])) is None
        out = srv.close_phase()
    assert trips == D and out.cg_iterations == D
    assert np.allclose(out.y, np.linalg.solve(sum(hs), sum(gs)), rtol=1e-8)
    assert out.uplink_bytes[0] == (1 + D) * D * 8


def test_dense_fednpg_solves_averaged_hessian():
    rng = np.random.default_rng(6)
    a = rng.standard_normal((D, D))
    h = a @ a.T + np.eye(D)
    g = rng.standard_normal(D)
    srv, _ = server("fednpg", agents=(0,))
    srv.open_round()
    take(srv, make("hessian", "fednpg", 1, [g[None, :], h], agent=0, eps=0, steps=1))
    res = srv.close_phase()
    assert np.allclose(res.y, np.linalg.solve(h, g))
    assert res.uplink_bytes[0] == (D + D * D) * 8


def test_run_log_resumes_metrics_and_keeps_newest_checkpoints(tmp_path):
    from fednpg_server_node.run_log import RunRecorder

    def play(rec, srv):
        srv.open_round()
        for a in range(3):
            take(srv, update(a, srv.current_round, np.ones(D), np.ones(D)))
        return rec.record(srv.close_phase(), srv)

    srv, _ = server()
    rec = RunRecorder(tmp_path, keep_checkpoints=2, meta={"algo": "admm"})
    play(rec, srv), play(rec, srv), play(rec, srv)
    rec.close()
    assert sorted(p.name for p in (tmp_path / "checkpoints").iterdir()) == ["round_000002.npz", "round_000003.npz"]
    state, _ = checkpoint.load(checkpoint.latest(tmp_path / "checkpoints"))
    resumed = FedServer(ServerConfig(algo="admm", step="paper", obs_norm=False), [0, 1, 2], state)
    rec = RunRecorder(tmp_path, keep_checkpoints=2, meta={"algo": "admm"}, append=True)
    row = play(rec, resumed)
    rec.close()
    assert row["round"] == 4 and row["env_steps"] == 4 * 30
    lines = (tmp_path / "metrics.csv").read_text().splitlines()
    assert len(lines) == 5 and lines[0].startswith("round,") and lines[4].startswith("4,")
    # restarted from round 2's checkpoint: another branch, whose rounds 3 and 4 are not pruned
    # under the abandoned rounds 3 and 4, and a crash resumes it, not the abandoned one
    state, _ = checkpoint.load(checkpoint.path_for(tmp_path / "checkpoints", 3))
    state.round, state.theta = 2, state.theta + 1.0
    rec = RunRecorder(tmp_path, keep_checkpoints=2, meta={"algo": "admm"}, append=True, upto=2)
    branch = FedServer(ServerConfig(algo="admm", step="paper", obs_norm=False), [0, 1, 2], state)
    play(rec, branch)
    rec.close()
    ckdir = tmp_path / "checkpoints"
    assert sorted(p.name for p in ckdir.glob("*.npz")) == ["round_000003.npz"]
    assert sorted(p.name for p in (ckdir / "abandoned").iterdir()) == ["round_000003.npz", "round_000004.npz"]
    assert np.array_equal(checkpoint.load(checkpoint.latest(ckdir))[0].theta, branch.state.theta)
    assert [line.split(",")[0] for line in (tmp_path / "metrics.csv").read_text().splitlines()[1:]] == ["1", "2", "3"]


# ---- the line search (step=linesearch, the default) ------------------------------------
def ls_server(**kw):
    return server(step="linesearch", **kw)


def to_probe(srv, ys, gs, rnd=1):
    for a, (y, g) in enumerate(zip(ys, gs)):
        assert take(srv, update(a, rnd, y, g)) is None
    return srv.close_phase()


def test_line_search_takes_the_largest_step_within_the_kl_bound_with_a_gain():
    srv, _ = ls_server(agents=(0, 1))
    srv.open_round()
    ys = [np.full(D, 1.0), np.full(D, 3.0)]
    probe = to_probe(srv, ys, [np.ones(D), np.ones(D)])
    y = np.full(D, 2.0)
    assert probe.kind == "probe" and np.array_equal(probe.rows[0], y) and probe.extra["agents"] == "0,1"
    for a, c in ((0, 3.0), (1, 5.0)):
        assert take(srv, make("curv", "admm", 1, np.array([c]), agent=a)) is None
    trial = srv.close_phase()
    s_max = math.sqrt(2 * 0.01 / 4.0)
    steps = s_max * 0.8 ** np.arange(10)
    assert trial.kind == "trial" and np.allclose(trial.rows[0], steps)
    # the KL bound (1.5 delta) fails for the two longest steps; the third has a gain
    kl = np.array([0.03, 0.02, 0.014] + [0.01] * 7)
    gain = np.array([1.0, 1.0, 0.5] + [0.1] * 7)
    for a in (0, 1):
        assert take(srv, make("lsgain", "admm", 1, [gain + a, kl], agent=a)) is None
    res = srv.close_phase()
    assert isinstance(res, RoundResult)
    assert np.allclose(res.theta, steps[2] * y) and np.array_equal(res.y, y)
    assert res.ls_tries == 3 and res.ls_fraction == pytest.approx(0.64) and res.kl == pytest.approx(0.014)
    assert res.kl_round == 1 and res.gain == pytest.approx(1.0)
    assert res.uplink_bytes == {0: (2 * D + 1 + 20) * 8, 1: (2 * D + 1 + 20) * 8}


def test_line_search_keeps_theta_when_no_step_passes():
    srv, log = ls_server(agents=(0,))
    srv.open_round()
    to_probe(srv, [np.ones(D)], [np.ones(D)])
    take(srv, make("curv", "admm", 1, np.array([1.0]), agent=0))
    srv.close_phase()
    take(srv, make("lsgain", "admm", 1, [-np.ones(10), np.full(10, 0.001)], agent=0))
    res = srv.close_phase()
    assert np.array_equal(res.theta, np.zeros(D)) and res.alpha == 0.0 and res.kl == 0.0
    assert res.ls_tries == 10 and res.ls_fraction == 0.0 and "none of 10 steps" in res.skipped
    assert any("no step" in line for line in log)


def test_line_search_goes_on_without_stragglers_and_never_waits_for_ever():
    srv, log = ls_server()
    srv.open_round()
    to_probe(srv, [np.ones(D)] * 3, [np.ones(D)] * 3)
    take(srv, make("curv", "admm", 1, np.array([2.0]), agent=1))
    trial = srv.close_phase()  # the deadline passed: agents 0 and 2 did not answer
    assert trial.kind == "trial" and trial.extra["agents"] == "1"
    assert np.allclose(trial.rows[0][0], math.sqrt(2 * 0.01 / 2.0))
    assert any("no answer from agent(s) [0, 2] (curv)" in line for line in log)
    assert take(srv, make("lsgain", "admm", 1, [np.ones(10), np.zeros(10)], agent=0)).startswith("not selected")
    res = srv.close_phase()  # and nobody answered the trial
    assert np.array_equal(res.theta, np.zeros(D)) and "0 trial replies" in res.skipped
    assert srv.open_round().round == 2


def test_line_search_rejects_wrong_widths_and_non_positive_curvature():
    srv, _ = ls_server(agents=(0,))
    srv.open_round()
    to_probe(srv, [np.ones(D)], [np.ones(D)])
    assert take(srv, make("curv", "admm", 1, np.ones(2), agent=0)).startswith("wrong size")
    assert take(srv, make("lsgain", "admm", 1, [np.ones(10), np.ones(10)], agent=0)).startswith("wrong phase")
    take(srv, make("curv", "admm", 1, np.array([-1.0]), agent=0))
    res = srv.close_phase()
    assert isinstance(res, RoundResult) and "curvature" in res.skipped and res.alpha == 0.0


def test_fedppo_takes_no_line_search():
    srv, _ = ls_server(algo="fedppo", agents=(0,))
    srv.open_round()
    take(srv, make("delta", "fedppo", 1, np.ones(D), agent=0))
    assert isinstance(srv.close_phase(), RoundResult)


@pytest.mark.parametrize("key,value", [("eps", "abc"), ("ret", "nan"), ("steps", "1.5"), ("kl", "inf")])
def test_a_label_value_that_does_not_parse_is_rejected_not_a_crash(key, value):
    srv, _ = server(agents=(0,))
    srv.open_round()
    msg = make("update", "admm", 1, [np.ones(D), np.ones(D)], agent=0, **{key: value})
    assert take(srv, msg).startswith("malformed")
    assert srv.state.rejected["malformed"] == 1


def test_one_agent_cannot_dictate_the_step():
    """A curvature or KL no honest batch can give is rejected; and the line search needs
    the quorum in every phase, not only in the first."""
    srv, _ = ls_server(agents=(0, 1), min_agents=2)
    srv.open_round()
    to_probe(srv, [np.ones(D)] * 2, [np.ones(D)] * 2)
    assert take(srv, make("curv", "admm", 1, np.array([-1e-4]), agent=1)).startswith("malformed")
    assert take(srv, make("curv", "admm", 1, np.array([1e-4]), agent=0)) is None
    res = srv.close_phase()  # agent 1's answer never counted: one reply, quorum 2
    assert isinstance(res, RoundResult) and res.alpha == 0.0 and "quorum 2" in res.skipped
    srv.open_round()
    to_probe(srv, [np.ones(D)] * 2, [np.ones(D)] * 2, rnd=2)
    for a in (0, 1):
        take(srv, make("curv", "admm", 2, np.array([1.0]), agent=a))
    srv.close_phase()
    assert take(srv, make("lsgain", "admm", 2, [np.ones(10), -np.ones(10)], agent=1)).startswith("malformed")


def test_a_non_finite_direction_takes_no_step_and_keeps_y():
    """A singular mean H (dense FedNPG gives NaN on purpose) must not reach the wire."""
    srv, log = ls_server(algo="fednpg", agents=(0,))
    srv.open_round()
    take(srv, make("hessian", "fednpg", 1, [np.ones((1, D)), np.zeros((D, D))], agent=0))
    res = srv.close_phase()
    assert isinstance(res, RoundResult) and "not finite" in res.skipped
    assert np.array_equal(res.theta, np.zeros(D)) and np.array_equal(res.y, np.zeros(D))
    assert np.isfinite(srv.open_round().rows).all()


def test_resuming_into_an_older_metrics_file_keeps_its_rows_under_todays_columns(tmp_path):
    from fednpg_server_node.run_log import COLUMNS, RunRecorder
    (tmp_path / "metrics.csv").write_text("round,wall_time_s,env_steps,mean_return\n1,0.5,30,2.0\n")
    srv, _ = server()
    srv.state.round = 1
    rec = RunRecorder(tmp_path, keep_checkpoints=1, meta={}, append=True)
    srv.open_round()
    for a in range(3):
        take(srv, update(a, 2, np.ones(D), np.ones(D)))
    rec.record(srv.close_phase(), srv)
    rec.close()
    lines = (tmp_path / "metrics.csv").read_text().splitlines()
    assert lines[0] == ",".join(COLUMNS) and lines[1].startswith("1,0.5,30,2.0,") and lines[2].startswith("2,")


@pytest.mark.parametrize("screen", [0.0, 3.0])
@pytest.mark.parametrize("row", [0, 1], ids=["y_i", "g_i"])
def test_the_norm_screen_leaves_out_a_scaled_y_i_or_g_i(screen, row):
    """One authenticated agent sends y_i (or g_i, which sets Algorithm 1's step length) scaled
    by 1e3: with the screen it is counted and left out of y (the three others' mean), without
    it it is averaged in."""
    srv, log = server(agents=(0, 1, 2, 3), screen=screen)
    srv.open_round()
    rng = np.random.default_rng(5)
    rows = [[rng.standard_normal(D), rng.standard_normal(D)] for _ in range(4)]
    rows[2][row] = rows[2][row] * 1e3
    ys = [r[0] for r in rows]
    for a in range(4):
        assert take(srv, update(a, 1, *rows[a])) is None
    res = srv.close_phase()
    if screen:
        assert res.participants == [0, 1, 3] and srv.state.rejected["screened"] == 1
        assert np.allclose(res.y, np.mean([ys[0], ys[1], ys[3]], axis=0)) and 2 not in srv.state.y_agents
        assert any(line.startswith(f"rejected: screened: agent 2 round 1: ||update row{'s 1+' if row else ' 0'}||")
                   for line in log)
    else:
        assert res.participants == [0, 1, 2, 3] and np.allclose(res.y, np.mean(ys, axis=0))


def test_the_screen_setting_is_checked():
    with pytest.raises(ConfigError, match="screen must be in"):
        ServerConfig(screen=0.5)


def test_a_registration_that_cannot_join_is_refused_with_its_reason():
    """ADMM's mirror of lambda_i takes the agents' rho: an agent with another one is refused."""
    srv, _ = server(rho=0.1)
    assert srv.refuses(1, D) is None and srv.refuses(1, D, "admm", 0.1) is None
    assert srv.refuses(7, D).startswith("unknown agent")
    assert srv.refuses(1, D + 1).startswith("wrong size")
    assert srv.refuses(1, D, "fedppo", 0.1).startswith("wrong algo")
    assert srv.refuses(1, D, "admm", 0.01) == "wrong rho: agent 1 has rho=0.01, the server rho=0.1 (set both the same)"
    assert server("fedppo", rho=0.1)[0].refuses(1, D, "fedppo", 0.01) is None  # no lambda_i to mirror
