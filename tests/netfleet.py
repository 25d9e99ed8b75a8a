"""A fleet on two "hosts" and what a fault of one agent costs it.

The nodes start by hand from ``fednpg init`` params, as on robots: the server and agents
0..N-2 in one network namespace, agent N-1 (the far agent) and a graph probe in the other,
where a partition can cut them off. Every closed round is timestamped on this process's
clock, so the fault's start and end can be laid over the rounds. Shared by
tests/test_ros_partition.py and scripts/bench_partition.py: the test asserts on the very
figures the benchmark prints.
"""
from __future__ import annotations

import contextlib
import dataclasses
import io
import math
import os
import re
import signal
import statistics
import subprocess
import time
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path

from netns import NetnsPair, udp_only_profile
from rosutil import fresh_domain, metrics_rows, wait_for

from fednpg import cli
from fednpg.launch import Federation, ros_env
from fednpg_server_node import checkpoint
from msgs_adapter.dds_env import PROFILE_VARS

HERE = Path(__file__).resolve().parent
NETNS_EXEC = str(HERE / "netns.py")        # Federation runs a .py as a script
GRAPH_PROBE = str(HERE / "graph_probe.py")
START_TIMEOUT_S = 240.0                    # four processes importing torch and rclpy on a loaded machine
PROBE_LINE = re.compile(r"^(\d+\.\d+) (\d+)$", re.MULTILINE)


@dataclass
class FleetSpec:
    agents: int = 3
    steps: int = 2048
    hidden: str = "16,16"
    iterations: int = 20
    round_timeout_s: float = 5.0
    env: str = "Swimmer-v4"
    seed: int = 0
    record: bool = False  # the recorder too, and the first round waits for it (``fednpg init --record``)

    def init(self, out: Path) -> None:
        """``fednpg init`` the run directory, every server checkpoint kept (who took part in each round)."""
        argv = ["init", "--env", self.env, "--agents", str(self.agents), "--iterations", str(self.iterations),
                "--steps", str(self.steps), "--hidden", self.hidden, "--seed", str(self.seed),
                "--round-timeout", str(self.round_timeout_s), "--set", "keep_checkpoints=0", "--out", str(out),
                *(["--record"] if self.record else [])]
        with contextlib.redirect_stdout(io.StringIO()):  # how to start the nodes by hand: not for us
            code = cli.main(argv)
        if code != 0:
            raise RuntimeError(f"fednpg init {out} failed with {code} (its error is on stderr)")


@dataclass
class Round:
    k: int
    opened: float      # time.monotonic() when the round before closed (-inf for round 1): the server opens at once
    closed: float      # time.monotonic() when this process saw its row
    took_s: float      # on the server's clock (metrics.csv wall_time_s); round 1's includes the start-up
    used: list[int]    # whose replies formed it (the server checkpoint's ``used``)


class Fleet:
    """The nodes of ``spec.init(out)`` across ``pair``, with ``record`` the recorder beside the
    server (into ``out/traffic``). The far agent runs with the UDP-only profile, so a partition
    of its veth really cuts it off. A context manager that stops every node (SIGINT, then
    SIGKILL; the recorder closes its bag on SIGINT) and removes their /dev/shm files."""

    def __init__(self, out: Path, pair: NetnsPair, domain: int, record: bool = False):
        env = ros_env(domain)
        env["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "SUBNET"  # across namespaces; LOCALHOST would not leave lo
        profile = udp_only_profile(out / "params" / "fastdds_udp.xml")
        self.out, self.pair, self.record = out, pair, record
        self.near = Federation(out, env)
        self.far = Federation(out, {**env, **{var: str(profile) for var in PROFILE_VARS}})
        self.closed: list[float] = []
        self.agents = sorted(int(p.stem.split("_")[1]) for p in (out / "params").glob("agent_*.yaml"))
        self.far_agent = self.agents[-1]

    def __enter__(self) -> "Fleet":
        params = self.out / "params"
        try:
            if self.record:
                self.near.start("recorder", NETNS_EXEC, args=[self.pair.server_ns, "msgs_adapter.recorder",
                                                              "--out", str(self.out / "traffic")])
            self.near.start("server", NETNS_EXEC, params / "server.yaml",
                            args=[self.pair.server_ns, "fednpg_server_node.node"])
            for a in self.agents:
                fed, ns = (self.far, self.pair.agent_ns) if a == self.far_agent else (self.near, self.pair.server_ns)
                fed.start(f"agent_{a}", NETNS_EXEC, params / f"agent_{a}.yaml", args=[ns, "fednpg_agent_node.node"])
            self.far.start("graph_probe", NETNS_EXEC, args=[self.pair.agent_ns, GRAPH_PROBE])
        except BaseException:
            self.__exit__()  # with raises before it would: stop what did start
            raise
        return self

    def __exit__(self, *exc: object) -> None:
        for fed in (self.far, self.near):
            fed.stop()
            fed.clean_shm()

    @property
    def server(self) -> subprocess.Popen:
        return self.near.procs["server"]

    def poll(self) -> int:
        """Timestamp the rows metrics.csv gained since the last call; the number of rows so far."""
        rows = len(metrics_rows(self.out))
        self.closed += [time.monotonic()] * (rows - len(self.closed))
        return rows

    def wait_rounds(self, n: int, timeout: float) -> None:
        wait_for(lambda: self.poll() >= n or self.server.poll() is not None, timeout, f"round {n}", step=0.05)
        if self.poll() < n:
            raise AssertionError(f"the server exited with {self.server.returncode} before round {n}")

    def hold(self, seconds: float) -> None:
        """Let ``seconds`` pass, timestamping rounds meanwhile."""
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            self.poll()
            time.sleep(0.05)

    def finish(self, timeout: float) -> int:
        """Wait for the server to exit (timestamping the last rounds); its exit status."""
        wait_for(lambda: (self.poll(), self.server.poll())[1] is not None, timeout, "the server to finish", step=0.05)
        self.poll()
        return self.server.returncode

    def kill(self, agent: int) -> None:
        """SIGKILL one agent (its process group: after the netns exec, the node itself)."""
        proc = (self.far if agent == self.far_agent else self.near).procs[f"agent_{agent}"]
        os.killpg(proc.pid, signal.SIGKILL)

    def rounds(self) -> list[Round]:
        self.poll()
        rows, ck = metrics_rows(self.out), self.out / "checkpoints"
        walls = [0.0] + [float(r["wall_time_s"]) for r in rows]
        opened = [-math.inf] + self.closed
        return [Round(int(r["round"]), opened[i], closed, walls[i + 1] - walls[i],
                      checkpoint.load(checkpoint.path_for(ck, int(r["round"])))[0].used)
                for i, (r, closed) in enumerate(zip(rows, self.closed))]

    def rejected(self) -> int:
        """Messages the server refused over the run (stale replies, above all)."""
        rows = metrics_rows(self.out)
        return int(rows[-1]["rejected"]) if rows else 0

    def server_seen(self) -> list[tuple[float, int]]:
        """(time.monotonic(), publishers on the global topic) each time the far probe's count changed."""
        text = (self.out / "logs" / "graph_probe.log").read_text()
        offset = time.time() - time.monotonic()  # the probe stamps epoch seconds
        return [(float(t) - offset, int(n)) for t, n in PROBE_LINE.findall(text)]


@dataclass
class FaultCost:
    """What a fault of one agent from ``start`` to ``end`` (None: for good) cost the rounds."""

    normal_s: float                 # median round time before it (round 1, with the start-up, left out)
    spanning: list[float]           # the round under way when it began: a deadline per phase it was asked in
    during: list[float]             # rounds opened and closed while it lasted
    after_end: list[float] = field(default_factory=list)  # rounds closed after the end, up to the rejoin
    rejoin_s: float | None = None   # from the end to the close of the first round the agent took part in
    rejoin_rounds: int | None = None    # rounds closed from the end up to and including that one
    rejoin_round: int | None = None

    @property
    def extra_s(self) -> float:
        """Median extra seconds a round cost while the fault lasted."""
        return statistics.median(self.during) - self.normal_s if self.during else math.nan


def fault_cost(rounds: list[Round], agent: int, start: float, end: float | None = None) -> FaultCost:
    """Round times around a fault of ``agent`` from ``start`` to ``end`` (time.monotonic())."""
    before = [r.took_s for r in rounds[1:] if r.closed < start]
    stop = math.inf if end is None else end
    cost = FaultCost(statistics.median(before) if before else math.nan,
                     [r.took_s for r in rounds if r.opened < start < r.closed],
                     [r.took_s for r in rounds if start <= r.opened and r.closed <= stop])
    if end is None:
        return cost
    for n, r in enumerate((r for r in rounds if r.closed > end), 1):
        cost.after_end.append(r.took_s)
        if agent in r.used:
            cost.rejoin_s, cost.rejoin_rounds, cost.rejoin_round = r.closed - end, n, r.k
            break
    return cost


@dataclass
class Outcome:
    """One fault scenario: the server's exit status, the rounds, and the fault's times."""

    code: int
    iterations: int
    agent: int
    rounds: list[Round]
    start: float
    end: float | None = None
    dropped: int = 0                          # packets the partition dropped
    seen: list[tuple[float, int]] = field(default_factory=list)  # the far probe's view of the server
    rejected: int = 0                         # messages the server refused over the run
    replay_code: int | None = None            # ``fednpg replay`` of the recording: its exit status
    replay: str = ""                          # ... and what it printed

    def lacking(self) -> list[int]:
        """The rounds opened once the fault began that went without the agent."""
        return [r.k for r in self.rounds if r.opened >= self.start and self.agent not in r.used]

    def replay_notes(self) -> Counter:
        """The replay's lines by kind (round, agent and other numbers taken out)."""
        return Counter(re.sub(r"\d+", "N", line.split(": ", 1)[-1]) for line in self.replay.splitlines()
                       if not line.startswith("replay: "))

    @property
    def cost(self) -> FaultCost:
        return fault_cost(self.rounds, self.agent, self.start, self.end)

    def dds_lost(self) -> float | None:
        """When the far side lost the server from discovery during the partition (its lease ran out), or None."""
        return next((t for t, n in self.seen if self.end is not None and self.start < t < self.end and n == 0), None)

    def dds_back(self) -> float | None:
        """When the far side saw the server again after losing it, or None."""
        lost = self.dds_lost()
        return None if lost is None else next((t for t, n in self.seen if t > lost and n > 0), None)

    def rejoined_in(self) -> int | None:
        """Among the rounds opened once the far side saw the server again, the place (1: the
        first) of the one the agent took part in, or None."""
        back, k = self.dds_back(), self.cost.rejoin_round
        opened = [r.k for r in self.rounds if back is not None and r.opened > back]
        return opened.index(k) + 1 if k in opened else None


def partition_run(out: Path, spec: FleetSpec, partition_s: float, before: int, after: int) -> Outcome:
    """Cut the far agent off after ``before`` rounds for ``partition_s``, heal, run ``after``
    more rounds than the partition could take at a deadline each, to the server's exit."""
    spec = dataclasses.replace(spec, iterations=before + math.ceil(partition_s / spec.round_timeout_s) + after)
    spec.init(out)
    with NetnsPair() as pair, Fleet(out, pair, fresh_domain()) as fleet:
        fleet.wait_rounds(before, START_TIMEOUT_S)
        pair.partition()
        cut = time.monotonic()
        fleet.hold(partition_s)
        dropped = pair.dropped()
        pair.heal()
        healed = time.monotonic()
        code = fleet.finish(spec.iterations * 2 * (spec.round_timeout_s + 10))
        return Outcome(code, spec.iterations, fleet.far_agent, fleet.rounds(), cut, healed, dropped,
                       fleet.server_seen(), fleet.rejected())


def loss_run(out: Path, spec: FleetSpec, percent: int, before: int, rounds: int) -> Outcome:
    """A recorded fleet whose far agent's veth drops a random ``percent``% of its packets, in and
    out, from round ``before`` + 1 on for ``rounds`` rounds; then ``fednpg replay`` of the bag."""
    spec = dataclasses.replace(spec, iterations=before + rounds, record=True)
    spec.init(out)
    with NetnsPair() as pair, Fleet(out, pair, fresh_domain(), record=True) as fleet:
        fleet.wait_rounds(before, START_TIMEOUT_S)
        pair.lossy(percent)
        start = time.monotonic()
        code = fleet.finish(spec.iterations * 3 * (spec.round_timeout_s + 10))
        run = Outcome(code, spec.iterations, fleet.far_agent, fleet.rounds(), start, dropped=pair.dropped(),
                      rejected=fleet.rejected())
    printed = io.StringIO()
    with contextlib.redirect_stdout(printed):  # after the with: the recorder has closed its bag
        run.replay_code = cli.main(["replay", str(out / "traffic")])
    run.replay = printed.getvalue()
    return run


def spread(xs: list[float]) -> tuple[float, float, float]:
    """(median, 95th percentile, max) of round times."""
    return statistics.median(xs), statistics.quantiles(xs, n=20, method="inclusive")[-1], max(xs)


def kill_run(out: Path, spec: FleetSpec, before: int, after: int) -> Outcome:
    """SIGKILL the far agent after ``before`` rounds, then ``after`` more rounds to the server's exit."""
    spec = dataclasses.replace(spec, iterations=before + after)
    spec.init(out)
    with NetnsPair() as pair, Fleet(out, pair, fresh_domain()) as fleet:
        fleet.wait_rounds(before, START_TIMEOUT_S)
        fleet.kill(fleet.far_agent)
        killed = time.monotonic()
        code = fleet.finish(spec.iterations * 2 * (spec.round_timeout_s + 10))
        return Outcome(code, spec.iterations, fleet.far_agent, fleet.rounds(), killed, rejected=fleet.rejected())
