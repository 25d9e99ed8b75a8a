"""The learner's bits on a few short runs, to tell whether this machine and code reproduce the
ones that recorded them.

    python scripts/learner_fingerprint.py            # compare with tests/data/learner_fingerprint.json
    python scripts/learner_fingerprint.py --write    # record this machine's (a deliberate numeric change)

Why: the horizon runs go on across sessions, each on a new machine, from committed resume
points, and a continued run equals its uninterrupted twin only if machine and code give the
same bits. Once, reruns on a new machine were other trajectories than the runs they replaced,
and nothing recorded could tell code from machine. The fingerprint is the sha256 of theta
after each of three rounds of small runs (every algorithm, both step rules, selection, a task
whose episodes end early), recorded with the versions and CPU. tests/test_fingerprint.py
holds the code to it where the CPU and versions are the recorded ones. A change that alters
the numbers rewrites the file on purpose, and says so in its commit: the committed runs still
going then continue under other numerics.
"""
from __future__ import annotations

import argparse
import hashlib
import json
import sys
import tempfile
from pathlib import Path

from fednpg.config import from_dict, versions
from fednpg.simulate import simulate
from fednpg_server_node import checkpoint

RECORD = Path(__file__).resolve().parents[1] / "tests" / "data" / "learner_fingerprint.json"
ROUNDS = 3
# The tasks' own networks and a batch of 1,024: BLAS picks its kernels by the shapes too.
SMALL = {"env": "Swimmer-v4", "agents": 2, "steps": 1024, "keep_checkpoints": 0, "iterations": ROUNDS}
CASES: dict[str, dict] = {
    "admm": {},
    "admm_step=paper": {"step": "paper"},
    "fednpg-cg": {"algo": "fednpg-cg"},
    "fedppo": {"algo": "fedppo"},
    "admm_fraction=0.5": {"agents": 4, "fraction": 0.5},
    "admm_hopper": {"env": "Hopper-v4"},
}


def fingerprint() -> dict[str, list[str]]:
    """Per case, the sha256 of theta after each round."""
    out = {}
    with tempfile.TemporaryDirectory() as tmp:
        for name, settings in CASES.items():
            run = Path(tmp) / name
            simulate(from_dict({**SMALL, **settings, "name": name}), run, progress=False)
            thetas = [checkpoint.load(checkpoint.path_for(run / "checkpoints", k))[0].theta for k in range(1, ROUNDS + 1)]
            out[name] = [hashlib.sha256(t.tobytes()).hexdigest() for t in thetas]
    return out


def recorded() -> dict:
    return json.loads(RECORD.read_text())


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="learner_fingerprint.py", description=__doc__.splitlines()[0])
    p.add_argument("--write", action="store_true", help=f"record this machine's fingerprint in {RECORD.name}")
    args = p.parse_args(argv)
    now = fingerprint()
    if args.write:
        RECORD.parent.mkdir(parents=True, exist_ok=True)
        RECORD.write_text(json.dumps({"versions": versions(), "rounds": ROUNDS, "runs": now}, indent=1) + "\n")
        print(f"wrote {RECORD}")
        return 0
    rec = recorded()
    differ = [name for name in CASES if rec["runs"].get(name) != now[name]]
    print(f"recorded under {rec['versions']}\nthis machine   {versions()}")
    print("same bits in every case" if not differ else f"other bits in: {', '.join(differ)}")
    return 1 if differ else 0


if __name__ == "__main__":
    sys.exit(main())
