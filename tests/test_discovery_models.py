"""Discovery's vectorised simulation against the single-trace simulator, and its
caches against a cold computation (the bases, their Gram matrices and the
smoother's noise draws are kept per drive and mask, read-only)."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from pipeline.discovery import data as dd
from pipeline.discovery import models as dm
from pipeline.models import DriveParams, simulate_lti


def _batch(seed: int = 3) -> dd.CycleBatch:
    """Twelve cycles of 300 samples at 500 Hz, the last few of some cycles masked."""
    rng = np.random.default_rng(seed)
    C, L, dt = 12, 300, 0.002
    t = np.arange(L)[None, :] * dt + np.zeros((C, 1))
    mask = np.ones((C, L), bool)
    for i in range(0, C, 3):
        mask[i, L - 5 - i:] = False
    full = 20 + 15 * np.sin(2 * math.pi * 1.3 * np.arange(C * L) * dt) \
        + rng.normal(0, 0.5, C * L)
    index = np.arange(C * L).reshape(C, L)
    return dd.CycleBatch(
        t=t, theta=np.where(mask, rng.normal(0, 1e-3, (C, L)), 0.0),
        phase=np.zeros((C, L)), torque=np.where(mask, full[index], 0.0), index=index,
        mask=mask, cadence=np.full(C, 78.0), omega=np.full(C, 78 * math.pi / 30),
        k=np.arange(C), fold=np.arange(C) % 2, dt=dt, full_torque=full, source="test",
        sigma_torque=0.5, noise_gain=dd.wiener_gain(full, 0.5, dt))


def _clear() -> None:
    dm._ic_bases_lti.cache_clear()
    dm._GRAMS.clear()
    dm._UNFILTERED.clear()
    dd._DRAWS.clear()


def test_the_batched_recurrence_is_the_single_trace_simulator_on_every_cycle():
    p = DriveParams.from_total(5.2, 0.06, K_Eff=4200.0, C_Eff=1.4)
    b = _batch()
    resist = np.linspace(18.0, 22.0, b.n)
    got = dm._forced_lti(p, b.dt, b.torque, resist)
    for i in range(b.n):
        want = simulate_lti(b.torque[i], b.dt, p, resist=np.full(b.t.shape[1], resist[i]))
        np.testing.assert_allclose(got[i], want[:, 0], rtol=1e-9, atol=1e-12)


def test_cached_bases_grams_and_draws_give_a_cold_computations_values():
    b = _batch()
    spec = dm.Spec({"I_Eff": 5.2, "I_Crk": 0.06, "T_Eff": 20.0, "K_Eff": math.inf,
                    "C_Eff": 0.0}, ("drivetrain_compliance", "sensor_lowpass"),
                   {"K_Eff": 4200.0, "zeta": 0.05, "cutoff_hz": 18.0, "T0": 20.0})
    _clear()
    cold = [dm.mismatch(spec, b), dm.noise_response(spec, b, seed=1, angle=False)]
    warm = [dm.mismatch(spec, b), dm.noise_response(spec, b, seed=1, angle=False)]
    assert len(dm._GRAMS) == 1 and len(dd._DRAWS) == 1      # the second pass hit them
    for c, w in zip(cold, warm, strict=True):
        assert np.array_equal(c, w)
    # Another mask, the same bases: its own Gram matrices, as a cold run makes them.
    other = dataclasses.replace(b, mask=b.mask & (np.arange(b.t.shape[1]) < 250))
    warm_other = dm.mismatch(spec, other)
    _clear()
    assert np.array_equal(warm_other, dm.mismatch(spec, other))
    # What is kept cannot be written through.
    p = DriveParams.from_total(5.2, 0.06, K_Eff=4200.0, C_Eff=1.4)
    with pytest.raises(ValueError, match="read-only"):
        dm._ic_bases_lti(p, b.dt, 300)[0, 0] = 1.0
    assert b.noise_gain is not None
    with pytest.raises(ValueError, match="read-only"):
        dd.filtered_white(b.noise_gain, 0.5, len(b.full_torque), 1)[0] = 1.0


def test_a_small_cache_keeps_its_newest_entries():
    cache: dict[int, int] = {}
    for i in range(10):
        dd.keep(cache, i, i * i, 4)
    assert cache == {6: 36, 7: 49, 8: 64, 9: 81}
