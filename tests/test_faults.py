"""The fault matrix (docs/faults.md): every fault alone, counted exactly, no good
sample lost, and the row printed in the docs is the row this run produces."""

from __future__ import annotations

from pathlib import Path

import pytest

from harness.fault_matrix import CASES, run_case, table
from sim_hw.config import FAULT_KINDS

DOC = Path(__file__).resolve().parents[1] / "docs" / "faults.md"


def _doc_rows() -> dict[str, str]:
    text = DOC.read_text()
    part = text[text.index("## The matrix"):]
    part = part[:part.index("\n## ", 3)]
    return {line.split("|")[1].strip(): line for line in part.splitlines()
            if line.startswith("| ") and not line.startswith("| fault ")}


def test_every_fault_kind_is_in_the_matrix_and_the_table():
    kinds = {f.get("kind", "outage") for f, _, _ in CASES.values()}
    assert kinds == {*FAULT_KINDS, "outage"}
    assert set(_doc_rows()) == set(CASES)
    text = DOC.read_text()
    for kind in FAULT_KINDS:
        assert f"`{kind}`" in text, kind


# Six kinds in the fast tier (loss, a burst, a bad checksum, a stuck channel, an encoder
# glitch, an outage), every kind in the slow one; tests/test_paths_agree.py runs each
# kind's validation in the fast tier too.
FAST = {"random frame loss", "burst loss (25 samples)", "corrupted checksum",
        "stuck force channel", "encoder glitch", "bus outage (2 s)"}


@pytest.mark.timeout(120)
@pytest.mark.parametrize("name", [n if n in FAST else pytest.param(n, marks=pytest.mark.slow)
                                  for n in CASES])
def test_fault_is_counted_exactly_and_no_good_sample_is_lost(name: str, tmp_path: Path):
    r = run_case(name, tmp_path)
    assert r["injected"] > 0, "the fault must actually be injected"
    assert r["counted"] == r["injected"], r
    assert r["lost_good_samples"] == 0, r
    assert r["samples"] == 6000          # every sample index accounted for, none invented
    assert _doc_rows()[name] == table([r])[2], "docs/faults.md disagrees with this run"
