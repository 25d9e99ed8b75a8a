"""The Foxglove live view: a websocket client, speaking Foxglove's protocol, reads each round's
numbers while a federation runs, and they are metrics.csv's."""
from __future__ import annotations

import json
import struct
import threading

import pytest

from fednpg import cli
from fednpg.config import from_dict
from fednpg.simulate import simulate

pytest.importorskip("foxglove", reason="needs foxglove-sdk")
from websockets.sync.client import connect  # noqa: E402

from fednpg_server_node.live import LiveView  # noqa: E402
from rosutil import metrics_rows  # noqa: E402

RUN = {"env": "Swimmer-v4", "agents": 2, "iterations": 3, "steps": 256, "hidden": [8, 8], "seed": 0, "fraction": 0.5}


class Client:
    """Subscribes to every advertised channel and keeps (topic, JSON) of each message."""

    def __init__(self, url: str):
        self.ws = connect(url, subprotocols=["foxglove.sdk.v1"], open_timeout=10, legacy=True)
        self.topics: dict[int, str] = {}
        self.messages: list[tuple[str, dict]] = []
        while len(self.topics) < 2:
            msg = json.loads(self.ws.recv(timeout=10))
            if msg["op"] == "advertise":
                self.topics.update({c["id"]: c["topic"] for c in msg["channels"]})
        self.ws.send(json.dumps({"op": "subscribe", "subscriptions": [{"id": cid, "channelId": cid}
                                                                      for cid in self.topics]}))
        self.thread = threading.Thread(target=self._read, daemon=True)
        self.thread.start()

    def _read(self) -> None:
        try:
            while True:
                data = self.ws.recv()
                if isinstance(data, bytes) and data[0] == 1:  # message data: op, subscription, log time, payload
                    (sub,) = struct.unpack_from("<I", data, 1)
                    self.messages.append((self.topics[sub], json.loads(data[13:])))
        except Exception:  # noqa: BLE001 - the server closed: the run is over
            return


def test_a_client_reads_every_round_live(tmp_path):
    live = LiveView(port=0)  # any free port
    try:
        client = Client(live.url)
        simulate(from_dict(RUN), tmp_path / "run", progress=False, live=live)
    finally:
        live.close()
    client.thread.join(timeout=10)
    rounds = [m for t, m in client.messages if t == "/fednpg/round"]
    agents = [m for t, m in client.messages if t == "/fednpg/agents"]
    rows = metrics_rows(tmp_path / "run")
    assert [r["round"] for r in rounds] == [1, 2, 3]
    for got, row in zip(rounds, rows):
        assert got["mean_return"] == (float(row["mean_return"]) if row["mean_return"] else None)
        assert got["uplink_bytes_per_agent"] == float(row["uplink_bytes_per_agent"]) > 0
    states = [sorted(a["state"] for a in m["agents"]) for m in agents]
    assert states == [["answered", "not selected"]] * 3  # fraction 0.5 of 2 agents
    assert all(a["uplink_bytes"] > 0 for m in agents for a in m["agents"] if a["state"] == "answered")


def test_bad_live_options_are_one_line_errors(tmp_path, capsys):
    taken = LiveView(port=0)
    try:
        for argv, message in ((["--live", "70000"], "port must be in 0..65535"),
                              (["--live", str(taken.port)], f"cannot serve the live view on 127.0.0.1:{taken.port}")):
            assert cli.main(["simulate", "--iterations", "1", "--out", str(tmp_path / "x"), *argv]) == 2
            err = capsys.readouterr().err
            assert message in err and len(err.strip().splitlines()) == 1, err
    finally:
        taken.close()


@pytest.mark.ros
def test_fednpg_run_serves_the_live_view_from_the_server_node(tmp_path):
    import socket
    import time

    from fednpg.launch import LaunchOptions, run
    from rosutil import fresh_domain
    with socket.socket() as s:  # a port free now (the server node binds it a moment later)
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    clients: list[Client] = []

    def connect_when_up() -> None:
        end = time.monotonic() + 60
        while not clients and time.monotonic() < end:
            try:
                clients.append(Client(f"ws://127.0.0.1:{port}"))
            except OSError:
                time.sleep(0.05)

    watcher = threading.Thread(target=connect_when_up, daemon=True)
    watcher.start()
    opts = LaunchOptions(live_port=port, round_timeout_s=60, domain_id=fresh_domain())
    assert run(from_dict(RUN), tmp_path / "ros", opts, progress=False) == 0
    watcher.join(timeout=10)
    assert clients, "no live view came up"
    clients[0].thread.join(timeout=10)
    rounds = [int(m["round"]) for t, m in clients[0].messages if t == "/fednpg/round"]
    assert rounds and rounds == list(range(rounds[0], 4))  # those after the client connected, in order
