"""The rider: bilateral pedal forces as functions of crank angle, ankling, and
a cadence-holding behaviour that follows a cadence plan.

Each leg produces an effective (perpendicular) force whose torque is

    τ_leg(θ) = (T_m/2)·s·[1 + a1·cos(θ−θp) + a2·cos 2(θ−θp) + a4·cos 4(θ−θp)]

with θ the leg's crank angle and ``s`` its strength (1 ± asymmetry/2).  The
two legs, half a turn apart, cancel the odd harmonics and leave the dominant
2nd harmonic the paper relies on.  ``T_m`` is the rider's mean-torque command,
updated each half revolution by a PI law on cadence whose gains scale with
the inertia the rider feels (riders adapt to the load).  Cycle-to-cycle
variability is a random per-revolution change of ``T_m``, of ``a2`` and of the
peak angle.  A person also wanders slowly: the effort (an offset on ``T_m``) and
the cadence aimed at follow first-order random processes with correlation time
``wander_time_s``.  Within a revolution the rider may push harder when the crank slows
and ease when it runs on (``speed_reflex_time_s``, see :meth:`Rider._reflex`).  The
wanders are off by default and in ``sim_hw/profiles/paper-lab.yaml``:
through the PI law above, 2 rpm of cadence wander with 1.5 N·m of effort drift gave
the rider on the 101.6 kg·m² drive a torque sd of 12–15 N·m across cycles, far beyond
the paper's ±4 N·m.
"""

from __future__ import annotations

import math

import numpy as np

from sim_hw.config import RiderConfig, Segment

TWO_PI = 2 * math.pi


def plan_target(plan: list[Segment], t: float) -> tuple[float, float | None]:
    """Target cadence (rpm) and segment brake setting at time ``t`` (s)."""
    t0 = 0.0
    for seg in plan:
        if t < t0 + seg.duration_s:
            if seg.to_rpm is None:
                return seg.rpm, seg.T_Eff
            f = (t - t0) / seg.duration_s
            return seg.rpm + f * (seg.to_rpm - seg.rpm), seg.T_Eff
        t0 += seg.duration_s
    last = plan[-1]
    return (last.to_rpm if last.to_rpm is not None else last.rpm), last.T_Eff


def plan_duration(plan: list[Segment]) -> float:
    return sum(s.duration_s for s in plan)


class Rider:
    """Stateful rider; :meth:`forces` is called once per simulation step."""

    def __init__(self, cfg: RiderConfig, I_feel: float, T_guess: float, rng: np.random.Generator):
        self.cfg = cfg
        self.rng = rng
        self.I_feel = I_feel
        self.tau = cfg.cadence_time_constant_s
        self.T_ff = T_guess
        self.integral = 0.0
        self.T_m = T_guess
        self._T_cycle = T_guess
        # a1 and a4 are fixed for the session; a2 varies from one revolution to the next.
        self._a1, self._a2, self._a4 = cfg.mean_torque_shape
        self._half = -1
        self._half_t0 = 0.0
        self._theta_half0 = 0.0
        self.theta_p = math.radians(cfg.peak_angle_deg)
        self.ankle = math.radians(cfg.ankle_amplitude_deg)
        self.plan_offset = 0.0  # internal time at which the cadence plan starts
        self.target_override: float | None = None   # rpm, set by a (virtual) operator
        self.effort = 0.0      # N·m, the slow wander of effort
        self.wander = 0.0      # rpm, the slow wander of the cadence aimed at
        self._w_aim = 0.0      # rad/s, the cadence aimed at this half revolution
        self._w_felt: float | None = None   # rad/s, the crank speed as the rider feels it
        self._last: tuple[float, float] | None = None
        self.reflex = 0.0      # N·m, the push through a slow dead centre

    def _update(self, t: float, theta: float) -> None:
        half = int(theta // math.pi)
        if half == self._half:
            return
        if self._half >= 0 and t > self._half_t0:
            omega = (theta - self._theta_half0) / (t - self._half_t0)
            target, _ = plan_target(self.cfg.plan, max(t - self.plan_offset, 0.0))
            if self.target_override is not None:
                target = self.target_override
            dt = t - self._half_t0
            self._wander(dt)
            self._w_aim = (target + self.wander) * TWO_PI / 60.0
            err = self._w_aim - omega
            # PI on cadence, critically damped for the felt inertia.
            self.integral += err * dt
            T = self.T_ff + self.I_feel * (2 * err / self.tau + self.integral / self.tau ** 2)
            # A rider's mean crank torque is limited; beyond it, the cadence simply
            # changes more slowly (and the integral does not wind up).
            if T > self.cfg.max_mean_torque_Nm:
                self.integral -= err * dt
            self.T_m = min(max(0.0, T), self.cfg.max_mean_torque_Nm)
        if half % 2 == 0 or self._half < 0:  # a new revolution: fresh variability
            c = self.cfg
            self._T_cycle = self.rng.normal(0.0, c.variability_Nm)
            self._a2 = c.mean_torque_shape[1] * (1 + self.rng.normal(0.0, c.shape_variability))
            if c.shape_effort_exponent:
                self._a2 *= (max(self.T_m, 1.0) / c.shape_reference_Nm) ** c.shape_effort_exponent
            self.theta_p = math.radians(c.peak_angle_deg + self.rng.normal(0.0, c.peak_jitter_deg))
        self._half, self._half_t0, self._theta_half0 = half, t, theta

    def _wander(self, dt: float) -> None:
        """Advance both slow wanders by ``dt`` (exact first-order step).  Draws nothing
        when both are off, so a tidy rider's random stream is unchanged."""
        c = self.cfg
        if not (c.effort_drift_Nm or c.cadence_wander_rpm):
            return
        a = math.exp(-dt / c.wander_time_s)
        q = math.sqrt(1.0 - a * a)
        e, w = self.rng.normal(0.0, 1.0, 2)
        self.effort = a * self.effort + q * c.effort_drift_Nm * e
        self.wander = a * self.wander + q * c.cadence_wander_rpm * w

    def leg_torque(self, theta_leg: float, strength: float) -> float:
        a1, a4 = self._a1, self._a4
        x = theta_leg - self.theta_p
        Tm = max(self.T_m + self._T_cycle + self.effort, 0.0)
        return 0.5 * Tm * strength * (1 + a1 * math.cos(x) + self._a2 * math.cos(2 * x)
                                      + a4 * math.cos(4 * x)) + 0.5 * self.reflex

    def update(self, t: float, theta: float) -> None:
        """Advance the rider's decisions to time ``t`` at crank angle ``theta``."""
        self._update(t, theta)
        if self.cfg.speed_reflex_time_s is not None:
            self._reflex(t, theta)

    def _reflex(self, t: float, theta: float) -> None:
        """Within a revolution a person feels the crank slow and pushes through (or run
        on, and eases).  On a light flywheel at 20 rpm the crank loses a third of its
        speed at each dead centre, and a rider who pushed by angle alone swings between
        12 and 29 rpm from one revolution to the next.  The push is part of the pedal
        force, so the dynamometers measure it like any other."""
        c = self.cfg
        if self._last is not None and t > self._last[0]:
            dt = t - self._last[0]
            w = (theta - self._last[1]) / dt
            if self._w_felt is None:
                self._w_felt = w
            else:
                self._w_felt += (w - self._w_felt) * min(dt / c.speed_reflex_lag_s, 1.0)
            short = (1.0 - c.speed_reflex_deadband) * self._w_aim - self._w_felt
            over = self._w_felt - (1.0 + c.speed_reflex_deadband) * self._w_aim
            assert c.speed_reflex_time_s is not None
            push = (max(short, 0.0) - max(over, 0.0)) * self.I_feel / c.speed_reflex_time_s
            # Easing off ends at no push at all; pushing harder, at the rider's strength.
            self.reflex = min(max(push, -self.T_m), c.max_mean_torque_Nm) if self._w_aim else 0.0
        self._last = (t, theta)

    def total_torque(self, theta: float) -> float:
        """Bilateral crank torque (N·m) at ``theta`` with the current decisions."""
        s = 0.5 * self.cfg.asymmetry
        return self.leg_torque(theta, 1 + s) + self.leg_torque(theta + math.pi, 1 - s)

    def forces(self, theta: float) -> tuple[float, float, float, float, float, float]:
        """Per-leg ``(τ_perp, τ_radial, φ)`` for the right then the left pedal.

        ``theta`` is the true unwrapped crank angle (rad).  ``τ`` are the
        perpendicular and radial forces times the crank length (N·m); the rig
        divides by its crank length.  Pure given the current decisions.
        """
        s = 0.5 * self.cfg.asymmetry
        out: list[float] = []
        for leg_off, strength in ((0.0, 1 + s), (math.pi, 1 - s)):
            th = theta + leg_off
            tq = self.leg_torque(th, strength)
            radial = 0.6 * self.T_ff * (1 - math.cos(th))  # pushing along the arm near BDC
            phi = math.pi / 2 - th + self.ankle * math.sin(th - 0.3)
            out += [tq, radial, phi]
        return out[0], out[1], out[2], out[3], out[4], out[5]
