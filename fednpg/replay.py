"""``fednpg replay``: recompute the server from the recorded updates, check every broadcast.

The recorded agent messages are fed, round by round, to the server's own state machine
(``FedServer``: selection checks, validation, ``aggregation``), and each recorded
broadcast is compared with what that server would have sent. Exit status 0: every
broadcast fits and no update is duplicated or injected; 1 otherwise.

Design choices a user may want to know:
- The arithmetic is not re-implemented: a divergence means the deployed server computed
  something else from these updates, or the log does not hold what the server received.
- After a divergence the replay resynchronises on the recorded broadcast, so every
  round is checked on its own and all divergences are listed, the first one marked.
- A round's agents are those the recorded broadcast names (``agents=``); from round 1 on
  the replayed selection (seeded as in config.yaml) must agree with it.
- Missing: a selected agent whose update is not in the log. On its own this is a note
  (the server goes on without stragglers at its deadline); it fails the replay when the
  next broadcast does not fit without that update.
- Duplicate: a second, different update of one agent for one round and phase (a resend
  with identical bytes, as after a quorum re-broadcast, is only a note). Injected: an
  update the server must reject (agent not selected or unknown, wrong algo or size,
  malformed, a kind the algorithm does not use). Both fail the replay.
- Attribution: a divergence is blamed on the round's missing, duplicated or injected
  updates if there are any. Every message carries the CRC-32 of its payload in its label
  (``crc=``), so a payload altered in the log fails that check and is named with its
  sender. Only an alteration that also rewrites the label's crc stays unattributable:
  the broadcast depends on the updates only through their sum.
- ADMM's y is the mean of the latest y_i of every agent heard from, so a log that starts
  after round 1 is checked from the round by which every agent has been heard.
- Late replies: the next round's (signed) global names in ``used=`` the agents whose first
  replies formed the round, so a reply the recorder logged after the server's deadline is a
  note, not the false divergence it used to be (10% packet loss made one). And a round is
  replayed only once the log is ``LATE_S`` of log time past its end, so the recorder's own
  copies that DDS delivered late (10% loss delayed some by 8.9 s) are still counted in it.
- The line search is replayed too: its probe (y) and trial (the step lengths) broadcasts
  are recomputed from the logged replies, and the accepted step shows in the next
  broadcast's theta, so a server that accepted or rejected a step against the agents'
  reported KL and gain diverges there. A curvature reply logged but not named in the
  trial's ``agents=`` came after the server moved on: it is a note, not used. A gain
  reply that came after the round closed cannot be told apart yet (as with late updates).
- With observation normalisation, every global's moments must be the merge of the
  moments the previous rounds' replies carried, like theta and y.
- An agent that missed broadcasts asks (``resync``) for the y_i and lambda_i the server holds, and
  the server's ``dual`` answer must be the replayed server's own mirror of them.
- Broadcasts replayed into the log: every broadcast names the registrations it answers
  (``reg=``), and the agents act only on those naming their own. So a broadcast that names
  none of the registrations recorded in this log (a validly signed one of an earlier launch of
  the run, such as its ``done=1``, replayed into an extended run) is a note and left out, as the
  agents left it out.
- Signatures: with the fleet's public keys (``keys/`` of the run, or ``--keys``) every message
  is verified before anything else, as the nodes do; an unsigned or forged one is injected,
  named with the key that really signed it when that is one of the fleet's.
- ``delta``, ``eta``, the step rule, the algorithm, ``obs_norm`` and the selection seed come from
  config.yaml (default: the log's run directory). admm, fednpg, fednpg-cg and fedppo are all replayed.
"""
from __future__ import annotations

from collections import defaultdict
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import yaml

from fednpg_server_node.config import ServerConfig
from fednpg_server_node.server import FedServer, RoundResult, ServerState, is_resend
from msgs_adapter import registration
from msgs_adapter.envelope import AGENT_KINDS, Envelope, EnvelopeError, parse_label
from msgs_adapter.mcap_io import VECTOR_TYPE, LogError, cdr_layout, log_home, read_log
from msgs_adapter.names import REGISTER_TOPIC
from msgs_adapter.registration import Registry
from msgs_adapter.signing import Verifier

from .config import from_saved
from .runs import load_verifier

# How long after a round's end (the next global, in log time) its messages may still reach
# the recorder. Fast DDS repairs a lost datagram at the writer's next heartbeat (3 s by
# default) and holds back that writer's later samples until then: under 10% packet loss the
# recorder's copies came up to 8.9 s late, while the server had them in time.
LATE_S = 30.0


@dataclass
class Problem:
    round: int
    what: str                 # divergence | missing | duplicate | injected | incomplete | note
    detail: str
    agent: int | None = None
    fatal: bool = True

    def __str__(self) -> str:
        who = f" agent {self.agent}" if self.agent is not None else ""
        return f"round {self.round}{who}: {self.what}: {self.detail}"


@dataclass
class Upd:
    """An agent message of the log: its envelope, or why it does not decode."""
    env: Envelope | None
    agent: int | None
    kind: str
    error: str = ""


@dataclass
class Report:
    rounds: int = 0
    updates: int = 0
    broadcasts: int = 0
    max_error: float = 0.0
    problems: list[Problem] = field(default_factory=list)

    @property
    def passed(self) -> bool:
        return not any(p.fatal for p in self.problems)

    def first_divergence(self) -> Problem | None:
        return next((p for p in self.problems if p.what == "divergence"), None)


def load_server_config(log: str | Path, config: str | Path | None) -> tuple[ServerConfig, list[int]]:
    """ServerConfig and agent ids from a run's config.yaml (or a flat settings file)."""
    path = Path(config) if config else log_home(log) / "config.yaml"
    try:
        doc = yaml.safe_load(path.read_text()) or {}
    except (OSError, yaml.YAMLError) as err:
        hint = "" if config else " (pass --config)"
        raise LogError(f"cannot read config {path}: {getattr(err, 'strerror', None) or err}{hint}") from None
    settings = dict(doc.get("settings", doc)) if isinstance(doc, dict) else {}
    run = from_saved(settings)  # a key the log predates has its old behaviour (no line search, ...)
    return run.server, list(range(run.agents))


class Replayer:
    def __init__(self, cfg: ServerConfig, agent_ids: list[int], atol: float = 1e-9):
        self.cfg, self.agent_ids, self.atol = cfg, agent_ids, atol
        self.server: FedServer | None = None
        self.report = Report()
        self.suspects: dict[int, list[Problem]] = defaultdict(list)   # round -> its anomalies
        self.closed: int | None = None       # last round replayed to its result
        self.unheard: set[int] = set()       # agents whose cached y_i (ADMM) the log has not shown yet
        self.from_round_1 = False            # the log starts at round 1: the lambda_i mirror is whole

    def problem(self, p: Problem) -> None:
        self.report.problems.append(p)
        if p.what in ("missing", "duplicate", "injected"):
            self.suspects[p.round].append(p)

    # ---- one round --------------------------------------------------------------------
    def replay_round(self, k: int, broadcasts: list[Envelope], updates: list[Upd],
                     after: Envelope | None = None) -> None:
        globals_k = [b for b in broadcasts if b.kind == "global"]
        if not globals_k:
            if updates:
                self.problem(Problem(k, "incomplete", "no global broadcast of this round in the log"))
            return
        first = globals_k[0]
        if self.server is None:
            rng = np.random.default_rng(self.cfg.seed)
            state = ServerState(first.rows[0].copy(), first.rows[1].copy(), k - 1, rng.bit_generator.state,
                                obs=first.moments)
            self.server = FedServer(self.cfg, self.agent_ids, state)
            self.from_round_1 = k == 1  # else the mirror of each lambda_i misses the first rounds
            if k > 1 and self.cfg.algo == "admm":
                self.unheard = set(self.agent_ids)
                self.problem(Problem(k, "note", "the log starts after round 1: y averages the latest y_i of every "
                                                "agent, so broadcasts are checked from the round by which every "
                                                "agent has been heard", fatal=False))
        elif self.closed != k - 1:
            self.problem(Problem(k, "incomplete", f"round {k - 1} was not replayed, nothing to compare with"))
        elif not self.unheard:
            st = self.server.state
            stats = st.obs.vector() if st.obs is not None else np.zeros(0)
            for g in globals_k:
                self._compare(k - 1, g, [st.theta, st.y], f"theta^{k - 1}, y^{k - 1} (broadcast with round={k})",
                              stats)
        self.report.broadcasts += len(globals_k)
        st = self.server.state
        st.theta, st.y, st.round = first.rows[0].copy(), first.rows[1].copy(), k - 1  # resync
        if st.obs is not None and first.moments is not None:
            st.obs = first.moments
        if first.extra.get("done") == "1":
            self.closed = None
            return
        self.server.open_round()
        self.server.follow(first)
        self._check_selection(k, first)
        self._phases(k, broadcasts, self._resyncs(k, broadcasts, updates), after)

    def _resyncs(self, k: int, broadcasts: list[Envelope], updates: list[Upd]) -> list[Upd]:
        """An agent's resync and the server's dual answer: the y_i and lambda_i it handed over
        must be the replayed server's mirror (known when the log starts at round 1). Returns the
        round's other updates."""
        srv = self.server
        assert srv is not None
        asks = [u for u in updates if u.kind == "resync" and u.env is not None]
        for u in asks:
            expected = srv.resync(u.env)
            recorded = [b for b in broadcasts if b.kind == "dual" and b.extra.get("to") == str(u.agent)]
            self.report.broadcasts += len(recorded)
            if isinstance(expected, str):
                self.problem(Problem(k, "injected", expected, u.agent))
            elif not recorded:
                self.problem(Problem(k, "note", "asked for its dual state; the answer is not in the log", u.agent,
                                     fatal=False))
            elif self.from_round_1:
                for b in recorded:
                    self._compare(k, b, list(expected.rows), f"y_i, lambda_i handed to agent {u.agent}")
        asked = {str(u.agent) for u in asks}
        for b in broadcasts:
            if b.kind == "dual" and b.extra.get("to") not in asked:
                self.problem(Problem(k, "note", f"dual state sent to agent {b.extra.get('to')}, which the log "
                                                f"does not show asking for it", fatal=False))
        return [u for u in updates if u.kind != "resync"]

    def _check_selection(self, k: int, g: Envelope) -> None:
        assert self.server is not None
        try:
            named = sorted(int(a) for a in g.extra.get("agents", "").split(",") if a)
        except ValueError:
            named = []
        if named and named != self.server.selected:
            if k == 1:
                self.problem(Problem(k, "divergence", f"broadcast selects agents {named}, the seeded "
                                                      f"selection is {self.server.selected}"))
            self.server.selected = named

    def _phases(self, k: int, broadcasts: list[Envelope], updates: list[Upd], after: Envelope | None) -> None:
        """``after``: the next round's global, whose ``used=`` names the first replies that were in time."""
        srv = self.server
        assert srv is not None
        phase: tuple[str, str | None] = (srv.expect_kind, None)
        used: set[int] = set()
        trial = next((b for b in broadcasts if b.kind == "trial"), None)
        first = True
        superseded: set[str] = set()  # phase ids of broadcasts a restarted server re-sent otherwise
        while True:
            items = [(i, u) for i, u in enumerate(updates) if (u.kind, _it(u)) == phase]
            if first and after is not None and not self.cfg.screen:  # screened agents are absent from used= too
                items = self._in_time(k, items, after, "used", used)
            if phase[0] == "curv" and trial is not None:  # the trial names whose curvature was in time
                items = self._in_time(k, items, trial, "agents", used)
            first = False
            self._offer(k, items, used, superseded)
            for a in srv.missing():
                self.problem(Problem(k, "missing", f"asked, but no {phase[0]} of it is in the log", a,
                                     fatal=False))
            out = srv.close_phase()
            if out is None:
                self.problem(Problem(k, "incomplete", f"quorum of {self.cfg.min_agents} not met by the logged updates"))
                self.closed = None
                break
            if isinstance(out, RoundResult):
                self.closed = k
                self.unheard -= set(out.participants)
                break
            # a later phase (CG vector, line-search probe or trial): the recorded broadcast must
            # be what this server sends, so the line search's accept/reject is re-decided here
            it = out.extra.get("it")
            what = out.kind + (f" it={it}" if it is not None else "")
            recorded = [b for b in broadcasts if b.kind == out.kind and b.extra.get("it") == it]
            if not recorded:
                self.problem(Problem(k, "incomplete", f"{what} is not in the log"))
            # a server restarted mid-round re-opens it, maybe with another quorum: the log holds
            # the dead server's phase too. The one sent is this recompute's, or the last logged
            sent = next((b for b in recorded if b.extra.get("ph") == out.extra["ph"]), recorded[-1] if recorded else None)
            if sent is not None:
                srv.follow(sent)  # its replies answer the broadcast sent, whatever this recompute gives
            dead = [b for b in recorded if b.extra.get("ph") != sent.extra.get("ph")] if sent is not None else []
            superseded = {b.extra["ph"] for b in dead}
            for b in dead:
                self.problem(Problem(k, "note", f"{what} ph={b.extra['ph']} superseded: another launch of the "
                                                f"server re-opened the round", fatal=False))
            for b in recorded if not self.unheard else []:  # y is not known yet (see the docstring)
                if b.extra.get("ph") not in superseded:
                    self._compare(k, b, list(out.rows), what)
            self.report.broadcasts += len(recorded)
            phase = (srv.expect_kind, srv.expect_it)
        for i, u in enumerate(updates):
            if i not in used:
                self.problem(Problem(k, "injected", f"{u.kind} it={_it(u)} is no phase of this "
                                                    f"{self.cfg.algo} round", u.agent))

    def _in_time(self, k: int, items: list[tuple[int, Upd]], named_by: Envelope, key: str,
                 used: set[int]) -> list[tuple[int, Upd]]:
        """The replies the server's later (signed) broadcast names as in time; the others came
        after it moved on: a note, never a false divergence."""
        named = set(named_by.extra.get(key, "").split(","))
        asked = set(self.server.missing())  # an agent not asked at all is injected, not late
        late = {i for i, u in items if u.agent in asked and str(u.agent) not in named}
        for i, u in items:
            if i in late:
                used.add(i)
                self.problem(Problem(k, "note", f"{u.kind} logged, but the server's {named_by.kind} of round "
                                                f"{named_by.round} does not name it in {key}= (it came late)",
                                     u.agent, fatal=False))
        return [(i, u) for i, u in items if i not in late]

    def _offer(self, k: int, items: list[tuple[int, Upd]], used: set[int], superseded: set[str]) -> None:
        """``superseded``: phase ids of a dead server's broadcasts of this phase (answers to them are notes)."""
        srv = self.server
        assert srv is not None
        for i, u in items:
            used.add(i)
            self.report.updates += 1
            if u.env is None:
                self.problem(Problem(k, "injected", f"malformed {u.kind}: {u.error}", u.agent))
                continue
            if u.env.extra.get("ans") in superseded:
                self.problem(Problem(k, "note", f"{u.kind} answers the superseded broadcast ans={u.env.extra['ans']}",
                                     u.agent, fatal=False))
                continue
            if is_resend(srv.received.get(u.env.agent), u.env):
                self.problem(Problem(k, "note", "identical resend of its update", u.agent, fatal=False))
                continue
            reason = srv.offer(u.env)
            if reason is None:
                continue
            if reason.startswith("duplicate"):
                self.problem(Problem(k, "duplicate", "a second, different update (the first one counts)", u.agent))
            else:
                self.problem(Problem(k, "injected", reason, u.agent))

    def _compare(self, k: int, recorded: Envelope, expected: list[np.ndarray], what: str,
                 stats: np.ndarray | None = None) -> None:
        """Round ``k`` is the one whose updates produced ``recorded``; ``stats``: its merged
        observation moments (a global's stats block)."""
        stats = np.zeros(0) if stats is None else stats
        if recorded.rows.shape != (len(expected), expected[0].size) or recorded.stats.shape != stats.shape:
            err = float("inf")
        else:
            err = max(float(np.max(np.abs(r - e))) for r, e in zip([*recorded.rows, recorded.stats],
                                                                  [*expected, stats]) if r.size)
        self.report.max_error = max(self.report.max_error, err)
        if err <= self.atol:
            return
        cause = self.suspects.get(k, [])
        if cause:
            blame = "cause: " + "; ".join(f"{p.what} update of agent {p.agent} in round {p.round}" for p in cause)
            agent = cause[0].agent
        else:
            agent = None
            blame = ("not attributable to one agent: the updates enter the broadcast only through their sum"
                     if recorded.kind == "global" else f"this round's {recorded.kind} differs")
        self.problem(Problem(k, "divergence", f"recorded {what} differ from the recompute by "
                                              f"max |error| {err:.3g} (atol {self.atol:g}); {blame}", agent))


def _it(u: Upd) -> str | None:
    return u.env.extra.get("it") if u.env is not None else None


def _register(registry: Registry, raw: bytes, verifier: Verifier | None) -> None:
    """Take a recorded registration into ``registry`` as the server would (a malformed or
    forged one the server refused too; not by protocol, which logs recorded before it lack)."""
    from msgs_adapter.codec import text_from_cdr
    try:
        reg, info = registration.parse(text_from_cdr(raw))
    except ValueError:
        return
    if verifier is None or verifier.check_registration(info) is None:
        registry.offer(reg)


def _answers_any(registry: Registry, env: Envelope) -> bool:
    """A broadcast names a registration of the log (or the log predates ``reg=``, or holds none)."""
    named = env.extra.get(registration.ACK)
    return named is None or not registry.nonces or registry.names_any(named)


def _decode(raw: bytes) -> Envelope:
    from msgs_adapter.codec import from_cdr  # rclpy's deserializer: a few ms per Humanoid message
    return from_cdr(raw)


def replay(log: str | Path, cfg: ServerConfig, agent_ids: list[int], atol: float = 1e-9,
           verifier: Verifier | None = None, late_s: float = LATE_S) -> Report:
    """Replay a (possibly split) log; a round is handled once the log has moved two rounds on
    and ``late_s`` seconds of log time past the global that ended it, so memory holds the
    messages of about that long, whatever the run's length. With a ``verifier`` every
    message's signature is checked first: one that fails is named with its real signer (if it
    is one of the fleet's keys) and left out, as the nodes left it out."""
    rp = Replayer(cfg, agent_ids, atol)
    pending_b: dict[int, list[Envelope]] = defaultdict(list)
    pending_u: dict[int, list[Upd]] = defaultdict(list)
    opened: dict[int, int] = {}  # log time (ns) of each pending round's first global
    done_upto = 0
    truncated: list[str] = []
    seen_fednpg = False

    def flush(upto: int, now: int | None = None) -> None:
        nonlocal done_upto
        for k in sorted(set(pending_b) | set(pending_u)):
            ended = opened.get(k + 1)  # the next round's global closed this one
            if k > upto or (now is not None and ended is not None and now - ended < late_s * 1e9):
                break
            opened.pop(k, None)
            after = next((b for b in pending_b.get(k + 1, []) if b.kind == "global"), None)
            rp.replay_round(k, pending_b.pop(k, []), pending_u.pop(k, []), after)
            rp.report.rounds += rp.closed == k
            done_upto = max(done_upto, k)

    registry = Registry()  # the registrations in the log, as the server heard them
    for rec in read_log(log, truncated):
        if rec.topic == REGISTER_TOPIC:
            _register(registry, rec.data, verifier)
            continue
        if rec.type != VECTOR_TYPE:
            continue
        try:
            meta = parse_label(cdr_layout(rec.data).dims[0][0])
            kind, k = meta["kind"], int(meta["round"])
            agent = int(meta["agent"]) if meta.get("agent", "").isdigit() else None
        except (ValueError, IndexError, EnvelopeError):
            rp.problem(Problem(0, "injected", f"undecodable message on {rec.topic}"))
            continue
        seen_fednpg = True
        if k <= done_upto:
            if kind in AGENT_KINDS:
                rp.problem(Problem(k, "note", f"{kind} logged after the round was closed (late)", agent, fatal=False))
            continue
        try:
            env, error = _decode(rec.data), ""
        except EnvelopeError as err:
            env, error = None, str(err)
        forged = verifier.check(env) if verifier is not None and env is not None else None
        if forged:
            rp.problem(Problem(k, "injected", f"{forged} (on {rec.topic})", agent))
            continue
        if kind in AGENT_KINDS:
            pending_u[k].append(Upd(env, agent, kind, error))
        elif env is not None and not _answers_any(registry, env):
            rp.problem(Problem(k, "note", f"kind={kind} names no registration in this log (reg=): signed before "
                                          f"these agents started, replayed; the agents ignored it too", fatal=False))
        elif env is not None:
            pending_b[k].append(env)
            if kind == "global":
                opened.setdefault(k, rec.log_time)
                flush(k - 2, rec.log_time)
        else:
            rp.problem(Problem(k, "injected", f"malformed {kind} broadcast: {error}"))
    if not seen_fednpg:
        raise LogError(f"no fednpg traffic in {log}")
    flush(10**12)
    if rp.closed is not None:
        rp.problem(Problem(rp.closed, "note", "the log ends before this round's result was broadcast",
                           fatal=False))
    for path in truncated:
        rp.problem(Problem(done_upto, "note", f"{path} is truncated (recorder killed?)", fatal=False))
    return rp.report


def summary(report: Report) -> str:
    lines = [str(p) for p in report.problems]
    first = report.first_divergence()
    exact = "bit-identical" if report.max_error == 0 else f"max |error| {report.max_error:.3g}"
    if report.passed:
        lines.append(f"replay: PASS: {report.rounds} rounds, {report.updates} updates, {report.broadcasts} "
                     f"broadcasts fit the recompute ({exact})")
    else:
        head = f"first divergence: {first}" if first else \
            f"{sum(p.fatal for p in report.problems)} problem(s), the first: {next(p for p in report.problems if p.fatal)}"
        lines.append(f"replay: FAIL: {head}")
    return "\n".join(lines)


def main(log: str, config: str | None = None, atol: float = 1e-9, keys: str | None = None) -> int:
    cfg, agents = load_server_config(log, config)
    verifier = load_verifier(log, keys)
    report = replay(log, cfg, agents, atol, verifier)
    if verifier is None:
        report.problems.append(Problem(0, "note", "signatures not checked: no keys/ of the log's run (pass --keys)",
                                       fatal=False))
    print(summary(report))
    return 0 if report.passed else 1
