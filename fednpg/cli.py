"""The ``fednpg`` command: simulate, run (ROS 2), evaluate and export policies, plot, audit and replay
traffic logs."""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

import yaml

from fednpg_agent_node.state_io import StateError
from fednpg_server_node.checkpoint import CheckpointError
from fednpg_server_node.live import DEFAULT_PORT
from msgs_adapter.checks import ConfigError, positive
from msgs_adapter.envelope import EnvelopeError
from msgs_adapter.mcap_io import LogError

from .config import RunConfig, from_dict, load_yaml, saved_settings


def _hidden(text: str) -> list[int]:
    try:
        return [int(x) for x in text.replace("x", ",").split(",") if x]
    except ValueError:
        raise argparse.ArgumentTypeError(f"hidden sizes look like 64,64 or 64x64, got {text!r}") from None


def _key_value(text: str) -> tuple[str, Any]:
    key, sep, value = text.partition("=")
    if not sep:
        raise argparse.ArgumentTypeError(f"--set takes key=value, got {text!r}")
    try:
        return key, yaml.safe_load(value)
    except yaml.YAMLError as err:
        raise argparse.ArgumentTypeError(f"{text!r}: the value is not YAML ({str(err).splitlines()[0]})") from None


def add_run_options(p: argparse.ArgumentParser) -> None:
    """Options shared by ``simulate`` and ``run``: the federation and its hyperparameters."""
    p.add_argument("--config", help="YAML file of settings (flags override it)")
    p.add_argument("--env", help="gymnasium MuJoCo id (default Swimmer-v4)")
    p.add_argument("--agents", type=int, help="number of agents N")
    p.add_argument("--algo", help="admm | fednpg | fednpg-cg | fedppo")
    p.add_argument("--iterations", type=int, help="policy iterations (rounds)")
    p.add_argument("--seed", type=int)
    p.add_argument("--fraction", type=float, help="share of agents selected per round")
    p.add_argument("--rho", type=float, help="ADMM penalty")
    p.add_argument("--delta", type=float, help="trust-region radius")
    p.add_argument("--eta", type=float, help="step size in (0, 1]")
    p.add_argument("--step", help="step rule: linesearch (TRPO's, default) | paper (Algorithm 1, no line search)")
    p.add_argument("--steps", type=int, help="T: env steps per agent per round")
    p.add_argument("--hidden", type=_hidden, help="policy hidden sizes, e.g. 64,64")
    p.add_argument("--set", type=_key_value, action="append", default=[], metavar="KEY=VALUE",
                   help="any other setting (see config.yaml of a run), repeatable")
    p.add_argument("--out", required=True, help="run directory to create")
    p.add_argument("--quiet", action="store_true", help="no per-round progress lines")
    p.add_argument("--live", type=int, nargs="?", const=DEFAULT_PORT, default=0, metavar="PORT",
                   help=f"serve the training live to Foxglove on ws://HOST:PORT (default port {DEFAULT_PORT})")
    p.add_argument("--live-host", default="127.0.0.1",
                   help="address the live view binds to (default 127.0.0.1: it has no authentication)")


def resolve(args: argparse.Namespace) -> RunConfig:
    values: dict[str, Any] = load_yaml(args.config) if args.config else {}
    if isinstance(values.get("settings"), dict):  # a run's own config.yaml: reuse its settings
        values = saved_settings(values["settings"])
        values.pop("name", None)
    values.update(dict(args.set))
    for key in ("env", "agents", "algo", "iterations", "seed", "fraction", "rho", "delta", "eta", "step",
                "steps", "hidden"):
        if getattr(args, key) is not None:
            values[key] = getattr(args, key)
    values.setdefault("name", Path(args.out).name)
    return from_dict(values)


def resumed(args: argparse.Namespace) -> RunConfig:
    """A stopped run's own settings (its config.yaml); only --iterations may change, to extend it."""
    from .runs import read_config, version_drift
    given = [k for k in ("config", "env", "agents", "algo", "seed", "fraction", "rho", "delta", "eta", "step",
                         "steps", "hidden") if getattr(args, k) is not None] + (["set"] if args.set else [])
    if given:
        raise ConfigError(f"--resume continues {args.out} with its own config.yaml; only --iterations may be "
                          f"given, not --{given[0]}")
    if not (Path(args.out) / "config.yaml").is_file():
        raise ConfigError(f"--resume: {args.out} is not a run directory (no config.yaml)")
    cfg = read_config(args.out)
    drift = version_drift(args.out)
    if drift:  # a run resumed on another machine: still a valid run, but say it is not the same one
        print(f"--resume: {args.out} started under other versions ({', '.join(drift)}): from here on it may not "
              f"be bit-identical to an uninterrupted run", file=sys.stderr, flush=True)
    if args.iterations is not None and args.iterations != cfg.iterations:
        positive("iterations", args.iterations, integer=True)
        cfg.iterations = args.iterations  # config.yaml says so once the run is held (extend_settings)
    return cfg


def cmd_simulate(args: argparse.Namespace) -> int:
    from .pool import worker_count
    from .simulate import simulate
    from .stopping import stop_on_signals
    from fednpg_server_node.live import live_view
    cfg = resumed(args) if args.resume else resolve(args)
    live = live_view(args.live, args.live_host)
    if live:
        print(f"live view on {live.url}: in Foxglove, open connection > Foxglove WebSocket; layout in "
              f"docs/foxglove_layout.json", flush=True)
    try:
        with stop_on_signals():  # a kill closes the worker processes too; the resume points are kept either way
            results = simulate(cfg, args.out, progress=not args.quiet,
                               workers=worker_count(args.workers, cfg.agents), resume=args.resume, live=live)
    finally:
        if live:
            live.close()
    ret = f"last mean return {results[-1].mean_return:.2f}" if results else "nothing left to run"
    print(f"done: round {cfg.iterations} of {cfg.iterations}, {len(results)} run now, {ret}, run directory {args.out}")
    return 0


def cmd_run(args: argparse.Namespace) -> int:
    from .launch import LaunchOptions, run
    cfg = resumed(args) if args.resume else resolve(args)
    opts = LaunchOptions(round_timeout_s=args.round_timeout, record=args.record, namespaces=args.namespaces,
                         domain_id=args.domain_id, live_port=args.live, live_host=args.live_host)
    code = run(cfg, args.out, opts, progress=not args.quiet, resume=args.resume)
    print(f"{'done' if code == 0 else 'failed'}: run directory {args.out} (logs in {args.out}/logs)")
    return code


def cmd_eval(args: argparse.Namespace) -> int:
    positive("episodes", args.episodes, integer=True)
    if args.video:  # before anything imports MuJoCo, which binds a preset MUJOCO_GL on import
        from .render import require_video
        require_video()
    from .evaluate import evaluate, load_policy, report
    result = evaluate(load_policy(args.run, args.round), args.episodes, args.seed, args.video)
    print(json.dumps(result, indent=1) if args.json else report(result))
    return 0


def cmd_export(args: argparse.Namespace) -> int:
    from .evaluate import load_policy
    from .export import export
    from .runs import export_dir
    pol = load_policy(args.run, args.round)
    out = Path(args.out) if args.out else export_dir(pol.run, pol.round)
    if out.resolve() == pol.checkpoint.resolve():  # a clone of results/: keep the export's own record
        print(f"{out} is the export this policy was read from: nothing written")
        return 0
    for path in export(pol, out):
        print(f"wrote {path}")
    return 0


def cmd_init(args: argparse.Namespace) -> int:
    """A fleet's run directory, for nodes started by hand or by the fleet's own launcher."""
    from .launch import LaunchOptions, init_fleet
    cfg = resolve(args)
    opts = LaunchOptions(round_timeout_s=args.round_timeout, record=args.record)
    for line in init_fleet(cfg, Path(args.out), opts):
        print(line)
    return 0


def cmd_plot(args: argparse.Namespace) -> int:
    from .plot import plot_runs
    for path in plot_runs([Path(r) for r in args.runs], Path(args.out) if args.out else None):
        print(f"wrote {path}")
    return 0


def cmd_audit(args: argparse.Namespace) -> int:
    from .audit import main as audit_main
    return audit_main(args.logs, as_json=args.json, plot_to=args.plot, keys=args.keys)


def cmd_replay(args: argparse.Namespace) -> int:
    from .replay import main as replay_main
    return replay_main(args.log, args.config, args.atol, args.keys)


def _agent_ids(text: str) -> list[int]:
    """``0-7`` or ``0,2,5`` (or a mix: ``0-3,8``)."""
    ids: list[int] = []
    try:
        for part in text.split(","):
            lo, _, hi = part.partition("-")
            ids += list(range(int(lo), int(hi or lo) + 1))
    except ValueError:
        raise argparse.ArgumentTypeError(f"agent ids look like 0-7 or 0,2,5, got {text!r}") from None
    if not ids or min(ids) < 0:
        raise argparse.ArgumentTypeError(f"agent ids look like 0-7 or 0,2,5, got {text!r}")
    return sorted(set(ids))


def cmd_keys(args: argparse.Namespace) -> int:
    from msgs_adapter.signing import init_keys
    written = init_keys(args.dir, args.agents)
    print(f"wrote {len(written) // 2} key pairs to {args.dir}: give each robot its agent_<id>.key and "
          f"server.pub, the server server.key and every agent_<id>.pub (private keys are mode 0600)")
    return 0


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="fednpg", description="Federated NPG (FedNPG-ADMM) for robot fleets")
    sub = p.add_subparsers(dest="command", required=True)
    s = sub.add_parser("simulate", help="run a federation in one process (no ROS)")
    add_run_options(s)
    s.add_argument("--workers", default="auto",
                   help="processes the agents run in: auto (one per core, at most N) or a number; "
                        "the results are bit-identical whatever the number")
    s.add_argument("--resume", action="store_true",
                   help="continue the stopped run in --out from its last resume point (bit for bit)")
    s.set_defaults(func=cmd_simulate)
    r = sub.add_parser("run", help="run a real ROS 2 federation: server + N agent processes")
    add_run_options(r)
    r.add_argument("--record", action=argparse.BooleanOptionalAction, default=False,
                   help="record all federation traffic to the rosbag2 bag OUT/traffic/")
    r.add_argument("--namespaces", action="store_true", help="put agent i under /robot_i")
    r.add_argument("--round-timeout", type=float, default=300.0, help="seconds before a round closes without stragglers")
    r.add_argument("--domain-id", type=int, help="ROS_DOMAIN_ID (default: a random one in 1-100)")
    r.add_argument("--resume", action="store_true",
                   help="continue the stopped federation in --out: server and agents from their last state")
    r.set_defaults(func=cmd_run)
    ev = sub.add_parser("eval", help="returns of a run's trained policy (mean action and sampled), optionally a video")
    ev.add_argument("run", help="run directory")
    ev.add_argument("--round", type=int, help="the checkpoint of this round (default: the newest)")
    ev.add_argument("--episodes", type=int, default=10, help="episodes per mode (default 10)")
    ev.add_argument("--seed", type=int, default=0, help="env and action-noise seed (default 0)")
    ev.add_argument("--video", metavar="OUT.mp4", help="render the first deterministic episode (needs imageio-ffmpeg)")
    ev.add_argument("--json", action="store_true", help="machine-readable output")
    ev.set_defaults(func=cmd_eval)
    ex = sub.add_parser("export", help="a run's policy as a torch state_dict, TorchScript and a JSON spec")
    ex.add_argument("run", help="run directory")
    ex.add_argument("--round", type=int, help="the checkpoint of this round (default: the newest)")
    ex.add_argument("--out", help="directory to write to (default: RUN/export/round_K)")
    ex.set_defaults(func=cmd_export)
    i = sub.add_parser("init", help="a fleet's run directory: config, keys, round-0 checkpoint, node params")
    add_run_options(i)
    i.add_argument("--record", action=argparse.BooleanOptionalAction, default=False,
                   help="the first round waits for the recorder node /fednpg_recorder on every topic")
    i.add_argument("--round-timeout", type=float, default=300.0, help="seconds before a round closes without stragglers")
    i.set_defaults(func=cmd_init)
    pl = sub.add_parser("plot", help="PNG reward and communication curves of runs")
    pl.add_argument("runs", nargs="+", help="run directories (runs sharing a config are one curve)")
    pl.add_argument("--out", help="directory for the PNGs (default: first run's plots/)")
    pl.set_defaults(func=cmd_plot)
    au = sub.add_parser("audit", help="bytes per round and agent in MCAP traffic logs, against theory")
    au.add_argument("logs", nargs="+", help="bag directories (runs/X/traffic), run directories or .mcap files")
    au.add_argument("--json", action="store_true", help="machine-readable output")
    au.add_argument("--plot", metavar="OUT.png", help="overhead figure: uplink bytes per agent over rounds")
    au.add_argument("--keys", help="the fleet's public keys, to verify signatures (default: keys/ of the log's run)")
    au.set_defaults(func=cmd_audit)
    rp = sub.add_parser("replay", help="recompute the server from a traffic log and check every broadcast")
    rp.add_argument("log", help="a bag directory (runs/X/traffic), a run directory or an .mcap file")
    rp.add_argument("--config", help="the run's config.yaml (default: the log's run directory)")
    rp.add_argument("--atol", type=float, default=1e-9, help="largest accepted |recorded - recomputed|")
    rp.add_argument("--keys", help="the fleet's public keys (default: keys/ of the log's run)")
    rp.set_defaults(func=cmd_replay)
    k = sub.add_parser("keys", help="the fleet's Ed25519 keys (every message is signed)")
    ksub = k.add_subparsers(dest="keys_command", required=True)
    ki = ksub.add_parser("init", help="a key pair for the server and for each agent")
    ki.add_argument("dir", help="directory to write them to (created, mode 0700)")
    ki.add_argument("--agents", type=_agent_ids, required=True, help="agent ids, e.g. 0-7")
    ki.set_defaults(func=cmd_keys)
    return p


def main(argv: list[str] | None = None) -> int:
    args = parser().parse_args(argv)
    try:
        return args.func(args)
    except (ConfigError, EnvelopeError, LogError, CheckpointError, StateError) as err:
        print(f"fednpg: error: {err}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("fednpg: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
