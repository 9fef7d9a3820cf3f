"""The fault matrix (docs/faults.md): every fault alone, counted exactly, no good sample lost."""

from __future__ import annotations

from pathlib import Path

import pytest

from benchmarks.fault_matrix import CASES, run_case


@pytest.mark.timeout(120)
@pytest.mark.parametrize("name", list(CASES))
def test_fault_is_counted_exactly_and_no_good_sample_is_lost(name: str, tmp_path: Path):
    r = run_case(name, tmp_path)
    assert r["injected"] > 0, "the fault must actually be injected"
    assert r["counted"] == r["injected"], r
    assert r["lost_good_samples"] == 0, r
    assert r["samples"] == 6000          # every sample index accounted for, none invented
