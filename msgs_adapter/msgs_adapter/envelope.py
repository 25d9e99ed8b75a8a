"""The fednpg/1 message envelope: metadata label plus a row-major float64 payload.

Pure numpy, no ROS import, so the simulator, the server core and the ROS codec all
speak (and validate) exactly the same protocol. The label travels in
``layout.dim[0].label`` of a Float64MultiArray, e.g.

    fednpg/1 kind=update algo=admm round=17 agent=3 d=4868

``d`` is the width of every payload row: the policy's dimension for vector kinds, the
number of scalars for the line search's (``curv``: 1, ``trial``/``lsgain``: the steps tried).
With ``stats=K`` the payload ends with a block of K more floats after the rows: observation
moments (``moments.py``), on a round's global broadcast (the merged statistics the policy
normalises its input with) and on an agent's first reply (those of the batch it sampled).
"""
from __future__ import annotations

import hashlib
import zlib
from dataclasses import dataclass, field, replace

import numpy as np

from .moments import Moments

VERSION = "fednpg/1"
REQUIRED_KEYS = ("kind", "algo", "round", "d")
# Number of payload rows each kind must carry; None means "decided by the algorithm"
# (hessian: 1 + d rows, checked against d below).
KIND_ROWS: dict[str, int | None] = {
    "global": 2,   # server -> agents: theta, y (y is zeros for algorithms without one)
    "update": 2,   # ADMM agent -> server: y_i, g_i
    "hessian": None,  # FedNPG agent -> server: g_i, then the d rows of H_i
    "grad": 1,     # FedNPG-CG agent -> server: g_i
    "cgvec": 1,    # FedNPG-CG server -> agents: the CG search vector v
    "fvp": 1,      # FedNPG-CG agent -> server: H_i v
    "delta": 1,    # FedPPO agent -> server: theta_i - theta
    # the trust-region safeguard of every NPG algorithm (docs/algorithm.md, "step rule"):
    "probe": 1,    # server -> agents: the candidate direction y (d wide)
    "curv": 1,     # agent -> server: y^T (H_i + damping I) y (1 wide)
    "trial": 1,    # server -> agents: the step lengths s_j to try along y (n wide)
    "lsgain": 2,   # agent -> server: surrogate gains, then mean KLs, at each s_j (n wide)
    # ADMM's catch-up of an agent that missed broadcasts (docs/algorithm.md, "rejoining"):
    "resync": 1,   # agent -> server: the last round it heard before this one (1 wide)
    "dual": 2,     # server -> that agent (to=): its y_i and lambda_i as the server holds them
}
AGENT_KINDS = frozenset({"update", "hessian", "grad", "fvp", "delta", "curv", "lsgain", "resync"})
STATS_KINDS = frozenset({"global", "update", "hessian", "grad", "delta"})  # may end with a stats block
MAX_TRIALS = 64    # widest trial an agent evaluates (the server's ls_steps is at most this)


class EnvelopeError(ValueError):
    """A message that must not be used; ``str(err)`` is a one-line reason."""


@dataclass(frozen=True)
class Envelope:
    """One protocol message. ``rows`` is a (rows, d) float64 array, ``stats`` the optional block."""

    kind: str
    algo: str
    round: int
    d: int
    rows: np.ndarray
    agent: int | None = None
    extra: dict[str, str] = field(default_factory=dict)
    stats: np.ndarray = field(default_factory=lambda: np.zeros(0))

    @property
    def payload_bytes(self) -> int:
        return int(self.rows.size + self.stats.size) * 8

    @property
    def moments(self) -> Moments | None:
        """The stats block as observation moments (validated by ``build``), if there is one."""
        return Moments.from_vector(self.stats) if self.stats.size else None

    def with_labels(self, **labels: str) -> "Envelope":
        """This message with ``labels`` added to (or replacing) its extra labels."""
        return replace(self, extra={**self.extra, **labels})

    def label(self) -> str:
        parts = [VERSION, f"kind={self.kind}", f"algo={self.algo}", f"round={self.round}"]
        if self.agent is not None:
            parts.append(f"agent={self.agent}")
        parts.append(f"d={self.d}")
        parts += [f"{k}={v}" for k, v in sorted(self.extra.items())]
        return " ".join(parts)


def expected_rows(kind: str, d: int) -> int:
    if kind not in KIND_ROWS:
        raise EnvelopeError(f"unknown kind {kind!r}")
    n = KIND_ROWS[kind]
    return 1 + d if n is None else n


def parse_label(label: str) -> dict[str, str]:
    """Split a ``fednpg/1 k=v ...`` label into a dict, or raise EnvelopeError."""
    words = label.split()
    if not words or words[0] != VERSION:
        got = words[0] if words else "<empty>"
        raise EnvelopeError(f"wrong protocol version {got!r}, expected {VERSION!r}")
    meta: dict[str, str] = {}
    for w in words[1:]:
        key, sep, value = w.partition("=")
        if not sep or not key or not value:
            raise EnvelopeError(f"malformed label field {w!r}")
        if key in meta:
            raise EnvelopeError(f"label key {key!r} given twice")
        meta[key] = value
    missing = [k for k in REQUIRED_KEYS if k not in meta]
    if missing:
        raise EnvelopeError(f"label lacks required key(s) {', '.join(missing)}")
    return meta


def _as_int(meta: dict[str, str], key: str) -> int:
    try:
        value = int(meta[key])
    except ValueError:
        raise EnvelopeError(f"label key {key}={meta[key]!r} is not an integer") from None
    if value < 0:
        raise EnvelopeError(f"label key {key}={value} is negative")
    return value


def build(label: str, data: np.ndarray, shape: tuple[int, ...] | None = None) -> Envelope:
    """Validate a label and a flat payload and return the Envelope.

    ``shape`` is what the sender's dims claimed (rows, d); it must agree with the label.
    """
    meta = parse_label(label)
    kind = meta.pop("kind")
    algo = meta.pop("algo")
    rnd = _as_int(meta, "round")
    d = _as_int(meta, "d")
    agent = _as_int(meta, "agent") if "agent" in meta else None
    for key in ("round", "d", "agent"):
        meta.pop(key, None)
    if kind in AGENT_KINDS and agent is None:
        raise EnvelopeError(f"kind={kind} message lacks the agent key")
    if kind not in AGENT_KINDS and agent is not None:  # a broadcast is the server's: its key, never an agent's
        raise EnvelopeError(f"kind={kind} is a server broadcast and carries no agent key (agent={agent})")
    if d == 0:
        raise EnvelopeError("d=0: empty parameter vector")
    n_rows = expected_rows(kind, d)
    if shape is not None and tuple(shape) != (n_rows, d):
        raise EnvelopeError(f"dims say {tuple(shape)}, kind={kind} with d={d} needs ({n_rows}, {d})")
    k = _as_int(meta, "stats") if "stats" in meta else 0
    if k and kind not in STATS_KINDS:
        raise EnvelopeError(f"kind={kind} carries no stats block, the label says stats={k}")
    flat = np.asarray(data, dtype=np.float64).reshape(-1)
    if flat.size != n_rows * d + k:
        tail = f" + stats={k}" if k else ""
        raise EnvelopeError(f"payload has {flat.size} values, kind={kind} with d={d}{tail} needs {n_rows * d + k}")
    if not np.isfinite(flat).all():
        bad = int(np.count_nonzero(~np.isfinite(flat)))
        raise EnvelopeError(f"payload has {bad} non-finite value(s)")
    if "crc" in meta and meta["crc"] != checksum(flat):
        raise EnvelopeError(f"payload does not match its checksum crc={meta['crc']} (altered after it was sent)")
    stats = flat[n_rows * d:]
    if k:
        try:
            Moments.from_vector(stats)
        except ValueError as err:
            raise EnvelopeError(f"stats block: {err}") from None
    return Envelope(kind, algo, rnd, d, flat[:n_rows * d].reshape(n_rows, d), agent, meta, stats)


def checksum(data: np.ndarray) -> str:
    """CRC-32 of the float64 payload: makes a payload altered in a log attributable to its sender."""
    return f"{zlib.crc32(memoryview(np.ascontiguousarray(data, dtype=np.float64)).cast('B')):08x}"


def phase_id(msg: Envelope, before: str = "") -> str:
    """A broadcast's place in its round (``ph=`` on it, ``ans=`` on a reply to it): a digest of
    its round, kind and payload, chained to the phase id of the round's broadcast before it
    (``before``; none for the round's global). A server restarted mid-round may re-open the
    round with another quorum and so other probes and CG vectors under the same round and kind;
    a reply names the very broadcast it answers, so a cached or replayed answer to the dead
    server's phase is refused, and an agent refuses a trial that is not along its probe."""
    h = hashlib.sha256(f"{before} {msg.round} {msg.kind} {msg.extra.get('it', '')} ".encode())
    h.update(memoryview(np.ascontiguousarray(msg.rows)).cast("B"))
    h.update(memoryview(np.ascontiguousarray(msg.stats)).cast("B"))
    return h.hexdigest()[:16]


def make(kind: str, algo: str, rnd: int, rows: np.ndarray | list[np.ndarray],
         agent: int | None = None, stats: np.ndarray | None = None, **extra: str) -> Envelope:
    """Build an outgoing Envelope from vectors (checked the same way as incoming ones).

    Every message carries ``crc=`` (CRC-32 of its whole payload) in its label.
    """
    arr = np.ascontiguousarray(np.vstack(rows) if isinstance(rows, list) else rows, dtype=np.float64)
    if arr.ndim == 1:
        arr = arr[None, :]
    d = arr.shape[1]
    labels = {k: str(v) for k, v in extra.items()}
    flat = arr
    if stats is not None and np.size(stats):
        labels["stats"] = str(np.size(stats))
        flat = np.concatenate([arr.ravel(), np.asarray(stats, dtype=np.float64).ravel()])
    env = Envelope(kind, algo, int(rnd), int(d), arr, agent, {**labels, "crc": checksum(flat)})
    return build(env.label(), flat, arr.shape)
