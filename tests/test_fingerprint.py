"""The learner gives the bits recorded in tests/data/learner_fingerprint.json.

Committed horizon runs resume from their points on later machines; a code change that alters
the numbers, or a machine that computes them otherwise, would make a continued run another
trajectory without a word. A deliberate numeric change rewrites the record
(`python scripts/learner_fingerprint.py --write`) and says so in its commit.
"""
from __future__ import annotations

import sys
from pathlib import Path

import pytest

from fednpg.config import versions
from fednpg.runs import NUMERIC_DEPENDENCIES

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "scripts"))
import learner_fingerprint as lf  # noqa: E402


def test_the_learner_gives_the_recorded_bits():
    rec = lf.recorded()
    now = versions()
    other = [f"{k} {rec['versions'].get(k)} -> {now.get(k)}" for k in NUMERIC_DEPENDENCIES
             if rec["versions"].get(k) != now.get(k)]
    if other:  # another machine or package: not a code fault; learner_fingerprint.py tells whether the bits agree
        pytest.skip(f"fingerprint recorded under other versions ({', '.join(other)})")
    assert set(rec["runs"]) == set(lf.CASES) and rec["rounds"] == lf.ROUNDS
    now_runs = lf.fingerprint()
    assert {k: v for k, v in now_runs.items() if v != rec["runs"][k]} == {}
