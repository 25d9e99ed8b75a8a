"""Ed25519 signatures: who sent a message, unaltered, for this round and kind; key files."""
from __future__ import annotations

import dataclasses
import stat

import numpy as np
import pytest

from fednpg.cli import main
from msgs_adapter.checks import ConfigError
from msgs_adapter.envelope import EnvelopeError, build, make
from msgs_adapter.signing import Signer, Verifier, init_keys


@pytest.fixture(scope="module")
def fleet(tmp_path_factory):
    keys = tmp_path_factory.mktemp("keys") / "fleet"
    init_keys(keys, [0, 1])
    return keys, {n: Signer.load(keys, n) for n in ("server", "agent_0", "agent_1")}, Verifier.load(keys)


def update(agent=0, rnd=3, scale=1.0):
    rng = np.random.default_rng(agent)
    return make("update", "admm", rnd, [scale * rng.standard_normal(5), rng.standard_normal(5)], agent=agent,
                eps=1, steps=10, stats=np.array([10.0, 0.5, 2.0]))


def received(env):
    """What the other end parses: the label text and the payload, as from the wire."""
    return build(env.label(), np.concatenate([env.rows.ravel(), env.stats]), env.rows.shape)


def test_key_files_are_private_and_never_overwritten(fleet, tmp_path):
    keys, _, _ = fleet
    assert sorted(p.name for p in keys.iterdir()) == sorted(
        f"{n}.{e}" for n in ("server", "agent_0", "agent_1") for e in ("key", "pub"))
    assert stat.S_IMODE((keys / "agent_0.key").stat().st_mode) == 0o600
    assert stat.S_IMODE(keys.stat().st_mode) == 0o700
    with pytest.raises(ConfigError, match="never overwritten"):
        init_keys(keys, [0])
    assert main(["keys", "init", str(tmp_path / "k"), "--agents", "0-2,5"]) == 0
    assert sorted(p.stem for p in (tmp_path / "k").glob("*.pub")) == ["agent_0", "agent_1", "agent_2", "agent_5",
                                                                      "server"]


def test_a_signed_message_verifies_after_the_wire(fleet):
    _, signers, verifier = fleet
    env = signers["agent_0"].sign(update())
    assert "sig=" in env.label() and verifier.check(received(env)) is None
    assert verifier.check(received(signers["server"].sign(make("global", "admm", 3, [np.ones(5), np.ones(5)])))) \
        is None


@pytest.mark.parametrize("attack,reason", [
    ("unsigned", "unsigned: kind=update round=3 claims to be from agent_0 and carries no signature"),
    ("other agent's key", "forged: kind=update round=3 claims to be from agent_0, signed by agent_1"),
    ("payload altered", "forged: kind=update round=3 claims to be from agent_0, signed by no key"),
    ("stats altered", "forged: kind=update round=3 claims to be from agent_0, signed by no key"),
    ("replayed into another round", "forged: kind=update round=4 claims to be from agent_0, signed by no key"),
    ("unknown agent", "unsigned: kind=update round=3 claims to be from agent_7, which has no key"),
])
def test_what_does_not_verify_is_named(fleet, attack, reason):
    _, signers, verifier = fleet
    good = signers["agent_0"].sign(update())
    env = {
        "unsigned": update(),
        "other agent's key": signers["agent_1"].sign(update()),
        "payload altered": dataclasses.replace(good, rows=good.rows * 1e6),
        "stats altered": dataclasses.replace(good, stats=good.stats + 1.0),
        "replayed into another round": dataclasses.replace(good, round=4),
        "unknown agent": signers["agent_0"].sign(update(agent=7)),
    }[attack]
    assert verifier.check(env).startswith(reason)


def test_registrations_are_signed_by_the_agent_they_name(fleet):
    _, signers, verifier = fleet
    info = {"agent": 0, "d": 5, "update_topic": "/fednpg/agent_0/update"}
    assert verifier.check_registration(signers["agent_0"].sign_fields(info)) is None
    hijack = signers["agent_1"].sign_fields(info)
    assert verifier.check_registration(hijack).startswith("forged: registration claims to be from agent_0, "
                                                          "signed by agent_1")
    assert verifier.check_registration(info).startswith("unsigned")
    moved = {**signers["agent_0"].sign_fields(info), "update_topic": "/rogue"}
    assert verifier.check_registration(moved).startswith("forged")


def test_missing_or_bad_keys_are_one_line_errors(tmp_path):
    with pytest.raises(ConfigError, match="cannot read private key"):
        Signer.load(tmp_path, "agent_0")
    init_keys(tmp_path / "k", [0])
    with pytest.raises(ConfigError, match="no public key for agent_3"):
        Verifier.load(tmp_path / "k", ["agent_0", "agent_3"])


def test_no_agent_key_can_vouch_for_a_broadcast(fleet):
    """A global is the server's: one naming an agent does not even decode, and one signed by an
    agent's key is a forgery; an agent trusts the server's public key only."""
    keys, signers, verifier = fleet
    with pytest.raises(EnvelopeError, match="server broadcast and carries no agent key"):
        make("global", "admm", 3, [np.ones(5), np.ones(5)], agent=1, done=1)
    fake = signers["agent_1"].sign(make("global", "admm", 3, [np.ones(5), np.ones(5)], done=1))
    assert verifier.check(received(fake)).startswith("forged: kind=global round=3 claims to be from server, "
                                                     "signed by agent_1")
    assert sorted(Verifier.load(keys, ["server"]).keys) == ["server"]


def test_a_local_run_gives_each_node_only_its_own_private_key(tmp_path):
    from fednpg.launch import keys_dir, node_keys
    from msgs_adapter.signing import provision_keys
    provision_keys(keys_dir(tmp_path), [0, 1])
    assert sorted(p.name for p in keys_dir(tmp_path).glob("*")) == ["agent_0.pub", "agent_1.pub", "nodes",
                                                                    "server.pub"]
    assert sorted(p.name for p in node_keys(tmp_path, "agent_1").iterdir()) == ["agent_1.key", "server.pub"]
    assert sorted(p.name for p in node_keys(tmp_path, "server").iterdir()) == ["agent_0.pub", "agent_1.pub",
                                                                               "server.key"]
    assert stat.S_IMODE(node_keys(tmp_path, "agent_1").stat().st_mode) == 0o700
    assert Verifier.load(keys_dir(tmp_path)).keys.keys() == {"server", "agent_0", "agent_1"}


def test_a_run_id_binds_every_message_to_its_federation(fleet):
    """Robots keep their keys from one training run to the next, and rounds repeat: a message
    validly signed in another run (or in none) is refused, named as such."""
    keys, _, _ = fleet
    now, before = (Signer.load(keys, "agent_0", run) for run in ("aaaa", "bbbb"))
    verifier = Verifier.load(keys, run="aaaa")
    msg = now.sign(update())
    assert msg.extra["run"] == "aaaa" and verifier.check(received(msg)) is None
    assert verifier.check(received(before.sign(update()))).startswith(
        "other run: kind=update round=3 from agent_0 is validly signed but of run bbbb, this federation is run aaaa")
    assert verifier.check(received(Signer.load(keys, "agent_0").sign(update()))).startswith("other run")
    assert Verifier.load(keys).check(received(before.sign(update()))) is None  # no run id: not checked
    altered = dataclasses.replace(msg, extra={**msg.extra, "run": "bbbb"})  # the run is under the signature
    assert verifier.check(received(altered)).startswith("forged")
    reg = {"agent": 0, "d": 5, "update_topic": "/fednpg/agent_0/update"}
    assert verifier.check_registration(now.sign_fields(reg)) is None
    assert verifier.check_registration(before.sign_fields(reg)).startswith("other run: registration")
