"""``fednpg run``: a real ROS 2 federation on this machine, one process per node.

Server, N agents (and the recorder) each get a params file and a log under the run
directory, a private ROS_DOMAIN_ID and localhost-only discovery. Everything is torn
down on success, failure, Ctrl-C or SIGTERM: no orphan processes, and none of their Fast
DDS files left in /dev/shm (``shm``: only theirs, whoever else runs on the machine).
"""
from __future__ import annotations

import functools
import os
import random
import secrets
import signal
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import yaml

from fednpg_agent_node.initial import write_initial_checkpoint
from fednpg_server_node import checkpoint
from fednpg_server_node.live import check_port
from fednpg_server_node.run_log import Progress, complete_rows
from msgs_adapter.checks import ConfigError
from msgs_adapter.dds_env import apply_large_message_profile
from msgs_adapter.names import RECORDER_NODE
from msgs_adapter.signing import SERVER, node_keys_dir, principal, provision_keys

from .config import SERVER_KEYS, RunConfig
from .runs import extend_settings, rounds_done, run_dir_lock, run_id, write_config
from .stopping import die_with_parent, stop_on_signals
from .shm import ShmLedger
from .simulate import checkpoint_meta


@dataclass
class LaunchOptions:
    round_timeout_s: float = 300.0
    start_timeout_s: float = 120.0
    record: bool = False
    namespaces: bool = False          # agent i under /robot_i, as on a fleet
    domain_id: int | None = None
    extra_env: dict[str, str] = field(default_factory=dict)
    live_port: int = 0                # a Foxglove live view on this port (0: none), served by the server node
    live_host: str = "127.0.0.1"


# drawn when no --domain-id is given: within 0-101, whose RTPS ports stay below Linux's ephemeral
# range, and apart from the tests' (tests/rosutil.py: 101-230), so a launch never joins a test's
DEFAULT_DOMAINS = (1, 100)


def ros_env(domain_id: int | None = None) -> dict[str, str]:
    """Environment of every node: private domain, localhost discovery, large-message profile."""
    env = dict(os.environ)
    env["ROS_DOMAIN_ID"] = str(domain_id if domain_id is not None else random.randint(*DEFAULT_DOMAINS))
    env["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    env["OPENBLAS_NUM_THREADS"] = env["OMP_NUM_THREADS"] = "1"  # one core per agent process
    env["PYTHONUNBUFFERED"] = "1"
    return apply_large_message_profile(env)


def write_params(path: Path, params: dict) -> Path:
    path.write_text(yaml.safe_dump({"/**": {"ros__parameters": params}}, sort_keys=False))
    return path


def server_timeout(opts: LaunchOptions) -> float:
    """How long an agent waits for its server: the first round's wait and two phase deadlines
    (a live server broadcasts at least once per deadline, even when agents do not answer)."""
    return float(opts.start_timeout_s + 2 * opts.round_timeout_s)


def node_params(cfg: RunConfig, out: Path, opts: LaunchOptions) -> tuple[dict, list[dict]]:
    rid = run_id(out)
    server = {k: getattr(cfg.server, k) for k in sorted(SERVER_KEYS)}
    server.update(algo=cfg.algo, seed=cfg.seed, run_dir=str(out.resolve()), iterations=cfg.iterations,
                  agents=list(range(cfg.agents)), keep_checkpoints=cfg.keep_checkpoints,
                  round_timeout_s=float(opts.round_timeout_s), start_timeout_s=float(opts.start_timeout_s),
                  recorder_node=RECORDER_NODE if opts.record else "", keys_dir=str(node_keys(out, SERVER)),
                  live_port=int(opts.live_port), live_host=opts.live_host, run_id=rid)
    # no 'checkpoint': the server takes the newest in run_dir/checkpoints, so a restart (by hand
    # from params/server.yaml, or fednpg run --resume) continues instead of starting at round 0
    agent = {k: (list(v) if isinstance(v, tuple) else v) for k, v in vars(cfg.agent).items()}
    agents = [{**agent, "agent_id": i, "seed": cfg.seed, "keys_dir": str(node_keys(out, principal(i))),
               "run_id": rid, "server_timeout_s": server_timeout(opts),
               "state_dir": str(out.resolve() / "agents"), "recorder_node": RECORDER_NODE if opts.record else ""}
              for i in range(cfg.agents)]
    return server, agents


class Federation:
    """The child processes of one run, and their clean teardown."""

    def __init__(self, out: Path, env: dict[str, str], hold: tuple[int, ...] = ()):
        """``hold``: file descriptors every child keeps open: the run directory's lock, so that
        it stays held while any node that writes the run lives, the launcher killed or not."""
        self.out, self.env, self.hold = out, env, hold
        self.procs: dict[str, subprocess.Popen] = {}
        self.shm = ShmLedger()
        (out / "logs").mkdir(parents=True, exist_ok=True)

    def start(self, name: str, module: str, params: Path | None = None, args: list[str] | None = None) -> None:
        """Start ``python -m module`` (or a script, if ``module`` ends in .py) as ``name``."""
        cmd = [sys.executable, *([module] if module.endswith(".py") else ["-m", module]), *(args or [])]
        if params is not None:
            cmd += ["--ros-args", "--params-file", str(params)]
        log = open(self.out / "logs" / f"{name}.log", "a")  # a resumed run adds to its logs
        self.procs[name] = subprocess.Popen(cmd, env=self.env, stdout=log, stderr=subprocess.STDOUT,
                                            stdin=subprocess.DEVNULL, start_new_session=True,
                                            preexec_fn=functools.partial(die_with_parent, os.getpid()),
                                            pass_fds=self.hold)
        log.close()
        self.shm.watch(self.procs[name])

    def start_nodes(self, server: dict, agents: list[dict], namespaces: bool = False) -> None:
        """The server and each agent of ``node_params``, their params files in out/params/;
        with ``namespaces`` agent i lives under /robot_i."""
        server_file, agent_files = write_param_files(self.out, server, agents)
        self.start("server", "fednpg_server_node.node", server_file)
        for p, path in zip(agents, agent_files, strict=True):
            ns = ["--ros-args", "-r", f"__ns:=/robot_{p['agent_id']}"] if namespaces else []
            self.start(path.stem, "fednpg_agent_node.node", path, ns)

    def alive(self) -> list[str]:
        return [n for n, p in self.procs.items() if p.poll() is None]

    def stop(self, names: list[str] | None = None, grace_s: float = 10.0) -> None:
        """SIGINT (a node stops after its callback, node_main), then SIGKILL whatever is left."""
        targets = [self.procs[n] for n in (names or list(self.procs)) if self.procs[n].poll() is None]
        self.shm.note()  # the last look at what they own before they go
        for p in targets:
            _signal_group(p, signal.SIGINT)
        deadline = time.monotonic() + grace_s
        for p in targets:
            try:
                p.wait(timeout=max(deadline - time.monotonic(), 0.1))
            except subprocess.TimeoutExpired:
                _signal_group(p, signal.SIGKILL)
                p.wait()

    def clean_shm(self) -> list[str]:
        """After the nodes are gone: remove the Fast DDS files they owned and left (a SIGKILL
        leaves them; a clean exit mostly removes its own), unless a live process uses them."""
        return self.shm.clean()


MAX_DOMAIN_ID = 232  # the highest id whose RTPS ports fit in 16 bits (ROS 2 "About Domain ID")


def _signal_group(p: subprocess.Popen, sig: int) -> None:
    try:
        os.killpg(p.pid, sig)
    except ProcessLookupError:
        pass


def keys_dir(out: Path) -> Path:
    """The fleet's public keys (what replay and audit read); each node's own in nodes/<name>/."""
    return out.resolve() / "keys"


def node_keys(out: Path, name: str) -> Path:
    return node_keys_dir(keys_dir(out), name)


def prepare(cfg: RunConfig, out: Path) -> None:
    """config.yaml, the fleet's keys (every node signs what it sends) and the round-0 server
    checkpoint (theta^0 is the policy's seeded init)."""
    write_config(out, cfg, {"run_id": secrets.token_hex(8)})  # in every signed label: no replay across runs
    if not keys_dir(out).exists():
        provision_keys(keys_dir(out), list(range(cfg.agents)))
    write_initial_checkpoint(checkpoint.path_for(out / "checkpoints", 0), cfg.env, cfg.agent.hidden, cfg.seed,
                             cfg.server, list(range(cfg.agents)), checkpoint_meta(cfg))


def write_param_files(out: Path, server: dict, agents: list[dict]) -> tuple[Path, list[Path]]:
    """params/server.yaml and params/agent_<i>.yaml: (the server's, the agents' in their order)."""
    params = out / "params"
    params.mkdir(exist_ok=True)
    return (write_params(params / "server.yaml", server),
            [write_params(params / f"agent_{p['agent_id']}.yaml", p) for p in agents])


def init_fleet(cfg: RunConfig, out: Path, opts: LaunchOptions) -> list[str]:
    """``prepare`` and every node's params file, for a fleet whose nodes are started by hand (or
    by its own launcher); returns the lines that say how to start them."""
    if (out / "config.yaml").exists():
        raise ConfigError(f"{out} is a run directory already; pick a new one (or fednpg run --resume it)")
    prepare(cfg, out)
    params = write_param_files(out, *node_params(cfg, out, opts))[0].parent
    lines = [f"wrote {out}: config.yaml, keys/, checkpoints/round_000000.npz, params/ (server.yaml, "
             f"agent_0.yaml ... agent_{cfg.agents - 1}.yaml)",
             "server machine:", f"  fednpg_server --ros-args --params-file {params / 'server.yaml'}"]
    if opts.record:
        lines.append(f"  fednpg_recorder --out {out / 'traffic'}")
    lines += [f"robot i: copy {params}/agent_<i>.yaml and {keys_dir(out)}/nodes/agent_<i>/ to it, then",
              "  fednpg_agent --ros-args --params-file agent_<i>.yaml -r __ns:=/robot_<i> "
              "-p keys_dir:=<its keys dir> -p state_dir:=<a directory for its saved state>",
              f"afterwards: fednpg plot {out}; fednpg audit/replay {out / 'traffic'} (with the recorder)"]
    return lines


def run(cfg: RunConfig, out: str | Path, opts: LaunchOptions | None = None, progress: bool = True,
        resume: bool = False) -> int:
    """Start the federation, show progress from metrics.csv, tear down; exit status of the server.

    ``resume``: continue the stopped federation in ``out``: the server from its newest
    checkpoint (its metrics.csv kept up to that round), every agent from the state it saved
    after its last reply before the round the server reopens (``agents/``), with the run's keys.
    """
    opts, out = opts or LaunchOptions(), Path(out)
    if opts.domain_id is not None and not 0 <= opts.domain_id <= MAX_DOMAIN_ID:
        raise ConfigError(f"--domain-id must be in 0..{MAX_DOMAIN_ID} (DDS derives UDP ports from it; "
                          f"0-101 is safe on Linux), got {opts.domain_id}")
    check_port(opts.live_port)  # here, before the nodes: the server node would fail only once started
    with run_dir_lock(out) as lock:
        return _launch(cfg, out, opts, progress, resume, lock)


def _launch(cfg: RunConfig, out: Path, opts: LaunchOptions, progress: bool, resume: bool, lock: int) -> int:
    if resume:
        extend_settings(out, cfg)
    else:
        prepare(cfg, out)
    env = {**ros_env(opts.domain_id), **opts.extra_env}
    server_p, agents_p = node_params(cfg, out, opts)
    fed = Federation(out, env, hold=(lock,))
    start = rounds_done(out) if resume else 0
    bar = Progress(cfg.iterations, start=start) if progress else None
    code = 1
    with stop_on_signals():
        try:
            if opts.record:
                fed.start("recorder", "msgs_adapter.recorder", args=["--out", str(recording(out, resume))])
            fed.start_nodes(server_p, agents_p, opts.namespaces)
            if opts.live_port:
                print(f"fednpg run: live view on ws://{opts.live_host}:{opts.live_port} (served by the server node; "
                      f"layout in docs/foxglove_layout.json)", file=sys.stderr)
            code = _monitor(fed, out / "metrics.csv", bar, start)
        except KeyboardInterrupt:
            print("fednpg run: interrupted, stopping every node", file=sys.stderr)
            code = 130
        finally:
            agents = [n for n in fed.procs if n.startswith("agent_")]
            fed.stop(agents, grace_s=15.0)
            fed.stop(["server"])
            fed.stop()
            left = fed.clean_shm()
            if left:
                print(f"fednpg run: removed {len(left)} Fast DDS file(s) its nodes left in /dev/shm", file=sys.stderr)
    return code


def recording(out: Path, resume: bool) -> Path:
    """The bag traffic/, or after a resume the next free traffic_resumeK/ (earlier bags are kept)."""
    if not resume:
        return out / "traffic"
    k = 1
    while (out / f"traffic_resume{k}").exists():
        k += 1
    return out / f"traffic_resume{k}"


def _monitor(fed: Federation, metrics: Path, bar: Progress | None, shown: int = 0) -> int:
    reported_dead: set[str] = set()
    while True:
        server_code = fed.procs["server"].poll()
        if metrics.exists():
            rows = complete_rows(metrics)[1]
            for row in rows[shown:]:
                if bar:
                    bar.show(row)
            shown = len(rows)
        for name in fed.procs:
            if name != "server" and name not in reported_dead and fed.procs[name].poll() not in (None, 0):
                reported_dead.add(name)
                what = "the recording stops there" if name == "recorder" else "the server goes on without it"
                print(f"fednpg run: {name} exited with {fed.procs[name].returncode} "
                      f"(see {fed.out}/logs/{name}.log); {what}", file=sys.stderr)
        if server_code is not None:
            if server_code:
                print(f"fednpg run: server exited with {server_code}; its log:\n"
                      + (fed.out / "logs" / "server.log").read_text()[-2000:], file=sys.stderr)
            return server_code
        time.sleep(0.3)
