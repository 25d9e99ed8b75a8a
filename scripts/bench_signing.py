"""What signing and verifying cost per message, at Swimmer and Humanoid size.

    python scripts/bench_signing.py [--repeat 50]

An ADMM update (y_i, g_i: 2 x d float64) is signed by its agent and verified by the server
(SHA-256 of the payload, then Ed25519 over label + digest); a global broadcast (theta, y)
the other way round. Best and median of --repeat, one core.
"""
from __future__ import annotations

import argparse
import statistics
import tempfile
import time

import numpy as np

from msgs_adapter.envelope import make
from msgs_adapter.signing import Signer, Verifier, init_keys

SIZES = {"Swimmer-v4": 4_868, "Hopper-v4": 18_438, "Humanoid-v4": 727_074}


def timed(fn, repeat: int) -> tuple[float, float]:
    out = []
    for _ in range(repeat):
        t = time.perf_counter()
        fn()
        out.append(time.perf_counter() - t)
    return min(out), statistics.median(out)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--repeat", type=int, default=50)
    a = p.parse_args(argv)
    with tempfile.TemporaryDirectory() as keys:
        init_keys(keys, [0])
        agent, verifier = Signer.load(keys, "agent_0"), Verifier.load(keys)
        print("| task | d | message | sign ms (best / median) | verify ms (best / median) |")
        print("|---|---|---|---|---|")
        rng = np.random.default_rng(0)
        for task, d in SIZES.items():
            env = make("update", "admm", 7, [rng.standard_normal(d), rng.standard_normal(d)], agent=0,
                       eps=2, steps=2048)
            signed = agent.sign(env)
            assert verifier.check(signed) is None
            s, v = timed(lambda: agent.sign(env), a.repeat), timed(lambda: verifier.check(signed), a.repeat)
            print(f"| {task} | {d:,} | update, {16 * d / 1e6:.2f} MB | {1e3 * s[0]:.3f} / {1e3 * s[1]:.3f} | "
                  f"{1e3 * v[0]:.3f} / {1e3 * v[1]:.3f} |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
