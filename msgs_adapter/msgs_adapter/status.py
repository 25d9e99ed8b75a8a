"""The server's status message (``/fednpg/status``), and in it the refusal of a registration.

An agent the server cannot take (an unknown id, or a policy of another size d) would
otherwise wait for broadcasts for ever; the refusal tells it why, so it exits. A refusal
stops a robot, so it must come from the server: every status is signed with the server's
key, and it names the agent and the nonce of the registration it answers, so replaying it
stops neither another agent nor a later start of the same one.

Before its first round the server broadcasts nothing, for as long as its quorum takes
(``start_timeout_s`` + ``quorum_timeout_s``), longer than an agent's ``server_timeout_s``
allows by default. So while it waits, its status says so (``waiting``: the labels of
``registration.life_labels``, signed with the rest), and an agent whose registration it names
takes a status later than any before as a sign of life, as it takes a broadcast. Its clock
then binds the agent from that first status on: a server restarted before round 1 with its
clock set back makes its agents stop at their ``server_timeout_s``, as after a broadcast.
"""
from __future__ import annotations

import json
from typing import Any

from .registration import answers, stamp
from .signing import SERVER, Signer, Verifier

REFUSED = "refused"
WAITING = "waiting"
MAX_STATUS_CHARS = 1 << 20  # a status longer than this is not read (an honest one names each agent's few nonces)


def status(rnd: int, registered: list[int], rejected: dict[str, int], signer: Signer | None,
           refused: dict | None = None, waiting: dict[str, str] | None = None) -> str:
    """The JSON text of a status; ``refused``: {agent, nonce, reason} of a registration;
    ``waiting``: the life labels of a server waiting to open its first round."""
    info = {"round": rnd, "registered": registered, "rejected": rejected, **({REFUSED: refused} if refused else {}),
            **({WAITING: waiting} if waiting else {})}
    return json.dumps(signer.sign_fields(info) if signer else info)


def parse_status(text: str) -> dict | None:
    """A status as a JSON object, or None: too long, not JSON (or nested past the parser's
    depth), or not an object. Parsed once for every reader below."""
    if len(text) > MAX_STATUS_CHARS:
        return None
    try:
        info = json.loads(text)
    except (ValueError, RecursionError):
        return None
    return info if isinstance(info, dict) else None


def refusal(info: dict, agent: int, nonce: str, verifier: Verifier | None) -> tuple[str | None, str | None]:
    """(the server's reason for refusing this agent's registration ``nonce``, or None; why a
    refusal that names it was ignored, or None). Only a refusal naming both is verified."""
    refused = info.get(REFUSED)
    mine = isinstance(refused, dict) and refused.get("agent") == agent and refused.get("nonce") == nonce
    return _verified(info, str(refused.get("reason") or "no reason given") if mine else None, verifier, "refusal")


def waiting_labels(info: dict, agent: int, nonce: str, verifier: Verifier | None) -> tuple[dict | None, str | None]:
    """(the life labels of a waiting status that names this agent's registration ``nonce``, or
    None; why one that names it was ignored, or None). Only one naming it is verified."""
    labels = info.get(WAITING)
    mine = isinstance(labels, dict) and answers(labels, agent, nonce)
    return _verified(info, labels if mine else None, verifier, "waiting status")


def server_clock(info: dict, verifier: Verifier | None, above: int = 0) -> int | None:
    """The server's clock (at=) a waiting status carries, naming this agent or not, if later
    than ``above`` and the status is the server's: what an agent the status does not name
    echoes when it registers again (``registration``). Verified only then."""
    labels = info.get(WAITING)
    at = stamp(labels) if isinstance(labels, dict) else None
    return _verified(info, at if at is not None and at > above else None, verifier, "waiting status")[0]


def _verified(info: dict, found: Any, verifier: Verifier | None, what: str) -> tuple[Any, str | None]:
    """(``found``, None) if the status carrying it is the server's; (None, why) if not."""
    if found is None:
        return None, None
    forged = verifier.check_fields(info, SERVER, what) if verifier else None
    return (None, forged) if forged else (found, None)
