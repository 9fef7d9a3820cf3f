"""The simulator's untidiness options and the paper-lab profile."""

from __future__ import annotations

import math

import numpy as np
import pytest
import yaml
from scipy.signal import welch

from rig.virtual import PAPER_LAB, load_sim_config
from sim_hw.config import SimConfig
from sim_hw.rig import DT, VirtualRig


def test_red_force_noise_is_stationary_red_and_continuous_across_blocks():
    rig = VirtualRig(SimConfig(realtime=False), keep_truth=False)
    sd, fc = 2.0, 2.0
    x = np.vstack([rig.sensors.red_noise(100, sd, fc) for _ in range(1200)])[:, 0]   # 120 s
    assert abs(np.std(x) / sd - 1) < 0.15
    a = math.exp(-2 * math.pi * fc * DT)
    lag1 = np.corrcoef(x[:-1], x[1:])[0, 1]
    assert abs(lag1 - a) < 0.005
    # The step across each 100-sample block boundary is no larger than within a block.
    steps = np.abs(np.diff(x))
    assert steps[99::100].mean() < 1.3 * steps.mean()
    f, p = welch(x, fs=1 / DT, nperseg=8192)
    low, high = p[(f > 0.1) & (f < 0.5)].mean(), p[(f > 40) & (f < 80)].mean()
    # First order: flat below the corner, −20 dB/decade above (≈ (60/2)² = 900).
    assert 300 < low / high < 3000


def test_the_paper_lab_profile_is_a_valid_simulator_config():
    sim = load_sim_config(str(PAPER_LAB))
    assert sim.rider.shape_variability > SimConfig().rider.shape_variability
    assert sim.sensors.encoder_counts == 2048
    assert sim.drive.I_Eff == SimConfig().drive.I_Eff      # the drive is the preset's


def _revolution_cadences(reflex: float | None) -> np.ndarray:
    """Each revolution's cadence, rpm, of the paper-lab rider on the Monark at 20 rpm."""
    over = {"preset": "monark", "seed": 11, "brake": {"T_Eff": 20.7},
            "rider": {"plan": [{"rpm": 20, "duration_s": 3600}], "speed_reflex_time_s": reflex}}
    prof = yaml.safe_load(PAPER_LAB.read_text(encoding="utf-8"))
    data = {**over, "sensors": prof["sensors"], "rider": {**prof["rider"], **over["rider"]}}
    rig = VirtualRig(load_sim_config(None, data), keep_truth=True)
    rig.step_block(40_000)
    tr = rig.truth.arrays()
    tdc = tr["t"][np.flatnonzero(np.diff(np.floor(tr["theta1"] / (2 * math.pi))) > 0)]
    return 60.0 / np.diff(tdc)[1:]


@pytest.mark.slow
def test_the_paper_lab_rider_holds_20_rpm_on_the_monark():
    """On the light flywheel a rider pushing by angle alone swings from one revolution
    to the next; with the reflex of the paper-lab profile they hold the plateau."""
    held = _revolution_cadences(0.3)
    assert len(held) >= 10
    assert np.all(np.abs(held / 20.0 - 1) < 0.10), held
    loose = _revolution_cadences(None)
    assert np.ptp(loose) > 2.5 * np.ptp(held), (loose, held)
