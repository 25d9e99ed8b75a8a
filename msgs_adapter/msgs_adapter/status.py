"""The server's status message (``/fednpg/status``), and in it the refusal of a registration.

An agent the server cannot take (an unknown id, or a policy of another size d) would
otherwise wait for broadcasts for ever; the refusal tells it why, so it exits. A refusal
stops a robot, so it must come from the server: every status is signed with the server's
key, and it names the agent and the nonce of the registration it answers, so replaying it
stops neither another agent nor a later start of the same one.
"""
from __future__ import annotations

import json

from .signing import SERVER, Signer, Verifier

REFUSED = "refused"


def status(rnd: int, registered: list[int], rejected: dict[str, int], signer: Signer | None,
           refused: dict | None = None) -> str:
    """The JSON text of a status; ``refused``: {agent, nonce, reason} of a registration."""
    info = {"round": rnd, "registered": registered, "rejected": rejected, **({REFUSED: refused} if refused else {})}
    return json.dumps(signer.sign_fields(info) if signer else info)


def refusal(text: str, agent: int, nonce: str, verifier: Verifier | None) -> tuple[str | None, str | None]:
    """(the server's reason for refusing this agent's registration ``nonce``, or None; why a
    refusal that names it was ignored, or None). Only a refusal naming both is verified."""
    try:
        info = json.loads(text)
        refused = info.get(REFUSED) or {}
        mine = refused.get("agent") == agent and refused.get("nonce") == nonce
    except (ValueError, AttributeError):
        return None, None  # not a status of this protocol: nothing addressed to this agent
    if not mine:
        return None, None
    forged = verifier.check_fields(info, SERVER, "refusal") if verifier else None
    return (None, forged) if forged else (str(refused.get("reason") or "no reason given"), None)
