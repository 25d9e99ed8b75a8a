"""Registrations and the binding of broadcasts to them (msgs_adapter.registration)."""
from __future__ import annotations

import numpy as np
import pytest

from msgs_adapter.envelope import make
from msgs_adapter.registration import Registry, acknowledged, answers, parse

INFO = {"agent": 1, "d": 8, "update_topic": "/fednpg/agent_1/update", "node": "/fednpg_agent_1",
        "nonce": "ab12cd34ef56ab78", "t": 100.0, "algo": "admm", "rho": 0.1}


def test_the_newest_start_of_an_agent_holds_its_slot():
    reg = Registry()
    first = parse(INFO)
    assert reg.offer(first) == "new" and reg.offer(first) == "same"
    later = parse({**INFO, "nonce": "0" * 16, "t": 200.0})
    assert reg.offer(later) == "renewed"
    assert reg.offer(first) == "older"  # a replay of the first start takes nothing back
    assert reg.offer(parse({**INFO, "nonce": "1" * 16, "t": 200.0})) == "older"  # a tie keeps the first heard
    assert reg.by_agent[1] == later and reg.ack() == "1:" + "0" * 16


def test_a_broadcast_answers_only_the_registrations_it_names():
    reg = Registry()
    for a in (0, 1):
        reg.offer(parse({**INFO, "agent": a, "nonce": f"{a}" * 16}))
    g = acknowledged(make("global", "admm", 3, [np.zeros(4), np.zeros(4)]), reg.ack())
    assert answers(g, 0, "0" * 16) and answers(g, 1, "1" * 16)
    assert not answers(g, 1, "0" * 16) and not answers(g, 2, "2" * 16)
    assert not answers(make("global", "admm", 3, [np.zeros(4), np.zeros(4)]), 0, "0" * 16)  # names none


@pytest.mark.parametrize("bad, why", [
    ([1, 2], "JSON object"), ({**INFO, "agent": "x"}, "invalid literal"), ({"agent": 1}, "no 'd'"),
    ({**INFO, "nonce": "0:1,2"}, "not alphanumeric"), ({**INFO, "t": "nan"}, "not finite"),
    ({**INFO, "rho": [1]}, "must be a string or a real number"),
])
def test_a_malformed_registration_is_one_line(bad, why):
    with pytest.raises(ValueError, match=why) as err:
        parse(bad)
    assert "\n" not in str(err.value)
