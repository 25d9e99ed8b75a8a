"""The learner gives the bits recorded for this machine in tests/data/learner_fingerprint.json.

Committed horizon runs resume from their points on later machines; a code change that alters
the numbers would make a continued run another trajectory without a word. A deliberate
numeric change rewrites the record (`python scripts/learner_fingerprint.py --write`) and says
so in its commit. A machine without a record (another CPU, other kernels or versions) skips:
that is no code fault, and the script says whether its bits agree with another's record.
"""
from __future__ import annotations

import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "scripts"))
import learner_fingerprint as lf  # noqa: E402


def test_the_learner_gives_the_bits_recorded_for_this_machine():
    own = lf.own_record(lf.recorded())
    if own is None:
        pytest.skip(f"no fingerprint recorded for this machine ({lf.machine(lf.versions())})")
    assert set(own["runs"]) == set(lf.CASES) and own["rounds"] == lf.ROUNDS
    now = lf.fingerprint()
    assert {k: v for k, v in now.items() if v != own["runs"][k]} == {}
