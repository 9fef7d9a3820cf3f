"""The virtual rig's plant: the drive from crank to load, stepped one sample at a time.

The linear drive is the paper's compliant model (eq. 2), or the rigid one (eq. 1),
stepped exactly by the first-order-hold discretisation of :mod:`pipeline.models`,
with a predictor-corrector for an input that depends on the state (the rider's
angle-dependent torque, a resistance at the load's speed).  The two drives without
a closed form, the one-way clutch (:mod:`pipeline.freewheel`) and free play in the
chain (:mod:`pipeline.backlash`), step their own state with the same functions
discovery fits with.  A locked rear wheel (:meth:`Drive.hold`) is the calibration
wizard's stiffness and tare mode.

The state ``x`` is ``[θ1, ω1]`` (rigid) or ``[θ1, θ2, ω1, ω2]`` (compliant), rad and
rad/s at the crank.
"""

from __future__ import annotations

import math
import operator
from collections.abc import Callable
from typing import Any

import numpy as np

from contract.errors import ConfigError
from pipeline import backlash, freewheel
from pipeline.models import DriveParams, foh_matrices
from sim_hw.config import DriveConfig

DT = 0.001  # s: the rig's 1 kHz sample clock


class Drive:
    """The drive's state and its one-sample step.

    ``w0`` is the starting crank speed (rad/s) and ``resist0`` the resistance there
    (N·m): the drive starts in steady state, its spring preloaded by it."""

    def __init__(self, cfg: DriveConfig, w0: float, resist0: float):
        self.cfg = cfg
        self.params = DriveParams.from_total(cfg.I_Eff, cfg.I_Crk, K_Eff=cfg.K, C_Eff=cfg.C_Eff,
                                             c1=cfg.viscous_c1)
        phi, g0, g1 = foh_matrices(self.params, DT)
        self.phi, self.g0m1, self.g1 = phi.tolist(), (g0 - g1).tolist(), g1.tolist()
        self.n = len(self.phi)
        self.four = self.n == 4
        self.x = [0.0, w0] if self.n == 2 else [resist0 / cfg.K, 0.0, w0, w0]
        self.clutch: freewheel.FreewheelParams | None = None
        self.clutch_state: freewheel.FreewheelState | None = None
        if cfg.freewheel:
            self.clutch = freewheel.FreewheelParams(
                I_Crk=cfg.I_Crk, I_Ref=cfg.I_Eff - cfg.I_Crk,
                threshold_Nm=cfg.freewheel_threshold_Nm, K_Eff=cfg.K, C_Eff=cfg.C_Eff)
            self.clutch_state = freewheel.FreewheelState.steady(np.array(w0), np.array(resist0),
                                                                self.clutch)
        self.play: backlash.BacklashParams | None = None
        self.play_state: backlash.BacklashState | None = None
        if cfg.backlash_deg:
            assert cfg.K_Eff is not None        # the config requires it
            self.play = backlash.BacklashParams(
                I_Crk=cfg.I_Crk, I_Ref=cfg.I_Eff - cfg.I_Crk, K_Eff=cfg.K_Eff, C_Eff=cfg.C_Eff,
                backlash_rad=math.radians(cfg.backlash_deg))
            self.play_state = backlash.BacklashState.steady(np.array(w0), np.array(resist0),
                                                            self.play)
            self.x = [float(self.play_state.delta), 0.0, w0, w0]
        self.held: list[float] | None = None    # [θ1, ω1, the locked load's angle]
        self.hold_torque = 0.0

    def retune(self, cfg: DriveConfig) -> None:
        """New physical values (a ``changes:`` entry) for the linear drive, its state
        kept: a chain that loosens, a flywheel's drag.  The kind of drive stays (the
        configuration refuses a change of it)."""
        if self.clutch_state is not None or self.play_state is not None:
            raise ConfigError("changes: the drive with a freewheel or free play cannot be "
                              "changed during a run")
        self.cfg = cfg
        self.params = DriveParams.from_total(cfg.I_Eff, cfg.I_Crk, K_Eff=cfg.K, C_Eff=cfg.C_Eff,
                                             c1=cfg.viscous_c1)
        phi, g0, g1 = foh_matrices(self.params, DT)
        self.phi, self.g0m1, self.g1 = phi.tolist(), (g0 - g1).tolist(), g1.tolist()

    # ------------------------------------------------------------------ the state
    @property
    def load_speed(self) -> float:
        """ω2 (ω1 on a rigid drive), rad/s at the crank."""
        return self.x[self.n - 1]

    @property
    def load_angle(self) -> float:
        """θ2 (θ1 on a rigid drive), rad at the crank."""
        return self.x[1] if self.four else self.x[0]

    # ------------------------------------------------------------------ riding
    def advance(self, u0: float, r0: float, torque_at: Callable[[float], float],
                resist_at: Callable[[float, float], float]) -> None:
        """One sample on: crank torque ``u0`` and resistance ``r0`` now; ``torque_at(θ1)``
        and ``resist_at(ω2, θ2)`` give them at the predicted end of the step."""
        if self.clutch_state is not None:
            self._advance_nonlinear(freewheel.step, self.clutch_state, self.clutch, u0, r0, 8)
            return
        if self.play_state is not None:
            assert self.play is not None
            self._advance_nonlinear(backlash.step, self.play_state, self.play, u0, r0,
                                    max(8, self.play.substeps(DT)))
            return
        x, n = self.x, self.n
        phi, g0m1, g1 = self.phi, self.g0m1, self.g1
        base = [sum(map(operator.mul, phi[i], x)) + g0m1[i][0] * u0 + g0m1[i][1] * r0
                for i in range(n)]
        xp = [base[i] + g1[i][0] * u0 + g1[i][1] * r0 for i in range(n)]
        u1 = torque_at(xp[0])
        r1 = resist_at(xp[n - 1], xp[1] if n == 4 else xp[0])
        self.x = [base[i] + g1[i][0] * u1 + g1[i][1] * r1 for i in range(n)]

    def _advance_nonlinear(self, step: Any, state: Any, params: Any, u0: float, r0: float,
                           substeps: int) -> None:
        """A nonlinear drive steps its own array-shaped state, sub-stepped; the linear
        state vector is kept in step for the truth and the rider.  The state's crank
        angle is reset after each step, so the step's own is its increment."""
        step(state, np.array(u0), np.array(r0), params, DT, substeps=substeps)
        th = self.x[0] + float(state.th1)
        state.th1 = np.array(0.0)
        if self.n == 2:
            self.x = [th, float(state.w2)]
        else:
            self.x = [th, th - float(state.delta), float(state.w1), float(state.w2)]

    # ------------------------------------------------------------------ locked wheel
    def hold(self, torque_Nm: float = 0.0, theta_rad: float | None = None) -> None:
        """Locked rear wheel: the crank held with ``torque_Nm`` on the right pedal,
        at true angle ``theta_rad`` first if given.  The load side stays where it is;
        the crank settles against the drivetrain's stiffness (a rigid drive does not
        deflect)."""
        if self.clutch_state is not None or self.play_state is not None:
            raise ConfigError("hold: the locked-wheel mode needs a drive without freewheel "
                              "or backlash")
        if self.held is None:
            th = self.x[0] if theta_rad is None else theta_rad
            lock = self.x[1] if self.four else th
            if theta_rad is not None:
                lock = theta_rad      # placed there with the drivetrain unloaded
            self.held = [th, 0.0, lock]
        self.hold_torque = torque_Nm

    def release(self) -> None:
        self.held = None

    def advance_held(self) -> None:
        """One sample of the held crank: semi-implicit Euler in 0.25 ms steps."""
        th, w, lock = self.held  # type: ignore[misc]
        d = self.cfg
        if d.K_Eff is None:      # rigid: the crank cannot move
            self.held = [th, 0.0, lock]
            return
        for _ in range(4):
            w += DT / 4 * (self.hold_torque - d.K_Eff * (th - lock) - d.C_Eff * w) / d.I_Crk
            th += DT / 4 * w
        self.held = [th, w, lock]
        self.x = [th, lock, w, 0.0] if self.four else [th, 0.0]
