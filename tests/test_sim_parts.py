"""The virtual rig's parts, each on its own: plant, actuators, sensors, frames."""

from __future__ import annotations

import math

import numpy as np
import pytest

from daq import codec as C
from sim_hw.actuators import BandBrake, Servo, pot_voltage_for
from sim_hw.config import BrakeConfig, DriveConfig, Segment, SensorConfig, ServoConfig
from sim_hw.frames import FrameEncoder
from sim_hw.plant import DT, Drive
from sim_hw.sensors import Sensors


def _ride(drive: Drive, torque: float, resist: float, n: int) -> None:
    for _ in range(n):
        drive.advance(torque, resist, lambda th: torque, lambda w, th: resist)


def test_a_rigid_drive_accelerates_as_eq_1_says():
    """I_Eff·θ̈ = T_c − T_Eff: a 10 N·m surplus on 100 kg·m² for 1 s adds 0.1 rad/s."""
    drive = Drive(DriveConfig(I_Eff=100.0, K_Eff=None, C_Eff=0.0), w0=6.0, resist0=20.0)
    _ride(drive, 30.0, 20.0, 1000)
    assert drive.load_speed == pytest.approx(6.1, abs=1e-9)
    assert drive.x[0] == pytest.approx(6.0 + 0.05, abs=1e-9)     # ω0·t + ½·α·t²


def test_a_compliant_drive_starts_preloaded_and_stays_in_steady_state():
    drive = Drive(DriveConfig(I_Eff=101.6, K_Eff=3000.0, C_Eff=2.0), w0=2 * math.pi,
                  resist0=20.7)
    assert drive.x[0] - drive.x[1] == pytest.approx(20.7 / 3000.0)
    _ride(drive, 20.7, 20.7, 2000)
    assert drive.x[2] == pytest.approx(2 * math.pi, abs=1e-9)
    assert drive.x[3] == pytest.approx(2 * math.pi, abs=1e-9)
    assert drive.x[0] - drive.x[1] == pytest.approx(20.7 / 3000.0, rel=1e-6)


def test_a_held_crank_settles_at_torque_over_stiffness():
    drive = Drive(DriveConfig(I_Eff=101.6, K_Eff=3000.0, C_Eff=2.0), w0=0.0, resist0=0.0)
    drive.hold(30.0, theta_rad=math.pi / 2)
    for _ in range(3000):
        drive.advance_held()
    assert drive.x[0] - math.pi / 2 == pytest.approx(30.0 / 3000.0, rel=1e-3)
    drive.release()
    assert drive.held is None


def test_the_brake_actuator_heads_for_its_target_at_its_slew_limit():
    cfg = BrakeConfig(T_Eff=20.0)
    brake = BandBrake(cfg, [Segment(rpm=60, duration_s=60)])
    assert brake.T_band == 20.0
    brake.command(100.0, 1)
    start = brake.actuator_pos
    assert start is not None
    brake.step(0.0)                 # the first step is slew-limited: 150 %/s × 1 ms
    assert brake.actuator_pos == pytest.approx(start + cfg.actuator_rate_pct_per_s * DT)
    for k in range(5000):
        brake.step(k * DT)
    assert brake.T_band == pytest.approx(cfg.actuator_max_Nm, rel=1e-3)
    brake.command(0.0, 0)           # mode 0: released
    for k in range(5000):
        brake.step(k * DT)
    assert brake.T_band == pytest.approx(0.0, abs=1e-3)


def test_a_plan_segment_sets_the_brake_until_an_operator_does():
    brake = BandBrake(BrakeConfig(T_Eff=20.0), [Segment(rpm=60, duration_s=1, T_Eff=10.0),
                                                 Segment(rpm=60, duration_s=1, T_Eff=30.0)])
    assert brake.T_band == 10.0
    brake.step(1.5)
    assert brake.T_band == 30.0
    brake.set_level(2)
    brake.step(0.2)
    assert brake.T_band == 2 * BrakeConfig().level_Nm


@pytest.mark.parametrize("curve", [(1.5, 8.0, 0.4), (0.5, 6.0, 0.0)])
def test_the_pot_voltage_inverts_the_true_curve(curve):
    for T in (5.0, 20.7, 28.7):
        V = pot_voltage_for(T, curve)
        assert curve[0] + curve[1] * V + curve[2] * V * V == pytest.approx(T)


def test_the_servo_loop_drives_its_speed_error_to_zero():
    servo = Servo(ServoConfig(enabled=True))
    assert servo.command(6.0, 1) is True
    assert servo.command(6.0, 1) is False         # already on
    w = 5.0
    for _ in range(3000):                          # a 1 kg·m² load that the motor turns
        servo.step(w)
        w += DT * servo.T_motor / 1.0
    assert w == pytest.approx(6.0, abs=1e-3)
    servo.command(0.0, 0)
    assert servo.T_motor == 0.0 and servo.setpoint is None


def test_the_encoder_quantises_to_its_counts_and_reads_its_offset_at_tdc():
    rng = np.random.default_rng(1)
    sens = Sensors(SensorConfig(encoder_counts=2048, tdc_offset_deg=10.0, force_noise_N=0.0),
                   rng, 1638.35, 0.17)
    theta = np.array([0.0, math.radians(0.1), math.radians(100.0)])
    forces = np.zeros((3, 6))
    r = sens.read(np.arange(3) * DT, theta, forces)
    step = 360.0 / 2048
    assert r.crank_deg[0] == pytest.approx(math.floor(10.0 / step) * step)
    assert r.crank_deg[2] == pytest.approx(math.floor(110.0 / step) * step)


def test_the_dynamometers_report_the_gain_and_clip_at_full_scale():
    rng = np.random.default_rng(1)
    ref = Sensors(SensorConfig(force_noise_N=0.0), rng, 1638.35, 0.17)
    gain = Sensors(SensorConfig(force_noise_N=0.0, torque_gain=1.08), rng, 1638.35, 0.17)
    # 30 N·m on the right crank, perpendicular to it, the pedal level with the arm.
    forces = np.array([[30.0, 0.0, 0.0, 0.0, 0.0, math.pi]] * 4)
    t, theta = np.arange(4) * DT, np.zeros(4)
    a, b = ref.read(t, theta, forces), gain.read(t, theta, forces)
    assert np.abs(a.forces).max() == pytest.approx(30.0 / 0.17)
    np.testing.assert_allclose(b.forces, 1.08 * a.forces)
    assert not a.saturated_r.any()
    big = ref.read(t, theta, forces * 10)          # 1765 N: past the 1638 N full scale
    assert big.saturated_r.all() and not big.saturated_l.any()


def test_a_torque_delay_lags_the_force_channels_by_whole_samples():
    n = 20
    forces = np.zeros((n, 6))
    forces[:, 0] = np.arange(n, dtype=float)
    forces[:, 3] = 2.0 * np.arange(n, dtype=float)
    forces[:, 5] = math.pi
    t = np.arange(n) * DT
    clean = Sensors(SensorConfig(force_noise_N=0.0), np.random.default_rng(1), 1638.35, 0.17)
    late = Sensors(SensorConfig(force_noise_N=0.0, torque_delay_s=0.003),
                   np.random.default_rng(1), 1638.35, 0.17)
    a, b = clean.read(t, np.zeros(n), forces), late.read(t, np.zeros(n), forces)
    np.testing.assert_allclose(b.forces[3:], a.forces[:-3], atol=1e-9)


def test_frames_round_trip_through_the_daemons_codec():
    codec = C.load_codec()
    enc = FrameEncoder(codec, pot_rate_hz=100.0)
    rng = np.random.default_rng(1)
    sens = Sensors(SensorConfig(force_noise_N=0.0), rng, 1638.35, 0.17)
    n, k0 = 30, 95
    theta = np.linspace(0, 1, n)
    forces = np.column_stack([np.full(n, 20.0), np.zeros(n), np.full(n, 0.3), np.full(n, 5.0),
                              np.zeros(n), np.full(n, 0.3 + math.pi)])
    r = sens.read(np.arange(n) * DT, theta, forces)
    pots = enc.pot_samples(k0, n)
    assert pots == [100, 110, 120]
    frames = enc.frames(k0, np.arange(n) * DT, r, [1.0, 2.0, 3.0])
    got = {fid: [codec.decode(fid, bytes(m.data)) for m in frames if m.arbitration_id == fid]
           for fid in (C.ENCODER, C.PEDAL_R, C.BRAKE_POT)}
    assert [v["Seq"] for v in got[C.ENCODER]] == list(range(k0, k0 + n))
    assert [v["PotVoltage"] for v in got[C.BRAKE_POT]] == pytest.approx([1.0, 2.0, 3.0],
                                                                         abs=1e-3)
    np.testing.assert_allclose([v["ForceNormal"] for v in got[C.PEDAL_R]], r.forces[:, 0],
                               atol=0.05)
    np.testing.assert_allclose([v["CrankAngle"] for v in got[C.ENCODER]], r.crank_deg,
                               atol=0.01)
    beats = [m for m in frames if m.arbitration_id in C.HEARTBEATS]
    assert len(beats) == 1                         # sample 100, the one multiple of 25
