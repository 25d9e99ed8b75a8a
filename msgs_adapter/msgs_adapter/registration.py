"""Registrations, and every server broadcast bound to the registrations it answers.

An agent registers with a fresh random nonce. The server names, in each of its broadcasts
(``reg=0:<nonce>,1:<nonce>``, inside the signature), the nonces of the ``HELD`` registrations
of each agent it ranks highest (below). An agent acts only on a broadcast that names its own
nonce: one issued after the server heard this agent process.

Round numbers alone cannot do this. A federation resumed from its checkpoint (``fednpg run
--resume --iterations more``) repeats round numbers of its first launch, under the same run
id, so a recorded ``done=1`` of that launch, replayed, would stop the agents of the extended
run, and a replayed old global would choose a restarting agent's restore point. A message
signed before an agent process started cannot name that process's nonce.

Naming a dead process's nonce too gives nothing away: only that process would act on it. So
the server need not decide which of two validly signed registrations of an agent is the
newer from any agent's clock (a robot's clock may go back). It ranks them by the newest server
clock (``at=``, below) the registering process had heard, which the agent echoes, signed, in
its registration (``seen``): a process that heard a later broadcast started later, or lived
longer, than one that did not. A replay of an earlier process's registration echoes an older
clock, so it cannot push out of the ``HELD`` the registration of a process that has heard this
server. A process that has heard nothing yet echoes none and ranks by arrival among the
others that heard nothing; if ``HELD`` higher ones push it out (replays, or three earlier
processes of the agent that heard the server), it registers again once a broadcast or
waiting status not naming it tells it the server's clock (``node.py``): delayed by one
phase at most, never stopped, whatever is replayed after each of its registrations (the
red-team pass's finding: with arrival order alone, three old registrations replayed after
each of the agent's kept it unnamed until its ``server_timeout_s``). A process named from
its first registration registers again once, echoing the clock of the first message that
named it, so that replays of an earlier launch's registrations cannot push it out later
(after its last reply, the run's ``done=1`` would not name it). A server restarted with
its clock set back ranks its earlier launch's registrations above its own: its agents stop
at their ``server_timeout_s``, as they do for its broadcasts.

Nor can the server tell a replayed registration heard during a round from a restart's: it
re-sends the open phase's broadcast once for each (the agents answer from their cache), which
costs downlink: one re-send per phase for each distinct registration heard.

A broadcast also carries the server's clock at signing (``at=``, ns). An agent counts one as
a sign of its server's life only if it is later than every one it took before: a replay of
the open phase's broadcast, which names the agent's nonce like the server's own re-send,
repeats an old ``at=`` and cannot keep an agent waiting for a dead server (with keys: a
signed fleet also refuses a broadcast without one). The clock is compared only with itself,
and the server never stamps one not later than its last; a server restarted with its clock
set back makes the agents stop at their ``server_timeout_s``, never wait for ever. A copy
held back and delivered late still counts once.

The same three labels (``life_labels``) sign the server's waiting status before its first
round (``status.py``): the one stretch in which it broadcasts nothing, for as long as its
quorum takes.
"""
from __future__ import annotations

import json
import math
import re
from collections.abc import Mapping
from typing import NamedTuple

ACK = "reg"  # label key of a broadcast: agent:nonce of every registration it answers
WAIT = "wait"  # label key of a broadcast: seconds to its phase's deadline (round_timeout_s, changeable live)
SENT = "at"  # label key of a broadcast: the server's clock when it signed it, in ns
SEEN = "seen"  # key of a registration: the newest server clock (at=) its process had heard, in ns
PROTOCOL = 2  # key "protocol" of a registration: its wire protocol (2: phase ids ph=/ans=; none before them)
HELD = 3     # nonces named per agent: its registrations that heard the server latest
STAMP = re.compile(r"[0-9]{1,20}")  # at=: a uint64 of ns
NONCE = re.compile(r"[0-9a-f]{16}")  # secrets.token_hex(8), as the agent node makes it
MAX_CHARS = 4096  # a registration longer than this is not read (an honest one is a few hundred)


class Registration(NamedTuple):
    agent: int
    d: int
    update_topic: str
    node: str
    nonce: str
    algo: str | None
    rho: float | None
    seen: int = 0  # SEEN: 0 if it had heard none (or an agent older than SEEN)
    protocol: int | None = None  # None: an agent older than PROTOCOL


def parse(text: str) -> tuple[Registration, dict]:
    """A registration's fields, checked, and its JSON object (for the signature check);
    ValueError (one line) if it is too long, or a field is missing or malformed."""
    if len(text) > MAX_CHARS:
        raise ValueError(f"{len(text):,} characters, more than {MAX_CHARS:,}: not read")
    try:
        info = json.loads(text)
    except RecursionError:  # nested past the parser's depth: not a registration, and no crash
        raise ValueError("nested past the JSON parser's depth") from None
    if not isinstance(info, dict):
        raise ValueError(f"a registration is a JSON object, not {type(info).__name__}")
    try:
        agent, d, topic = int(info["agent"]), int(info["d"]), str(info["update_topic"])
        rho = float(info["rho"]) if "rho" in info else None
    except KeyError as err:
        raise ValueError(f"no {err.args[0]!r}") from None
    except (TypeError, ValueError, OverflowError) as err:
        raise ValueError(str(err).splitlines()[0] if str(err) else type(err).__name__) from None
    nonce = info.get("nonce")
    if not isinstance(nonce, str) or not NONCE.fullmatch(nonce):
        raise ValueError(f"nonce {str(nonce)[:20]!r} is not 16 hex digits")
    if rho is not None and not math.isfinite(rho):
        raise ValueError("rho is not finite")
    seen = info.get(SEEN, "0")
    if not isinstance(seen, str) or not STAMP.fullmatch(seen):
        raise ValueError(f"{SEEN} {repr(seen)[:24]} is not a server clock (a string of 1-20 digits)")
    protocol = info.get("protocol")
    if protocol is not None and (not isinstance(protocol, int) or isinstance(protocol, bool)):
        raise ValueError(f"protocol {repr(protocol)[:24]} is not an integer")
    return Registration(agent, d, topic, str(info.get("node", "")), nonce,
                        str(info["algo"]) if "algo" in info else None, rho, int(seen), protocol), info


def incompatible(reg: Registration) -> str | None:
    """Why this agent's messages would not be understood (its agent is told, and exits), or
    None: refused at the door in one line, not reply by reply."""
    if reg.protocol == PROTOCOL:
        return None
    spoken = f"protocol {reg.protocol}" if reg.protocol is not None else "no protocol version (older than phase ids)"
    return (f"wrong protocol: agent {reg.agent} speaks {spoken}, this server protocol {PROTOCOL}: run one fednpg "
            f"version on the server and its agents")


class Registry:
    """The ``HELD`` registrations of each agent that heard the server latest, and the ``reg=``
    value that names them."""

    def __init__(self) -> None:
        self.by_agent: dict[int, Registration] = {}  # the top-ranked: its process heard the server latest
        self.nonces: dict[int, list[str]] = {}       # the HELD top-ranked, lowest first
        self._held: dict[tuple[int, str], tuple[tuple[int, int], Registration]] = {}  # (rank, registration)
        self._arrivals = 0

    def offer(self, reg: Registration) -> str:
        """``new`` (the first of this agent), ``renewed`` (the agent's top-ranked registration is
        another now: a restart, or a process that heard the server later), ``held`` (named, but
        below the top: a replay of an earlier process's), ``same`` (nothing changed) or
        ``outranked`` (not named: ``HELD`` others heard the server later)."""
        self._arrivals += 1
        key, first = (reg.agent, reg.nonce), reg.agent not in self.by_agent
        old = self._held.get(key)
        if old is not None and reg.seen <= old[1].seen:
            return "same"
        self._held[key] = ((reg.seen, self._arrivals), reg)
        ranked = sorted((self._held[(reg.agent, n)][0], n) for n in {*self.nonces.get(reg.agent, []), reg.nonce})
        for _, n in ranked[:-HELD]:
            del self._held[(reg.agent, n)]
        self.nonces[reg.agent] = [n for _, n in ranked[-HELD:]]
        if key not in self._held:
            return "outranked"
        before, top = self.by_agent.get(reg.agent), self._held[(reg.agent, self.nonces[reg.agent][-1])][1]
        self.by_agent[reg.agent] = top
        if first:
            return "new"
        if top.nonce != before.nonce:
            return "renewed"
        return "same" if old is not None else "held"

    def unnamed(self, agent: int, ack: str) -> list[str]:
        """The nonces of this agent's registrations held that ``ack`` (a broadcast's ``reg=``)
        does not name."""
        named = set(ack.split(","))
        return [n for n in self.nonces.get(agent, []) if _pair(agent, n) not in named]

    def names_any(self, ack: str) -> bool:
        """``ack`` names at least one of the registrations held."""
        return not set(ack.split(",")).isdisjoint(self.ack().split(","))

    def ack(self) -> str:
        return ",".join(_pair(a, n) for a in sorted(self.nonces) for n in self.nonces[a])


def _pair(agent: int, nonce: str) -> str:
    """One registration as ``reg=`` names it."""
    return f"{agent}:{nonce}"


def life_labels(ack: str, wait_s: float, at_ns: int) -> dict[str, str]:
    """What the server puts under the signature of a broadcast or waiting status: the
    registrations it answers, how soon it speaks again (by then the server broadcasts again,
    the phase re-sent or the next one), and its clock."""
    return {**({ACK: ack} if ack else {}), WAIT: str(math.ceil(wait_s)), SENT: str(at_ns)}


def announced_wait(labels: Mapping[str, str]) -> float:
    """The deadline a broadcast's (or status's) labels announce, in seconds; 0 if none (or no
    finite one)."""
    wait = labels.get(WAIT, "0")
    try:
        wait = float(wait) if isinstance(wait, str) else 0.0
    except ValueError:
        return 0.0
    return wait if math.isfinite(wait) and wait > 0 else 0.0


def stamp(labels: Mapping[str, str]) -> int | None:
    """The server's clock the labels carry, in ns; None if none, or not 1-20 ASCII digits (a
    value no clock gives, which would outrank every genuine one)."""
    at = labels.get(SENT, "")
    return int(at) if isinstance(at, str) and STAMP.fullmatch(at) else None


def answers(labels: Mapping[str, str], agent: int, nonce: str) -> bool:
    """The message was issued for this agent process: its labels name its registration's nonce."""
    ack = labels.get(ACK, "")
    return isinstance(ack, str) and _pair(agent, nonce) in ack.split(",")
