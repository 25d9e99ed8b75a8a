"""Ed25519 signatures on every fednpg message: who sent it, unaltered, for this round and kind.

The registry wheels' Fast DDS has no DDS-Security, so anything on the domain can publish on
any topic, and the CRC in a label is no authentication. Every message therefore carries
``sig=`` in its label: an Ed25519 signature (``cryptography``) over the rest of the label
(kind, algo, round, agent, d and every other key, so an old message replayed into another
round fails) and the SHA-256 of the payload. The key that must verify it is the claimed
sender's: the server's for broadcasts, agent i's for ``agent=i``, whatever topic it came on.
JSON messages (an agent's registration, the server's status) carry the same signature over
their other fields. A federation with a run id (``fednpg run`` and ``fednpg init`` make one)
puts ``run=<id>`` under every signature and refuses a validly signed message of another run:
robots keep their keys across training runs, and round numbers repeat.

Key files (``fednpg keys init``): ``server.key`` / ``agent_<i>.key`` (PKCS#8 PEM, mode 0600,
one per machine) and the matching ``.pub`` files, which every participant may hold.
"""
from __future__ import annotations

import base64
import dataclasses
import hashlib
import json
import os
import shutil
from pathlib import Path

import numpy as np
from cryptography.exceptions import InvalidSignature
from cryptography.hazmat.primitives import serialization
from cryptography.hazmat.primitives.asymmetric.ed25519 import Ed25519PrivateKey, Ed25519PublicKey

from .checks import ConfigError
from .envelope import AGENT_KINDS, Envelope

SIG = "sig"
RUN = "run"    # the federation's run id (label key and JSON field), inside the signature
SERVER = "server"


def principal(agent: int | None) -> str:
    """The key name a message must be signed with: its claimed sender."""
    return SERVER if agent is None else f"agent_{agent}"


def signed_bytes(env: Envelope) -> bytes:
    """What a signature covers: the label without ``sig=``, and the payload's SHA-256."""
    unsigned = dataclasses.replace(env, extra={k: v for k, v in env.extra.items() if k != SIG})
    h = hashlib.sha256(memoryview(np.ascontiguousarray(env.rows)).cast("B"))
    h.update(memoryview(np.ascontiguousarray(env.stats)).cast("B"))
    return unsigned.label().encode() + b"\n" + h.digest()


def _b64(raw: bytes) -> str:
    return base64.urlsafe_b64encode(raw).decode().rstrip("=")


def _unb64(text: str) -> bytes:
    return base64.urlsafe_b64decode(text + "=" * (-len(text) % 4))


def _fields_bytes(info: dict) -> bytes:
    return json.dumps({k: v for k, v in info.items() if k != SIG}, sort_keys=True).encode()


class Signer:
    """Signs as ``name``; with a ``run`` id, every message first gets ``run=`` (so the signature
    binds it to this federation: robots keep their keys from one training run to the next)."""

    def __init__(self, key: Ed25519PrivateKey, name: str, run: str = ""):
        self.key, self.name, self.run = key, name, run

    @classmethod
    def load(cls, keys_dir: str | Path, name: str, run: str = "") -> "Signer":
        path = Path(keys_dir) / f"{name}.key"
        try:
            key = serialization.load_pem_private_key(path.read_bytes(), password=None)
        except (OSError, ValueError, TypeError) as err:
            raise ConfigError(f"cannot read private key {path}: {err}") from None
        if not isinstance(key, Ed25519PrivateKey):
            raise ConfigError(f"{path} is not an Ed25519 private key")
        return cls(key, name, run)

    def sign(self, env: Envelope) -> Envelope:
        extra = {k: v for k, v in env.extra.items() if k != SIG}
        env = dataclasses.replace(env, extra={**extra, RUN: self.run} if self.run else extra)
        sig = _b64(self.key.sign(signed_bytes(env)))
        return env.with_labels(**{SIG: sig})

    def sign_fields(self, info: dict) -> dict:
        """A JSON message with ``sig=`` over its other fields (and ``run`` with a run id)."""
        info = {**info, RUN: self.run} if self.run else info
        return {**info, SIG: _b64(self.key.sign(_fields_bytes(info)))}


class Verifier:
    """The public keys of a fleet; ``check`` says why a message must not be used, or None."""

    def __init__(self, keys: dict[str, Ed25519PublicKey], run: str = ""):
        self.keys, self.run = keys, run

    @classmethod
    def load(cls, keys_dir: str | Path, names: list[str] | None = None, run: str = "") -> "Verifier":
        """The ``*.pub`` in ``keys_dir``: ``names`` only (each must be there), or every one.
        With a ``run`` id, a validly signed message of another run (or of none) is refused."""
        keys = {}
        for path in sorted(Path(keys_dir).glob("*.pub")):
            if names is not None and path.stem not in names:
                continue  # an agent trusts the server's key only, never another agent's
            try:
                key = serialization.load_pem_public_key(path.read_bytes())
            except (OSError, ValueError) as err:
                raise ConfigError(f"cannot read public key {path}: {err}") from None
            if not isinstance(key, Ed25519PublicKey):
                raise ConfigError(f"{path} is not an Ed25519 public key")
            keys[path.stem] = key
        missing = sorted(set(names or []) - set(keys))
        if missing:
            raise ConfigError(f"no public key for {', '.join(missing)} in {keys_dir} (fednpg keys init)")
        return cls(keys, run)

    def _verify(self, name: str, sig: str, data: bytes) -> bool:
        try:
            self.keys[name].verify(_unb64(sig), data)
            return True
        except (InvalidSignature, ValueError, KeyError):
            return False

    def signer_of(self, sig: str, data: bytes) -> str | None:
        """Whose key, if any, made this signature (to name the real sender of a forgery)."""
        return next((name for name in self.keys if self._verify(name, sig, data)), None)

    def _reason(self, claimed: str, sig: str | None, data: bytes, what: str, run: object = None) -> str | None:
        if sig is None:
            return f"unsigned: {what} claims to be from {claimed} and carries no signature"
        if claimed not in self.keys:
            return f"unsigned: {what} claims to be from {claimed}, which has no key in this fleet"
        if self._verify(claimed, sig, data):
            if self.run and run != self.run:
                return (f"other run: {what} from {claimed} is validly signed but of run {run or '(none)'}, this "
                        f"federation is run {self.run} (a message replayed from another run with the same keys?)")
            return None
        real = self.signer_of(sig, data)
        by = f"signed by {real}" if real else "signed by no key of this fleet (or altered)"
        return f"forged: {what} claims to be from {claimed}, {by}"

    def check(self, env: Envelope) -> str | None:
        """An agent kind must verify with its agent's key, a broadcast with the server's
        (``build`` refuses an agent= on a broadcast, so no agent key can ever vouch for one)."""
        what = f"kind={env.kind} round={env.round}"
        claimed = principal(env.agent) if env.kind in AGENT_KINDS else SERVER
        return self._reason(claimed, env.extra.get(SIG), signed_bytes(env), what, env.extra.get(RUN))

    def check_fields(self, info: dict, claimed: str, what: str) -> str | None:
        """A JSON message that must be signed by ``claimed``."""
        sig = info.get(SIG)
        if sig is not None and not isinstance(sig, str):
            return f"malformed: {what}'s sig is not a string"
        return self._reason(claimed, sig, _fields_bytes(info), what, info.get(RUN))

    def check_registration(self, info: dict) -> str | None:
        return self.check_fields(info, principal(int(info["agent"])), "registration")


def init_keys(keys_dir: str | Path, agents: list[int]) -> list[Path]:
    """Write a key pair for the server and each agent; never overwrites a private key."""
    out = Path(keys_dir)
    out.mkdir(parents=True, exist_ok=True)
    os.chmod(out, 0o700)
    written = []
    for name in [SERVER, *(principal(a) for a in agents)]:
        priv = out / f"{name}.key"
        if priv.exists():
            raise ConfigError(f"{priv} exists: keys are never overwritten (remove it to make a new one)")
        key = Ed25519PrivateKey.generate()
        fd = os.open(priv, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
        with os.fdopen(fd, "wb") as f:
            f.write(key.private_bytes(serialization.Encoding.PEM, serialization.PrivateFormat.PKCS8,
                                      serialization.NoEncryption()))
        pub = out / f"{name}.pub"
        pub.write_bytes(key.public_key().public_bytes(serialization.Encoding.PEM,
                                                      serialization.PublicFormat.SubjectPublicKeyInfo))
        written += [priv, pub]
    return written


def node_keys_dir(keys_dir: str | Path, name: str) -> Path:
    """Where ``provision_keys`` puts node ``name``'s private key and the public keys it checks."""
    return Path(keys_dir) / "nodes" / name


def provision_keys(keys_dir: str | Path, agents: list[int]) -> None:
    """A key pair per node, each private key alone in its node's directory (mode 0700) with
    the public keys that node verifies: the server's for an agent, every agent's for the
    server. So a compromised agent process on this machine holds no other node's key."""
    keys = Path(keys_dir)
    init_keys(keys, agents)
    for name in [SERVER, *(principal(a) for a in agents)]:
        own = node_keys_dir(keys, name)
        own.mkdir(parents=True, mode=0o700)
        (keys / f"{name}.key").rename(own / f"{name}.key")
        for peer in ([principal(a) for a in agents] if name == SERVER else [SERVER]):
            shutil.copyfile(keys / f"{peer}.pub", own / f"{peer}.pub")
