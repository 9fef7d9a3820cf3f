"""Golden numbers from the paper (../shared/notes/golden-numbers.md) that the
physics layer owns, and the models' mathematical properties."""

from __future__ import annotations

import math

import numpy as np
import pytest

from pipeline import equivalence as eq
from pipeline import transfer as tf
from pipeline.models import DriveParams, simulate_lti, simulate_lti_angle, simulate_ode


@pytest.mark.parametrize("gear,rpm,I,T,W,v", [
    ("52/17", 60, 97.7, 20.7, 130, 6.6),
    ("52/17", 75, 97.7, 28.7, 225, 8.2),
])
def test_eq5_eq6_road_equivalents(gear, rpm, I, T, W, v):
    g = eq.parse_gear(gear)
    assert eq.road_I_eff(g) == pytest.approx(I, abs=0.05)
    assert eq.road_T_eff(g, rpm) == pytest.approx(T, abs=0.05)
    assert eq.road_work_rate(g, rpm) == pytest.approx(W, abs=0.5)
    assert eq.road_speed(g, rpm) == pytest.approx(v, abs=0.05)


def test_eq5_range_and_monark_gear_at_60():
    assert eq.road_I_eff(42 / 28) == pytest.approx(23.5, abs=0.05)
    assert eq.road_I_eff(52 / 13) == pytest.approx(167.1, abs=0.05)
    g = 52 / 14
    assert eq.road_I_eff(g) == pytest.approx(144.09, abs=0.005)
    assert eq.road_T_eff(g, 60) == pytest.approx(33.33, abs=0.005)
    assert eq.road_work_rate(g, 60) == pytest.approx(209.4, abs=0.05)


def test_work_rate_is_torque_times_cadence():
    for g in (1.5, 2.5, 3.06, 4.0):
        for rpm in (40, 60, 90):
            assert eq.road_work_rate(g, rpm) == pytest.approx(
                eq.road_T_eff(g, rpm) * rpm * 2 * math.pi / 60, rel=2e-3)


def test_table2():
    rows = {r["situation"]: r for r in eq.table2()}
    expect = {"Monark ergometer": (5.2, 5.2), "Bicycle on rollers": (2.0, 13.9),
              "Velodyne trainer": (16.0, 113.7), "Road bicycle": (23.5, 167.1)}
    for name, (lo, hi) in expect.items():     # to the paper's printed precision
        assert round(rows[name]["I_Eff_min"], 1) == lo, name
        assert round(rows[name]["I_Eff_max"], 1) == hi, name
    # "68 percent of the inertia of road riding in the same gear", in both gears.
    v, r = rows["Velodyne trainer"], rows["Road bicycle"]
    for k in ("I_Eff_min", "I_Eff_max"):
        assert v[k] / r[k] == pytest.approx(0.68, abs=0.0005)


def test_inverse_example_monark_90rpm_200W():
    T_lab = 200 / (90 * 2 * math.pi / 60)
    assert T_lab == pytest.approx(21.2, abs=0.05)
    g = eq.gear_for_inertia(5.2)
    assert g == pytest.approx(26 / 37, abs=0.002)
    assert eq.nearest_teeth(g) == (26, 37)
    assert eq.road_T_eff(g, 90) == pytest.approx(1.9, abs=0.05)
    # The paper says 14.0 m/s.  With ρ = 1.185 kg/m³ — the density that, with its
    # CdA 0.5 m², R 0.343 m and η 0.95, gives eq. 5's 1.379e-4 — it is 13.91 m/s (13.92 at
    # 26/37 exactly); the
    # printed 14.0 needs ρ ≈ 1.172 (docs/analysis.md).
    assert eq.AIR_DENSITY == 1.185
    assert round(eq.headwind_for_torque(g, 90, 21.2), 2) == 13.91
    assert round(eq.headwind_for_torque(26 / 37, 90, 21.2), 2) == 13.92
    k3 = 0.5 * eq.AIR_DENSITY * eq.CD_A_TOURIST * eq.SPEED_PER_G_RPM ** 2 * eq.WHEEL_RADIUS \
        / eq.DRIVETRAIN_EFFICIENCY
    assert k3 == pytest.approx(eq.T_EFF_G3RPM2, rel=0.001)
    assert eq.WHEEL_RADIUS == pytest.approx(0.343, abs=0.001)


def test_eq4_physical_form_reduces_to_eq5_for_the_nominal_rider():
    # m·R² for rider + bike, wheels and crank chosen so that eq. 4 ≈ eq. 5.
    bike = eq.RoadBicycle(m_B=12.3 - 2 * 1.2 - 0.9 - 0.3, m_C=77.8, m_D=1.2, m_F=0.9, m_G=0.3,
                          I_D=0.08, I_F=0.03456, I_G=0.0, R_D=0.3429)
    for g in (1.5, 3.0588, 4.0):
        assert bike.I_eff(g) == pytest.approx(eq.road_I_eff(g), rel=0.03)
    assert bike.T_eff(2.0, 10.0) == pytest.approx(2.0 * 0.3429 * 10.0)


def test_eq3_ergometer_gearing():
    erg = eq.Ergometer(I_X=0.03, I_Y=0.0, I_Z=0.375, gear=52 / 14, R_Z=0.26)
    assert erg.I_eff() == pytest.approx(0.03 + (52 / 14) ** 2 * 0.375)
    assert erg.T_eff(20.0) == pytest.approx(52 / 14 * 0.26 * 20)


@pytest.mark.parametrize("K,I,rpm", [(3000, 101.6, 25.9), (3000, 5.2, 114.7)])
def test_eq7_transition_frequency(K, I, rpm):
    assert tf.transition_rpm(K, I) == pytest.approx(rpm, abs=0.05)


def test_transfer_function_limits():
    s = 1j * np.linspace(0.5, 60, 50)
    rigid = DriveParams(I_Crk=0.06, I_Ref=101.54)
    stiff = DriveParams(I_Crk=0.06, I_Ref=101.54, K_Eff=1e12, C_Eff=0.0)
    np.testing.assert_allclose(tf.g2(s, stiff), tf.g1(s, 101.6), rtol=1e-6)
    np.testing.assert_allclose(tf.g2(s, rigid), tf.g1(s, 101.6), rtol=1e-12)
    # I_Crk → 0 without damping gives A3
    p = DriveParams(I_Crk=1e-9, I_Ref=101.6, K_Eff=3000.0)
    np.testing.assert_allclose(tf.g2(s, p), tf.g3(s, 3000.0, 101.6), rtol=1e-5)


def test_zero_and_pole_frequencies():
    p = DriveParams(I_Crk=0.06, I_Ref=101.54, K_Eff=3000.0)
    wz = tf.omega_z(3000, 101.54)
    assert abs(tf.g2(1j * wz, p)) < 1e-9          # the transfer-function zero
    wp = tf.omega_p(p)
    assert wp == pytest.approx(math.sqrt(101.6 * 3000 / (0.06 * 101.54)))
    assert abs(tf.g2(1j * wp * (1 + 1e-7), p)) > 1e3  # the resonance
    _gain, phase = tf.bode(p, np.array([10.0, 60.0]))
    assert phase[0] == pytest.approx(-180, abs=1) and phase[1] == pytest.approx(0, abs=1)


@pytest.mark.parametrize("K", [math.inf, 3000.0])
def test_exact_lti_simulation_matches_an_ode_solver(K):
    p = DriveParams(I_Crk=0.06, I_Ref=5.14, K_Eff=K, C_Eff=1.0, T_Eff=20.0)
    dt = 1e-3
    t = np.arange(0, 2.0, dt)
    torque = 20 + 14 * np.cos(4 * math.pi * t) + 3 * np.sin(12 * t)
    x0 = [0.0, 2 * math.pi] if p.rigid else [20 / 3000, 0.0, 2 * math.pi, 2 * math.pi]
    a = simulate_lti(torque, dt, p, np.array(x0))
    b = simulate_ode(t, torque, p, np.array(x0))
    np.testing.assert_allclose(a[:, 0], b[:, 0], atol=2e-7)
    # The filtered form of the same recurrence: the crank angle, to rounding.
    np.testing.assert_allclose(simulate_lti_angle(torque, dt, p, np.array(x0)), a[:, 0], atol=1e-9)


def test_energy_balance_of_the_rigid_model():
    # Work in = kinetic energy change + work against T_Eff (conservation).
    p = DriveParams(I_Crk=0.1, I_Ref=5.1, T_Eff=15.0)
    dt = 1e-4
    t = np.arange(0, 3.0, dt)
    torque = 18 + 10 * np.sin(4 * math.pi * t)
    x = simulate_lti(torque, dt, p, np.array([0.0, 6.0]))
    w_in = np.trapezoid(torque * x[:, 1], dx=dt)
    w_out = p.T_Eff * (x[-1, 0] - x[0, 0])
    dke = 0.5 * p.I_Eff * (x[-1, 1] ** 2 - x[0, 1] ** 2)
    assert w_in == pytest.approx(dke + w_out, rel=1e-5)


def test_crank_torque_is_one_function_for_a_sample_and_for_arrays():
    # The live path calls it on one sample's floats, the slice path on arrays:
    # the same torque either way, and the forces round-trip.
    from pipeline.crank import crank_torque, pedal_forces

    rng = np.random.default_rng(3)
    n = 2000
    fn_r, ft_r, fn_l, ft_l = rng.uniform(-900, 900, (4, n))
    phi_r, phi_l = rng.uniform(-2 * np.pi, 4 * np.pi, (2, n))
    arr = crank_torque(fn_r, ft_r, phi_r, fn_l, ft_l, phi_l, 0.17)
    one = [crank_torque(float(a), float(b), float(c), float(d), float(e), float(f), 0.17)
           for a, b, c, d, e, f in zip(fn_r, ft_r, phi_r, fn_l, ft_l, phi_l, strict=True)]
    assert all(isinstance(x, float) for x in one)
    np.testing.assert_allclose(one, arr, rtol=0, atol=1e-9)
    # A pure tangential push of 100 N on the right arm alone is 17 N·m.
    f_perp, f_rad = np.full(n, 100.0), np.zeros(n)
    fn, ft = pedal_forces(f_perp, f_rad, phi_r)
    np.testing.assert_allclose(crank_torque(fn, ft, phi_r, 0.0, 0.0, 0.0, 0.17), 17.0,
                               atol=1e-9)
