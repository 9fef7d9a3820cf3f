"""Every fault kind at once, at random (#17): no good sample lost, no bad value
published or recorded unflagged, against the simulator's ground truth.  The
10-minute run is ``python -m harness.fault_soak`` (docs/faults.md)."""

from __future__ import annotations

from pathlib import Path

import pytest

from harness.fault_soak import EPISODE, RATE, run
from sim_hw.config import FAULT_KINDS


def test_the_soak_injects_every_kind():
    assert set(RATE) | set(EPISODE) == set(FAULT_KINDS)


@pytest.mark.slow
@pytest.mark.timeout(240)
def test_every_fault_at_random_loses_nothing_good_and_flags_everything_bad(tmp_path: Path):
    r = run(25.0, seed=7, workdir=tmp_path)
    injected = r["injected"]
    assert set(injected) >= {*FAULT_KINDS, "outage"}, injected
    assert r["samples"] == 25_000 and r["samples_hit"] > 500
    assert r["good_samples_lost"] == 0, r["examples"]["lost"]
    assert r["unflagged_bad_recorded"] == 0, r["examples"]["recorded"]
    assert r["unflagged_bad_live"] == 0, r["examples"]["live"]
    assert r["live_samples"] > 20_000
