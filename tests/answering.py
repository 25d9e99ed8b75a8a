"""Replies made by hand in tests, sent as an agent sends them: naming the broadcast they answer."""
from __future__ import annotations

import dataclasses

from fednpg_server_node.server import FedServer
from msgs_adapter.envelope import Envelope


def answering(srv: FedServer, msg: Envelope) -> Envelope:
    """``msg`` with ``ans=`` set to ``srv``'s open phase's id (unless it has one)."""
    if srv.broadcast is None or "ph" not in srv.broadcast.extra:
        return msg
    return dataclasses.replace(msg, extra={"ans": srv.broadcast.extra["ph"], **msg.extra})


def take(srv: FedServer, msg: Envelope) -> str | None:
    """``srv.offer`` of ``msg`` as an agent would have sent it."""
    return srv.offer(answering(srv, msg))
