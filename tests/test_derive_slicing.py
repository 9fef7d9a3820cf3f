"""What the daemon records does not depend on how its frames were split into slices:
the same frames in other slices give the same angle to the last bit."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from daq.derive import ANCHOR_SAMPLES, AngleUnwrapper
from pipeline.recording import read_mcap, read_t_eff
from rig import virtual
from rig.virtual import load_sim_config, record_simulation


def _wrapped(n: int = 5000, seed: int = 3) -> np.ndarray:
    """An encoder's readings (deg, 0–360) over several turns, both ways, with gaps
    (one of them longer than an anchor block)."""
    rng = np.random.default_rng(seed)
    theta = np.cumsum(rng.normal(0.02, 0.05, n)) + 0.3 * np.sin(np.arange(n) / 300)
    deg = np.degrees(np.mod(theta, 2 * math.pi))
    deg[rng.random(n) < 0.02] = np.nan
    deg[:7] = np.nan
    deg[1230:1400] = np.nan
    return deg


def _blockwise(w: np.ndarray, offset: float) -> np.ndarray:
    """The unwrapper handed one anchor block per call, as the daemon was before the
    anchor was the unwrapper's own."""
    u = AngleUnwrapper(offset)
    return np.concatenate([u(w[i:i + ANCHOR_SAMPLES])
                           for i in range(0, len(w), ANCHOR_SAMPLES)])


@pytest.mark.parametrize("offset", [0.0, 7.5, 350.0])
def test_the_unwrapped_angle_is_the_same_whatever_the_slices(offset: float):
    w = _wrapped()
    index = np.arange(len(w)) + 0
    ref = _blockwise(w, offset)
    rng = np.random.default_rng(1)
    for n_cuts in (0, 3, 60, 700):
        cuts = np.sort(rng.choice(np.arange(1, len(w)), n_cuts, replace=False))
        u = AngleUnwrapper(offset)
        got = np.concatenate([u(c, i) for c, i in zip(np.split(w, cuts), np.split(index, cuts),
                                                     strict=True)])
        assert np.array_equal(got, ref, equal_nan=True), n_cuts
    ok = np.isfinite(w)
    assert np.array_equal(np.isfinite(ref), ok)
    # It is np.unwrap of the readings, starting in the first turn [0, 2π).
    plain = np.unwrap(np.radians(w[ok]) - math.radians(offset))
    plain -= 2 * math.pi * math.floor(plain[0] / (2 * math.pi))
    assert 0 <= ref[ok][0] < 2 * math.pi
    np.testing.assert_allclose(ref[ok], plain, rtol=0, atol=1e-9)
    assert np.ptp(ref[ok]) > 4 * math.pi          # several turns were counted


def test_a_recording_does_not_depend_on_how_the_daemon_was_handed_its_frames(
        tmp_path: Path, monkeypatch):
    sim = load_sim_config(None, {"seed": 5})
    recs, loads = [], []
    for batch in (50, 1000):
        monkeypatch.setattr(virtual, "DAEMON_BATCH", batch)
        path = record_simulation(sim, tmp_path / str(batch), 6.0)
        recs.append(read_mcap(path))
        loads.append(read_t_eff(path, 6000))
    a, b = recs
    assert len(a.t) == 6000
    for name in ("t", "angle", "torque"):
        assert np.array_equal(getattr(a, name), getattr(b, name), equal_nan=True), name
    assert a.excluded == b.excluded and a.nominal == b.nominal
    assert loads[0] is not None and np.isfinite(loads[0]).sum() > 5000
    assert np.array_equal(loads[0], loads[1], equal_nan=True)
