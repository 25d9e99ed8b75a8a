"""The learner's bits on a few short runs, to tell whether this machine and code reproduce the
ones that recorded them.

    python scripts/learner_fingerprint.py            # compare with tests/data/learner_fingerprint.json
    python scripts/learner_fingerprint.py --write    # record this machine's (a new machine, or a numeric change)

Why: the horizon runs go on across sessions, each on a new machine, from committed resume
points, and a continued run equals its uninterrupted twin only if machine and code give the
same bits. Once, reruns on a new machine were other trajectories than the runs they replaced,
and nothing recorded could tell code from machine. The fingerprint is the sha256 of theta
after each of three rounds of small runs (every algorithm, both step rules, selection, a task
whose episodes end early), recorded per machine (CPU, its kernels and the numeric versions).
tests/test_fingerprint.py holds the code to the record of the machine it runs on, if there is
one; the script also says whether a new machine agrees with another's record. A change that alters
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
from fednpg.runs import NUMERIC_DEPENDENCIES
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


def machine(vers: dict[str, str]) -> dict[str, str | None]:
    """What a record is kept per: the CPU and the numeric packages."""
    return {k: vers.get(k) for k in NUMERIC_DEPENDENCIES}


def recorded() -> list[dict]:
    """Every machine's record: one per CPU and numeric versions."""
    try:
        return json.loads(RECORD.read_text())["records"]
    except (OSError, ValueError, KeyError) as err:
        raise SystemExit(f"learner_fingerprint.py: cannot read {RECORD}: {err}") from None


def own_record(records: list[dict]) -> dict | None:
    """This machine's record, if it has one."""
    here = machine(versions())
    return next((r for r in records if machine(r["versions"]) == here), None)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="learner_fingerprint.py", description=__doc__.splitlines()[0])
    p.add_argument("--write", action="store_true", help=f"record this machine's fingerprint in {RECORD.name}")
    args = p.parse_args(argv)
    records = recorded() if RECORD.is_file() or not args.write else []
    now = {"versions": versions(), "rounds": ROUNDS, "runs": fingerprint()}
    if args.write:
        records = [r for r in records if machine(r["versions"]) != machine(now["versions"])] + [now]
        RECORD.parent.mkdir(parents=True, exist_ok=True)
        RECORD.write_text(json.dumps({"records": records}, indent=1) + "\n")
        print(f"wrote this machine's record into {RECORD} ({len(records)} machine(s))")
        return 0
    own = own_record(records)
    if own is not None:
        differ = [n for n in CASES if own["runs"].get(n) != now["runs"][n]]
        print("same bits as this machine's record" if not differ else
              f"the code gives other bits than this machine's record in: {', '.join(differ)} (a numeric change: "
              f"rerecord with --write, on purpose)")
        return 1 if differ else 0
    same = [r for r in records if r["runs"] == now["runs"]]
    print(f"no record for this machine ({machine(now['versions'])}); its bits "
          + ("agree with the record of " + "; ".join(str(machine(r["versions"])) for r in same) if same else
             "agree with no record: committed runs resumed here continue as other trajectories"))
    return 0


if __name__ == "__main__":
    sys.exit(main())
