"""The virtual rig: rider → compliant drive (eq. 2) → sensors → CAN frames.

The drive is the paper's compliant model, stepped exactly (first-order-hold
discretisation from :mod:`pipeline.models`) with a predictor-corrector for
the rider's angle-dependent torque.  The resistance (band brake + optional
wind friction and viscous drag) enters as an input evaluated at the load
speed, so the same discretisation serves every configuration.

Sensors model what hardware does to the truth: encoder quantisation and a
TDC zero offset, dynamometer noise, offsets and drift, an optional concealed
delay of the force channels, and a noisy brake potentiometer that follows a
true curve.  The truth itself stays available in :attr:`VirtualRig.truth`.
"""

from __future__ import annotations

import math
import operator
from collections import deque
from dataclasses import dataclass, field
from typing import Any

import can
import numpy as np
from scipy.signal import lfilter

from contract.errors import ConfigError
from daq import codec as C
from daq.codec import Codec
from pipeline import backlash as bl
from pipeline import freewheel as fw
from pipeline.crank import DEFAULT_CRANK_LENGTH, pedal_forces
from pipeline.models import DriveParams, foh_matrices
from sim_hw.config import SimConfig
from sim_hw.rider import Rider, plan_target

DT = 0.001  # s: the rig's 1 kHz sample clock
TWO_PI = 2 * math.pi


def pot_voltage_for(T_band: float, curve: tuple[float, float, float]) -> float:
    """Invert the true curve ``T = a0 + a1 V + a2 V²`` (V ≥ 0)."""
    a0, a1, a2 = curve
    if a2 == 0:
        return max((T_band - a0) / a1, 0.0)
    disc = a1 * a1 + 4 * a2 * (T_band - a0)
    return max((-a1 + math.sqrt(max(disc, 0.0))) / (2 * a2), 0.0)


@dataclass
class Truth:
    """Ground truth per sample, appended block by block."""

    t: list[np.ndarray] = field(default_factory=list)
    theta1: list[np.ndarray] = field(default_factory=list)
    theta2: list[np.ndarray] = field(default_factory=list)
    torque: list[np.ndarray] = field(default_factory=list)
    resist: list[np.ndarray] = field(default_factory=list)

    def arrays(self) -> dict[str, np.ndarray]:
        return {k: (np.concatenate(v) if v else np.zeros(0)) for k, v in vars(self).items()}


class VirtualRig:
    """Simulate the rig and emit the frames the real hardware would."""

    def __init__(self, cfg: SimConfig, codec: Codec | None = None,
                 crank_length: float = DEFAULT_CRANK_LENGTH, keep_truth: bool = True):
        self.cfg = cfg
        self.codec = codec or C.load_codec()
        self.L = crank_length
        self.rng = np.random.default_rng(cfg.seed)
        d = cfg.drive
        self.params = DriveParams.from_total(d.I_Eff, d.I_Crk, K_Eff=d.K, C_Eff=d.C_Eff,
                                             c1=d.viscous_c1)
        phi, g0, g1 = foh_matrices(self.params, DT)
        self.phi, self.g0m1, self.g1 = phi.tolist(), (g0 - g1).tolist(), g1.tolist()
        self.n = len(self.phi)
        self.fw: fw.FreewheelParams | None = None
        if d.freewheel:
            self.fw = fw.FreewheelParams(I_Crk=d.I_Crk, I_Ref=d.I_Eff - d.I_Crk,
                                         threshold_Nm=d.freewheel_threshold_Nm, K_Eff=d.K,
                                         C_Eff=d.C_Eff)
        self.bl: bl.BacklashParams | None = None
        if d.backlash_deg:
            assert d.K_Eff is not None        # the config requires it
            self.bl = bl.BacklashParams(I_Crk=d.I_Crk, I_Ref=d.I_Eff - d.I_Crk, K_Eff=d.K_Eff,
                                        C_Eff=d.C_Eff, backlash_rad=math.radians(d.backlash_deg))
        rpm0, seg_T = plan_target(cfg.rider.plan, 0.0)
        self.T_band = seg_T if seg_T is not None else cfg.brake.T_Eff
        w0 = rpm0 * TWO_PI / 60
        self.T_motor = 0.0
        self.servo_setpoint: float | None = None
        self._servo_int = 0.0
        self.rider = Rider(cfg.rider, I_feel=d.I_Eff, T_guess=self._resist(w0), rng=self.rng)
        # Start in steady state: spring preloaded by the mean resistance.
        if self.n == 2:
            self.x = [0.0, w0]
        else:
            self.x = [self._resist(w0) / d.K, 0.0, w0, w0]
        self.fws: fw.FreewheelState | None = None
        if self.fw is not None:
            self.fws = fw.FreewheelState.steady(np.array(w0), np.array(self._resist(w0)), self.fw)
        self.bls: bl.BacklashState | None = None
        if self.bl is not None:
            self.bls = bl.BacklashState.steady(np.array(w0), np.array(self._resist(w0)), self.bl)
            self.x = [float(self.bls.delta), 0.0, w0, w0]
        self.k = 0
        self._t_int0 = 0.0
        self.keep_truth = keep_truth
        self.truth = Truth()
        # The force channels' history, long enough for the largest lag and for an hour
        # of clock drift.
        self._delay: deque[np.ndarray] = deque(
            maxlen=64 + math.ceil(cfg.sensors.clock_drift_ppm * 3.6))
        self._lp: np.ndarray | None = None      # the force channels' low-pass state
        self._red: np.ndarray | None = None     # their red noise's state
        self.brake_override: float | None = None
        self._held: list[float] | None = None
        self.actuator_pos: float | None = None     # %, None until the first BRAKE_CMD
        self.actuator_target = 0.0
        self._hold_torque = 0.0
        self._warmup(cfg.rider.warmup_s)

    def _warmup(self, seconds: float) -> None:
        """Pedal unrecorded so that the record starts on the periodic orbit."""
        n = round(seconds / DT)
        self.rider.plan_offset = n * DT
        for i in range(n):
            t = i * DT
            self.rider.update(t, self.x[0])
            f = self.rider.forces(self.x[0])
            self._advance(None, f[0] + f[3], self._resist(self.x[self.n - 1]))
        self._t_int0 = n * DT

    # ------------------------------------------------------------------ physics
    def _resist(self, w2: float, th2: float | None = None) -> float:
        """The load's resistance at load-side speed ``w2`` (and angle ``th2``, for a
        load periodic in the load's rotation), N·m at the crank."""
        d = self.cfg.drive
        r = self.T_band + d.wind_c2 * w2 * w2 - self.T_motor
        ld = self.cfg.load
        if ld.periodic_Nm and th2 is not None:
            r += ld.periodic_Nm * math.sin(ld.periodic_order * th2
                                           + math.radians(ld.periodic_phase_deg))
        return r

    def command_servo(self, speed: float, mode: int) -> None:
        """A SERVO_CMD frame: track ``speed`` (rad/s at the crank), or torque off."""
        if not self.cfg.servo.enabled:
            return
        if mode and self.servo_setpoint is None and self.cfg.servo.rider_feels_I_Eff:
            # Once the servo is on, the rider's cadence control is used to what it feels.
            self.rider.I_feel = self.cfg.servo.rider_feels_I_Eff
        self.servo_setpoint = speed if mode else None
        if not mode:
            self.T_motor = 0.0
            self._servo_int = 0.0

    def _servo_step(self) -> None:
        """The servo drive's PI speed loop and current-loop lag, once per sample."""
        sv = self.cfg.servo
        if self.servo_setpoint is None:
            return
        err = self.servo_setpoint - self.x[self.n - 1]
        lim = sv.torque_limit_Nm
        trial = self._servo_int + sv.ki_Nm_per_rad * err * DT
        T_cmd = sv.kp_Nms_per_rad * err + trial
        if abs(T_cmd) < lim:            # anti-windup: no integration into the limit
            self._servo_int = trial
        T_cmd = min(max(T_cmd, -lim), lim)
        self.T_motor += (T_cmd - self.T_motor) * min(DT / sv.torque_time_constant_s, 1.0)

    def set_brake(self, T_band: float) -> None:
        """Set the band-brake friction torque at the crank (N·m)."""
        self.brake_override = T_band
        self.T_band = T_band

    def command_brake(self, position_pct: float, mode: int) -> None:
        """A BRAKE_CMD frame: the actuator heads for ``position_pct`` (mode 0: 0 %)."""
        self.actuator_target = min(max(position_pct if mode else 0.0, 0.0), 100.0)
        if self.actuator_pos is None:
            self.actuator_pos = 100.0 * (self.T_band / self.cfg.brake.actuator_max_Nm) ** (
                1 / self.cfg.brake.actuator_exponent) if self.T_band > 0 else 0.0

    def _actuate(self) -> None:
        b = self.cfg.brake
        assert self.actuator_pos is not None
        d = (self.actuator_target - self.actuator_pos) * min(DT / b.actuator_tau_s, 1.0)
        lim = b.actuator_rate_pct_per_s * DT
        self.actuator_pos += min(max(d, -lim), lim)
        self.T_band = b.actuator_max_Nm * (max(self.actuator_pos, 0.0) / 100.0) ** b.actuator_exponent

    def set_brake_level(self, level: float) -> None:
        """What an operator does: turn the band brake to ``level``."""
        self.set_brake(level * self.cfg.brake.level_Nm)

    def set_cadence(self, rpm: float) -> None:
        """Tell the rider to hold ``rpm``."""
        self.rider.target_override = rpm

    def hold(self, torque_Nm: float = 0.0, theta_rad: float | None = None) -> None:
        """Locked rear wheel: the rider is off and an operator holds the crank,
        pushing with ``torque_Nm`` on the right pedal (0: pedals unloaded).
        ``theta_rad`` puts the crank at that true angle first (e.g. 0 = TDC).
        The load side stays where it is; the crank settles against the
        drivetrain's stiffness (a rigid drive does not deflect)."""
        if self.fws is not None or self.bls is not None:
            raise ConfigError("hold: the locked-wheel mode needs a drive without freewheel "
                              "or backlash")
        if self._held is None:
            th = self.x[0] if theta_rad is None else theta_rad
            lock = self.x[1] if self.n == 4 else th
            if theta_rad is not None:
                lock = theta_rad      # placed there with the drivetrain unloaded
            self._held = [th, 0.0, lock]
        self._hold_torque = torque_Nm

    def release(self) -> None:
        """Back to riding (at the rider's plan)."""
        self._held = None

    def _advance_held(self) -> None:
        th, w, lock = self._held  # type: ignore[misc]
        d = self.cfg.drive
        if d.K_Eff is None:      # rigid: the crank cannot move
            self._held = [th, 0.0, lock]
            return
        for _ in range(4):       # semi-implicit Euler, 0.25 ms steps
            w += DT / 4 * (self._hold_torque - d.K_Eff * (th - lock) - d.C_Eff * w) / d.I_Crk
            th += DT / 4 * w
        self._held = [th, w, lock]
        self.x = [th, lock, w, 0.0] if self.n == 4 else [th, 0.0]

    # ------------------------------------------------------------------ blocks
    def step_block(self, n: int, t_wall0: float | None = None) -> list[can.Message]:
        """Advance ``n`` samples; return their frames in transmission order.

        Frame timestamps are ``t_wall0 + k·dt`` when given, else simulated time.
        """
        k0 = self.k
        # Per step in Python lists (a numpy element store costs more than the
        # arithmetic here); the arrays are built once per block.
        th1_l: list[float] = []
        th2_l: list[float] = []
        tq_l: list[float] = []
        rs_l: list[float] = []
        forces_l: list[tuple[float, ...]] = []
        rider, four = self.rider, self.n == 4
        for i in range(n):
            t = (k0 + i) * DT
            x = self.x
            th1_l.append(x[0])
            th2_l.append(x[1] if four else x[0])
            if self._held is not None:
                th = x[0]
                forces_l.append((self._hold_torque, 0.0, math.pi / 2 - th, 0.0, 0.0,
                                 math.pi / 2 - th - math.pi))
                tq_l.append(self._hold_torque)
                rs_l.append(0.0)
                self._advance_held()
                continue
            rider.update(t + self._t_int0, x[0])
            f = rider.forces(x[0])
            forces_l.append(f)
            self._servo_step()
            u = f[0] + f[3]
            r = self._resist(x[self.n - 1], x[1] if four else x[0])
            tq_l.append(u)
            rs_l.append(r)
            self._advance(t, u, r)
        th1 = np.array(th1_l, dtype=float)
        th2 = np.array(th2_l, dtype=float)
        tq = np.array(tq_l, dtype=float)
        rs = np.array(rs_l, dtype=float)
        forces = np.array(forces_l, dtype=float).reshape(n, 6)
        self.k += n
        ts = (k0 + np.arange(n)) * DT
        if self.keep_truth:
            tr = self.truth
            tr.t.append(ts)
            tr.theta1.append(th1)
            tr.theta2.append(th2)
            tr.torque.append(tq)
            tr.resist.append(rs)
        return self._frames(k0, ts, th1, forces, t_wall0)

    def _advance(self, t: float | None, u0: float, r0: float) -> None:
        if self.actuator_pos is not None:
            self._actuate()
        elif self.brake_override is None and t is not None:
            _, seg_T = plan_target(self.cfg.rider.plan, t + DT)
            if seg_T is not None:
                self.T_band = seg_T
        if self.fws is not None:
            assert self.fw is not None
            self._advance_nonlinear(fw.step, self.fws, self.fw, u0, r0, 8)
            return
        if self.bls is not None:
            assert self.bl is not None
            self._advance_nonlinear(bl.step, self.bls, self.bl, u0, r0,
                                    max(8, self.bl.substeps(DT)))
            return
        x, n = self.x, self.n
        phi, g0m1, g1 = self.phi, self.g0m1, self.g1
        base = [sum(map(operator.mul, phi[i], x)) + g0m1[i][0] * u0 + g0m1[i][1] * r0
                for i in range(n)]
        xp = [base[i] + g1[i][0] * u0 + g1[i][1] * r0 for i in range(n)]
        u1 = self.rider.total_torque(xp[0])
        r1 = self._resist(xp[n - 1], xp[1] if n == 4 else xp[0])
        self.x = [base[i] + g1[i][0] * u1 + g1[i][1] * r1 for i in range(n)]

    def _advance_nonlinear(self, step: Any, s: Any, params: Any, u0: float, r0: float,
                           substeps: int) -> None:
        """A nonlinear drive (the one-way clutch, free play in the chain) steps its own
        array-shaped state (pipeline.freewheel.step, pipeline.backlash.step), sub-stepped;
        the linear state vector is kept in step for truth and the rider.  The state's
        crank angle is reset after each step, so the step's own is its increment."""
        step(s, np.array(u0), np.array(r0), params, DT, substeps=substeps)
        th = self.x[0] + float(s.th1)
        s.th1 = np.array(0.0)
        if self.n == 2:
            self.x = [th, float(s.w2)]
        else:
            self.x = [th, th - float(s.delta), float(s.w1), float(s.w2)]

    def _frames(self, k0: int, t: np.ndarray, th1: np.ndarray, forces: np.ndarray,
                t_wall0: float | None) -> list[can.Message]:
        cfg, L, rng = self.cfg, self.L, self.rng
        s = cfg.sensors
        n = len(t)
        seq = (k0 + np.arange(n)) & 0xFFFF
        # Encoder: it reads tdc_offset_deg at true TDC; quantised to its counts.
        meas = th1 + math.radians(s.tdc_offset_deg)
        if s.encoder_eccentricity_deg:
            meas = meas + math.radians(s.encoder_eccentricity_deg) * np.sin(
                th1 - math.radians(s.encoder_eccentricity_phase_deg))
        counts = np.floor(meas / TWO_PI * s.encoder_counts).astype(np.int64) % s.encoder_counts
        crank_deg = counts * (360.0 / s.encoder_counts)
        # A lagging torque channel: the whole dynamometer path (forces and the
        # pedal angles they are resolved with) lags the crank angle.
        forces = self._delayed(forces, t)
        if s.torque_lowpass_hz:
            # A concealed first-order filter on the torque sensor: on the crank-frame
            # force components (the pedal angles they are resolved with are not
            # filtered), so the crank torque the daemon computes is the true one filtered.
            forces = forces.copy()
            cols = [0, 1, 3, 4]
            forces[:, cols] = self._lowpass(forces[:, cols], s.torque_lowpass_hz)
        phi_r = np.degrees(np.mod(forces[:, 2], TWO_PI))
        phi_l = np.degrees(np.mod(forces[:, 5], TWO_PI))
        enc = self.codec.encode_batch("ENCODER", {"Seq": seq, "CrankAngle": crank_deg,
                                                  "PedalAngleR": phi_r, "PedalAngleL": phi_l})
        # Dynamometers: what the foot applies to the pedal surface.
        fn_r, ft_r = pedal_forces(forces[:, 0] / L, forces[:, 1] / L, forces[:, 2])
        fn_l, ft_l = pedal_forces(forces[:, 3] / L, forces[:, 4] / L, forces[:, 5])
        ch = np.column_stack([fn_r, ft_r, fn_l, ft_l])
        if s.force_crosstalk:            # a concealed normal-to-tangential crosstalk
            ch[:, 1] += s.force_crosstalk * ch[:, 0]
            ch[:, 3] += s.force_crosstalk * ch[:, 2]
        if s.torque_gain != 1.0:         # a concealed gain error of both dynamometers
            ch = ch * s.torque_gain

        ch = ch + np.asarray(s.force_offset_N) + np.outer(t, s.force_drift_N_per_s)
        if s.force_noise_N > 0:
            ch = ch + rng.normal(0.0, s.force_noise_N, ch.shape)
        if s.force_noise_colored_N > 0:
            ch = ch + self._red_noise(n, s.force_noise_colored_N, s.force_noise_corner_hz)
        # A dynamometer beyond its range clips and says so (Status bit 0).
        full = self.codec.by_name["PEDAL_R"].signal("ForceNormal").maximum or 1638.35
        sat_r = ((np.abs(ch[:, 0]) > full) | (np.abs(ch[:, 1]) > full)).astype(float)
        sat_l = ((np.abs(ch[:, 2]) > full) | (np.abs(ch[:, 3]) > full)).astype(float)
        pr = self.codec.encode_batch("PEDAL_R", {"Seq": seq, "ForceNormal": ch[:, 0],
                                                 "ForceTangential": ch[:, 1], "Status": sat_r})
        pl = self.codec.encode_batch("PEDAL_L", {"Seq": seq, "ForceNormal": ch[:, 2],
                                                 "ForceTangential": ch[:, 3], "Status": sat_l})
        base_t = t if t_wall0 is None else t_wall0 + (t - t[0])
        out: list[can.Message] = []
        pot_every = max(1, round(1000 / cfg.brake.pot_rate_hz))
        for i in range(n):
            ts = float(base_t[i])
            out.append(can.Message(timestamp=ts, arbitration_id=C.ENCODER, data=enc[i],
                                   is_extended_id=False))
            out.append(can.Message(timestamp=ts, arbitration_id=C.PEDAL_R, data=pr[i],
                                   is_extended_id=False))
            out.append(can.Message(timestamp=ts, arbitration_id=C.PEDAL_L, data=pl[i],
                                   is_extended_id=False))
            k = k0 + i
            if k % pot_every == 0:
                v = pot_voltage_for(self.T_band, cfg.brake.pot_curve)
                v += rng.normal(0.0, cfg.brake.pot_noise_V) if cfg.brake.pot_noise_V else 0.0
                data = self.codec.encode("BRAKE_POT", {"Seq": k & 0xFFFF,
                                                       "PotVoltage": min(max(v, 0.0), 6.5)})
                out.append(can.Message(timestamp=ts, arbitration_id=C.BRAKE_POT, data=data,
                                       is_extended_id=False))
            if k % 25 == 0:  # four nodes, each at 10 Hz, staggered
                node = list(C.HEARTBEATS)[(k // 25) % 4]
                name = self.codec.layout(node).name
                data = self.codec.encode(name, {"Seq": (k // 100) & 0xFF, "State": 1})
                out.append(can.Message(timestamp=ts, arbitration_id=node, data=data,
                                       is_extended_id=False))
        return out

    def _red_noise(self, n: int, sd: float, fc: float) -> np.ndarray:
        """First-order (red) noise of stationary ``sd`` on the four force channels:
        x[k] = a·x[k−1] + sd·√(1−a²)·w[k], a = exp(−2π·fc·dt), its state kept between
        blocks.  Strain-gauge amplifiers drift slowly and are white above their corner."""
        a = math.exp(-2 * math.pi * fc * DT)
        w = self.rng.normal(0.0, sd * math.sqrt(1 - a * a), (n, 4))
        if self._red is None:
            self._red = self.rng.normal(0.0, sd, 4)
        y, _ = lfilter([1.0], [1.0, -a], w, axis=0, zi=(a * self._red)[None, :])
        self._red = y[-1].copy()
        return np.asarray(y)

    def _lowpass(self, ch: np.ndarray, fc: float) -> np.ndarray:
        """y[k] = y[k−1] + a·(x[k] − y[k−1]), a = 1 − exp(−2π·fc·dt): the exact
        discretisation of a first-order low-pass, its state kept between blocks."""
        a = 1.0 - math.exp(-2 * math.pi * fc * DT)
        y = np.empty_like(ch)
        prev = ch[0].copy() if self._lp is None else self._lp
        for k in range(len(ch)):
            prev = prev + a * (ch[k] - prev)
            y[k] = prev
        self._lp = prev
        return y

    def _delayed(self, ch: np.ndarray, t: np.ndarray) -> np.ndarray:
        """The force channels ``torque_delay_s`` late, and later by ``clock_drift_ppm``
        per second of recording (samples, fractional: linear interpolation)."""
        s = self.cfg.sensors
        d = (s.torque_delay_s + 1e-6 * s.clock_drift_ppm * t) / DT
        if not d.any():
            return ch
        hist = np.array(self._delay) if self._delay else np.repeat(ch[:1], 0, axis=0)
        full = np.vstack([hist, ch]) if len(hist) else ch
        idx = np.arange(len(hist), len(full)) - d
        idx = np.clip(idx, 0, len(full) - 1)
        out = np.column_stack([np.interp(idx, np.arange(len(full)), full[:, j])
                               for j in range(full.shape[1])])
        self._delay.extend(ch)
        return out
