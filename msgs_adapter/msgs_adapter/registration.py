"""Registrations, and every server broadcast bound to the registrations it answers.

An agent registers with a fresh random nonce and its start time ``t``. The server keeps the
newest registration of each agent and names every registered agent's nonce in each of its
broadcasts (``reg=0:<nonce>,1:<nonce>``, inside the signature). An agent acts only on a
broadcast that names its own nonce: one issued after the server heard this agent process.

Round numbers alone cannot do this. A federation resumed from its checkpoint (``fednpg run
--resume --iterations more``) repeats round numbers of its first launch, under the same run
id, so a recorded ``done=1`` of that launch, replayed, would stop the agents of the extended
run, and a replayed old global would choose a restarting agent's restore point. A message
signed before an agent process started cannot name that process's nonce.

A replayed old registration of an agent (validly signed, same run) must not take its slot
back from the running process either: the newest ``t`` wins, ties keep the first heard.
"""
from __future__ import annotations

import dataclasses
import math
from typing import NamedTuple

from .envelope import Envelope

ACK = "reg"  # label key of a broadcast: agent:nonce of every registration it answers


class Registration(NamedTuple):
    agent: int
    d: int
    update_topic: str
    node: str
    nonce: str
    t: float
    algo: str | None
    rho: float | None


def parse(info: object) -> Registration:
    """A registration's fields, checked; ValueError (one line) if one is missing or malformed."""
    if not isinstance(info, dict):
        raise ValueError(f"a registration is a JSON object, not {type(info).__name__}")
    try:
        agent, d, topic = int(info["agent"]), int(info["d"]), str(info["update_topic"])
        t = float(info.get("t", 0.0))
        rho = float(info["rho"]) if "rho" in info else None
    except KeyError as err:
        raise ValueError(f"no {err.args[0]!r}") from None
    except (TypeError, ValueError, OverflowError) as err:
        raise ValueError(str(err).splitlines()[0] if str(err) else type(err).__name__) from None
    nonce = str(info.get("nonce", ""))
    if nonce and not nonce.isalnum():
        raise ValueError(f"nonce {nonce[:20]!r} is not alphanumeric")
    if not math.isfinite(t) or (rho is not None and not math.isfinite(rho)):
        raise ValueError("t or rho is not finite")
    return Registration(agent, d, topic, str(info.get("node", "")), nonce, t,
                        str(info["algo"]) if "algo" in info else None, rho)


class Registry:
    """The newest registration of each agent, and the ``reg=`` value that acknowledges them."""

    def __init__(self) -> None:
        self.by_agent: dict[int, Registration] = {}

    def offer(self, reg: Registration) -> str:
        """``new`` (first of this agent), ``renewed`` (a later start of it), ``same`` (the one
        held, heard again) or ``older`` (a replay of an earlier start, or a clock gone back)."""
        held = self.by_agent.get(reg.agent)
        if held is not None and (reg.nonce, reg.t) == (held.nonce, held.t):
            return "same"
        if held is not None and reg.t <= held.t:
            return "older"
        self.by_agent[reg.agent] = reg
        return "new" if held is None else "renewed"

    def ack(self) -> str:
        return ",".join(f"{a}:{r.nonce}" for a, r in sorted(self.by_agent.items()) if r.nonce)


def acknowledged(env: Envelope, ack: str) -> Envelope:
    """``env`` naming the registrations ``ack`` (before it is signed)."""
    return dataclasses.replace(env, extra={**env.extra, ACK: ack}) if ack else env


def answers(env: Envelope, agent: int, nonce: str) -> bool:
    """The broadcast was issued for this agent process: it names its registration's nonce."""
    return f"{agent}:{nonce}" in env.extra.get(ACK, "").split(",")
