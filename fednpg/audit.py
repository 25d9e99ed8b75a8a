"""``fednpg audit``: the bytes each agent sent each round, read from MCAP logs, against theory.

Design choices a user may want to know:
- Agents are told apart by the label's ``agent=`` key, never by topic, so namespaced fleets
  and rogue publishers are counted under the agent id they claim.
- Payload bytes are 8 x the float64 values in ``data``; wire bytes are the whole CDR
  message as recorded (header, layout, label, padding). Both come from the CDR header
  (``mcap_io.cdr_layout``): the float64 payload itself is never decoded.
- Every fednpg vector message counts, including duplicates and rejected ones, since they
  all crossed the network; a ratio above 1 shows them. The theory per agent per round is
  2d*8 (admm), (d+d^2)*8 (fednpg), (1+c)*d*8 with c the round's cgvec broadcasts
  (fednpg-cg), d*8 (fedppo), plus the line search's scalars: 8 per probe and 16 per
  step length in a trial (a gain and a KL), plus, with observation normalisation, the
  batch's observation moments: as many floats as the round's global carries (``stats=``).
- A log is a rosbag2 bag directory (``traffic/``), a run directory, or a bare .mcap; a bag
  of several files is read as one. A file cut short by a killed recorder is audited up to its
  last complete chunk and flagged "truncated".
- Every other topic (register, status, metrics, /diagnostics, /fednpg/telemetry/*) is reported
  as control traffic, apart, by its last name (telemetry as one).
- With the fleet's public keys (``keys/`` of the log's run, or ``--keys``) every vector message's
  signature is verified too (this decodes the payloads), and so is each JSON message's
  (registrations and agents' metrics by their agent's key, statuses by the server's): the
  report counts the verified, unsigned and forged ones and names each forgery's claimed and
  real sender. The per-round telemetry (``std_msgs/Float64``) has no room for a signature: the
  signed record of a round is its broadcasts, which replay recomputes.
"""
from __future__ import annotations

import json
import sys
from collections import Counter, defaultdict
from dataclasses import dataclass, field
from pathlib import Path

from msgs_adapter.envelope import AGENT_KINDS, EnvelopeError, parse_label
from msgs_adapter.mcap_io import VECTOR_TYPE, LogError, cdr_layout, read_log, series
from msgs_adapter.signing import SERVER, Verifier, principal

from .runs import load_verifier

BROADCAST_KINDS = ("global", "cgvec", "probe", "trial", "dual")
SIGNED_JSON = ("register", "status", "metrics")  # control_kind of the JSON messages that carry sig=


@dataclass
class Bytes:
    messages: int = 0
    floats: int = 0
    payload: int = 0
    wire: int = 0

    def add(self, floats: int, wire: int) -> None:
        self.messages += 1
        self.floats += floats
        self.payload += 8 * floats
        self.wire += wire


@dataclass
class RoundAudit:
    round: int
    agents: dict[int, Bytes] = field(default_factory=lambda: defaultdict(Bytes))
    downlink: dict[str, Bytes] = field(default_factory=lambda: defaultdict(Bytes))  # by kind
    cg_iterations: int = 0
    probes: int = 0             # line-search probes (each answered by 1 scalar)
    trial_steps: int = 0        # step lengths tried (each answered by a gain and a KL)
    stats: int = 0              # the global's observation moments (each agent returns its batch's)
    done: bool = False          # the final broadcast that tells agents to stop


@dataclass
class LogAudit:
    name: str
    files: list[str]
    algo: str = ""
    d: int = 0
    rounds: dict[int, RoundAudit] = field(default_factory=dict)
    control: dict[str, Bytes] = field(default_factory=lambda: defaultdict(Bytes))
    unparsed: Bytes = field(default_factory=Bytes)
    truncated: list[str] = field(default_factory=list)
    signatures: Counter = field(default_factory=Counter)   # verified | unsigned | forged (empty: not checked)
    forgeries: list[str] = field(default_factory=list)

    def theory(self, r: RoundAudit) -> int:
        """Theoretical uplink payload of one agent in round ``r``, in bytes."""
        d = self.d
        base = {"admm": 2 * d, "fednpg": d + d * d, "fednpg-cg": (1 + r.cg_iterations) * d,
                "fedppo": d}.get(self.algo, 0)
        return 8 * (base + r.probes + 2 * r.trial_steps + r.stats)

    def uplink_total(self) -> tuple[Bytes, int]:
        """All uplink traffic, and the theory for the same (round, agent) cells."""
        tot, theory = Bytes(), 0
        for r in self.rounds.values():
            for b in r.agents.values():
                tot.messages, tot.floats = tot.messages + b.messages, tot.floats + b.floats
                tot.payload, tot.wire = tot.payload + b.payload, tot.wire + b.wire
                theory += self.theory(r)
        return tot, theory

    def downlink_total(self) -> Bytes:
        tot = Bytes()
        for r in self.rounds.values():
            for b in r.downlink.values():
                tot.messages, tot.floats = tot.messages + b.messages, tot.floats + b.floats
                tot.payload, tot.wire = tot.payload + b.payload, tot.wire + b.wire
        return tot


def control_kind(topic: str) -> str:
    """``/robot_3/fednpg/agent_3/metrics`` -> metrics; every ``/fednpg/telemetry/x`` -> telemetry."""
    return "telemetry" if "/fednpg/telemetry/" in topic else topic.rsplit("/", 1)[-1]


def audit(path: str | Path, verifier: Verifier | None = None) -> LogAudit:
    """Count the traffic of one (possibly split) log; LogError if it has no fednpg traffic."""
    parts = series(path)
    log = LogAudit(str(path), [str(p) for p in parts])
    algos: Counter = Counter()
    for rec in read_log(path, log.truncated):
        if rec.type != VECTOR_TYPE:
            log.control[control_kind(rec.topic)].add(0, len(rec.data))
            if verifier is not None and control_kind(rec.topic) in SIGNED_JSON:
                _verify_json(log, verifier, rec.data, rec.topic)
            continue
        try:
            layout = cdr_layout(rec.data)
            meta = parse_label(layout.dims[0][0] if layout.dims else "")
            rnd, width = int(meta["round"]), int(meta["d"])
        except (ValueError, EnvelopeError):
            log.unparsed.add(0, len(rec.data))
            continue
        kind, agent = meta["kind"], meta.get("agent", "")
        if kind in AGENT_KINDS and agent.isdigit():
            log.rounds.setdefault(rnd, RoundAudit(rnd)).agents[int(agent)].add(layout.count, len(rec.data))
        elif kind in BROADCAST_KINDS:
            r = log.rounds.setdefault(rnd, RoundAudit(rnd))
            r.downlink[kind].add(layout.count, len(rec.data))
            r.cg_iterations += kind == "cgvec"
            r.probes += kind == "probe"
            r.trial_steps += width if kind == "trial" else 0
            r.done |= meta.get("done") == "1"
            if kind == "global" and not meta.get("done") and meta.get("stats", "").isdigit():
                r.stats = int(meta["stats"])
        else:
            log.unparsed.add(layout.count, len(rec.data))
            continue
        algos[meta["algo"]] += 1
        if verifier is not None:
            _verify(log, verifier, rec.data, rec.topic)
        if kind == "global":
            log.d = log.d or width
    if not log.rounds:
        raise LogError(f"no fednpg traffic in {path}")
    log.algo = algos.most_common(1)[0][0]
    return log


def _verify(log: LogAudit, verifier: Verifier, data: bytes, topic: str) -> None:
    from msgs_adapter.codec import from_cdr  # rclpy's deserializer, only when verifying
    try:
        env = from_cdr(data)
    except EnvelopeError:
        return  # counted as bytes; replay names it
    _tally(log, verifier.check(env), topic)


def _verify_json(log: LogAudit, verifier: Verifier, data: bytes, topic: str) -> None:
    """A registration or an agent's metrics must be signed by its agent, a status by the server."""
    from msgs_adapter.codec import text_from_cdr
    kind = control_kind(topic)
    try:
        info = json.loads(text_from_cdr(data))
        claimed = SERVER if kind == "status" else principal(int(info["agent"]))
    except (ValueError, KeyError, TypeError):
        log.signatures["malformed"] += 1
        return
    _tally(log, verifier.check_fields(info, claimed, kind), topic)


def _tally(log: LogAudit, reason: str | None, topic: str) -> None:
    """Count a signature check's outcome; a failure is listed with the topic it came on."""
    log.signatures["verified" if reason is None else reason.split(":")[0]] += 1
    if reason is not None:
        log.forgeries.append(f"{reason} (on {topic})")


# ---- output -------------------------------------------------------------------------
def _ratio(payload: int, theory: int) -> str:
    return f"{payload / theory:.3f}" if theory else "-"


def table(log: LogAudit) -> str:
    """Human-readable report of one log."""
    state = f"truncated ({', '.join(log.truncated)})" if log.truncated else "complete"
    agents = sorted({a for r in log.rounds.values() for a in r.agents})
    rounds = sum(1 for r in log.rounds.values() if r.agents or not r.done)
    lines = [f"{log.name}: algo={log.algo or '?'} d={log.d:,} rounds={rounds} "
             f"agents={','.join(map(str, agents))} files={len(log.files)} ({state})",
             f"{'round':>5} {'agent':>5} {'msgs':>4} {'float64':>12} {'payload_B':>14} {'wire_B':>14} "
             f"{'theory_B':>14} {'ratio':>6}"]
    for rnd in sorted(log.rounds):
        r = log.rounds[rnd]
        for a in sorted(r.agents):
            b = r.agents[a]
            th = log.theory(r)
            lines.append(f"{rnd:>5} {a:>5} {b.messages:>4} {b.floats:>12,} {b.payload:>14,} {b.wire:>14,} "
                         f"{th:>14,} {_ratio(b.payload, th):>6}")
    lines.append(f"{'round':>5} {'downlink':<20} {'payload_B':>14} {'wire_B':>14}")
    for rnd in sorted(log.rounds):
        r = log.rounds[rnd]
        what = ", ".join(f"{b.messages} {k}" for k, b in sorted(r.downlink.items())) + (" (done)" if r.done else "")
        lines.append(f"{rnd:>5} {what:<20} {sum(b.payload for b in r.downlink.values()):>14,} "
                     f"{sum(b.wire for b in r.downlink.values()):>14,}")
    up, theory = log.uplink_total()
    down = log.downlink_total()
    lines += [f"uplink total:   {up.messages} msgs, payload {up.payload:,} B, wire {up.wire:,} B, "
              f"theory {theory:,} B, ratio {_ratio(up.payload, theory)}",
              f"downlink total: {down.messages} msgs, payload {down.payload:,} B, wire {down.wire:,} B"]
    if log.control:
        lines.append("control: " + ", ".join(f"{k} {b.messages} msgs {b.wire:,} B"
                                                      for k, b in sorted(log.control.items())))
    if log.unparsed.messages:
        lines.append(f"not fednpg/1: {log.unparsed.messages} msgs, {log.unparsed.wire:,} B")
    if log.signatures:
        lines.append("signatures: " + ", ".join(f"{n} {k}" for k, n in sorted(log.signatures.items())))
        lines += [f"  {f}" for f in log.forgeries]
    else:
        lines.append("signatures: not checked (no keys/ of the log's run; pass --keys)")
    return "\n".join(lines)


def _bytes(b: Bytes) -> dict:
    return {"messages": b.messages, "float64": b.floats, "payload_bytes": b.payload, "wire_bytes": b.wire}


def as_dict(log: LogAudit) -> dict:
    up, theory = log.uplink_total()
    return {
        "name": log.name, "files": log.files, "truncated": log.truncated, "algo": log.algo, "d": log.d,
        "rounds": [{"round": r.round, "cg_iterations": r.cg_iterations, "done": r.done,
                    "theory_payload_bytes_per_agent": log.theory(r),
                    "agents": {str(a): _bytes(b) for a, b in sorted(r.agents.items())},
                    "downlink": {k: _bytes(b) for k, b in sorted(r.downlink.items())}}
                   for r in (log.rounds[k] for k in sorted(log.rounds))],
        "totals": {"uplink": {**_bytes(up), "theory_payload_bytes": theory},
                   "downlink": _bytes(log.downlink_total())},
        "control": {k: _bytes(b) for k, b in sorted(log.control.items())},
        "unparsed": _bytes(log.unparsed),
        "signatures": dict(log.signatures), "forgeries": log.forgeries,
    }


def plot(logs: list[LogAudit], out: str | Path) -> Path:
    """Paper-style overhead figure: mean uplink bytes per agent over rounds, log scale."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.ticker import MaxNLocator

    fig, ax = plt.subplots(figsize=(6, 4))
    algos = Counter(log.algo for log in logs)
    for log in logs:
        rounds = [k for k in sorted(log.rounds) if log.rounds[k].agents]
        per_agent = [sum(b.payload for b in log.rounds[k].agents.values()) / len(log.rounds[k].agents)
                     for k in rounds]
        label = log.algo if algos[log.algo] == 1 else f"{log.algo} ({Path(log.name).parent.name or log.name})"
        line, = ax.plot(rounds, per_agent, marker="o", ms=3, label=label)
        ax.plot(rounds, [log.theory(log.rounds[k]) for k in rounds], ls=":", color=line.get_color())
    ax.set_yscale("log")
    ax.xaxis.set_major_locator(MaxNLocator(integer=True))
    ax.set_xlabel("round")
    ax.set_ylabel("uplink bytes per agent (dotted: theory)")
    ax.set_title(f"Communication overhead, d={logs[0].d:,}" if len({g.d for g in logs}) == 1 else
                 "Communication overhead")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(loc="best")
    fig.tight_layout()
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=150)
    plt.close(fig)
    return out


def main(paths: list[str], as_json: bool = False, plot_to: str | None = None, keys: str | None = None) -> int:
    logs = [audit(p, load_verifier(p, keys)) for p in paths]
    if as_json:
        print(json.dumps({"logs": [as_dict(g) for g in logs]}, indent=1))
    else:
        print("\n\n".join(table(g) for g in logs))
    if plot_to:
        print(f"wrote {plot(logs, plot_to)}", file=sys.stderr if as_json else sys.stdout)
    return 0
