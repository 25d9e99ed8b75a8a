"""Federated observation normalisation: the moments block on the wire, the server's merge
and its checks, the agents' frozen input transform, checkpoints, replay and audit."""
from __future__ import annotations

import numpy as np
import pytest

from fednpg_agent_node.policy import GaussianPolicy
from fednpg_agent_node.rollout import ObsNormalizer, Sampler
from fednpg_agent_node.agent import policy_spec
from fednpg_server_node import checkpoint
from fednpg_server_node.config import ServerConfig
from fednpg_server_node.server import FedServer, RoundResult
from msgs_adapter.checks import ConfigError
from msgs_adapter.envelope import EnvelopeError, build, make
from msgs_adapter.moments import Moments

from answering import take

D, K = 6, 3
rng = np.random.default_rng(3)


def moments(n: int = 10, shift: float = 0.0) -> Moments:
    return Moments.of(rng.standard_normal((n, K)) * 2.0 + shift)


def update(agent: int, rnd: int, stats: np.ndarray | None, steps: int = 10):
    return make("update", "admm", rnd, [rng.standard_normal(D), rng.standard_normal(D)], agent=agent,
                eps=1, ret="1.0", steps=steps, stats=stats)


def test_stats_block_round_trips_and_its_checksum_covers_it():
    m = moments()
    env = update(0, 1, m.vector())
    assert env.extra["stats"] == str(1 + 2 * K) and env.payload_bytes == 8 * (2 * D + 1 + 2 * K)
    flat = np.concatenate([env.rows.ravel(), env.stats])
    back = build(env.label(), flat, env.rows.shape)
    np.testing.assert_array_equal(back.stats, m.vector())
    assert back.moments.count == 10
    flat[-1] += 1.0  # an M2 altered in transit
    with pytest.raises(EnvelopeError, match="checksum"):
        build(env.label(), flat, env.rows.shape)


@pytest.mark.parametrize("stats,reason", [
    (np.array([10.0, 0.0, 0.0, -1.0, 1.0]), "M2"),       # negative M2
    (np.array([2.5, 0.0, 1.0]), "count"),                 # fractional count
    (np.array([10.0, 0.0, 1.0, 1.0]), "1 \\+ 2k"),        # even length
])
def test_impossible_moments_do_not_decode(stats, reason):
    with pytest.raises(EnvelopeError, match=reason):
        update(0, 1, stats)


def test_a_later_phase_kind_carries_no_stats_block():
    with pytest.raises(EnvelopeError, match="no stats block"):
        make("curv", "admm", 1, np.array([1.0]), agent=0, stats=moments().vector())


def _server(**kw) -> FedServer:
    return FedServer.fresh(ServerConfig(algo="admm", step="paper", obs_norm=True, **kw), [0, 1], np.zeros(D),
                           obs_dim=K)


def test_server_merges_the_batches_moments_and_broadcasts_them_next_round():
    srv = _server()
    g = srv.open_round()
    assert g.moments.count == 0 and g.moments.mean.size == K
    batches = [rng.standard_normal((10, K)) + a for a in (0, 1)]
    for a in (1, 0):  # arrival order must not matter
        assert take(srv, update(a, 1, Moments.of(batches[a]).vector())) is None
    assert isinstance(srv.close_phase(), RoundResult)
    union = Moments.of(np.vstack(batches))
    got = srv.open_round().moments
    assert got.count == 20
    np.testing.assert_allclose(got.mean, union.mean, rtol=0, atol=1e-12)
    np.testing.assert_allclose(got.m2, union.m2, rtol=1e-12)


@pytest.mark.parametrize("case", ["missing", "wrong width", "count not steps"])
def test_server_rejects_a_reply_without_its_batchs_moments(case):
    srv = _server()
    srv.open_round()
    stats = {"missing": None, "wrong width": Moments.of(rng.standard_normal((10, K + 1))).vector(),
             "count not steps": Moments.of(rng.standard_normal((10_000, K))).vector()}[case]
    reason = take(srv, update(0, 1, stats))
    assert reason is not None and reason.split(":")[0] == ("malformed" if case == "count not steps" else "wrong size")
    assert srv.received == {}


def test_server_without_obs_norm_rejects_a_stats_block():
    srv = FedServer.fresh(ServerConfig(algo="admm", step="paper", obs_norm=False), [0], np.zeros(D))
    assert srv.open_round().stats.size == 0
    assert take(srv, update(0, 1, moments().vector())).startswith("wrong size")


def test_obs_norm_needs_moments_in_the_state(tmp_path):
    plain = FedServer.fresh(ServerConfig(algo="admm", obs_norm=False), [0], np.zeros(D)).state
    with pytest.raises(ConfigError, match="observation moments"):
        FedServer(ServerConfig(algo="admm", obs_norm=True), [0], plain)


def test_checkpoint_keeps_the_merged_moments(tmp_path):
    srv = _server()
    srv.open_round()
    for a in (0, 1):
        take(srv, update(a, 1, moments(shift=a).vector()))
    srv.close_phase()
    path = checkpoint.save(tmp_path / "c.npz", srv.state, {})
    back, _ = checkpoint.load(path)
    np.testing.assert_array_equal(back.obs.vector(), srv.state.obs.vector())
    plain = checkpoint.save(tmp_path / "p.npz", FedServer.fresh(ServerConfig(obs_norm=False), [0], np.zeros(D)).state,
                            {})
    assert checkpoint.load(plain)[0].obs is None


def test_the_policy_sees_the_frozen_normalised_observations():
    """With a mean that ignores the observation (zero weights), the trajectory does not depend
    on the normaliser, so the normalised batch must be exactly the transform of the raw one."""
    spec = policy_spec("Swimmer-v4", (8,))
    theta = np.zeros(spec.d)
    raw = Sampler("Swimmer-v4", GaussianPolicy(spec), 5).sample(theta, 300)
    norm = ObsNormalizer(raw.raw_moments.mean + 0.3, raw.raw_moments.std * 0.01, 10.0)  # some clip at 10
    seen = Sampler("Swimmer-v4", GaussianPolicy(spec), 5).sample(theta, 300, norm)
    np.testing.assert_array_equal(seen.obs, np.clip((raw.obs - norm.mean) / norm.std, -10, 10))
    np.testing.assert_array_equal(seen.last_obs, norm(raw.last_obs))
    assert (np.abs(seen.obs) == 10.0).any() and (np.abs(seen.obs) < 10.0).any()
    np.testing.assert_array_equal(seen.raw_moments.vector(), raw.raw_moments.vector())
    assert ObsNormalizer.of(Moments.empty((spec.obs_dim,)), 10.0) is None  # round 1: raw observations


def test_moments_that_would_poison_the_merge_are_refused():
    """Finite, honest-looking moments whose merge overflows (a mean of 1e200) would make every
    later broadcast non-finite, and the server unable to send one: refused at the door."""
    srv = _server()
    srv.open_round()
    poison = np.concatenate([[10.0], np.full(K, 1e200), np.ones(K)])
    reason = take(srv, update(0, 1, poison))
    assert reason is not None and "non-finite" in reason and srv.received == {}
    with pytest.raises(ValueError, match="finite"):
        Moments.from_vector(np.array([np.inf, 0.0, 1.0]))
