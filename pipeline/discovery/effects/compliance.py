"""A torsional compliance between crank and load: the chain's spring, K_Eff and ζ."""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numpy as np

from pipeline.discovery import spectrum
from pipeline.discovery.effects.base import Effect, Param, fmt
from pipeline.models import reduced_inertia
from pipeline.transfer import transition_rpm

if TYPE_CHECKING:
    from pipeline.discovery.data import CycleBatch
    from pipeline.discovery.fitting import Fit

#: ``nominal`` key: the stiffness (N·m/rad) whose chain mode rings where the mismatch
#: does (spectrum.ringing_hz), where a compliance behind a clutch also starts.
RING_K_HINT = "ring_k_hint"


class Compliance(Effect):
    name = "drivetrain_compliance"
    spring = True
    absent_at = ("K_Eff", "upper")
    # Its damping, pinned at its largest ζ, is taking up a torque channel's lag.
    relief = ("zeta",)
    relieved_by = "lag"
    probe = ("K_Eff", 3000.0, "inverse")
    probe_rank = 4
    hints = (RING_K_HINT,)

    def params(self, nominal: dict[str, float]) -> list[Param]:
        # Damping as the crank-side mode's damping ratio: a chain drive is
        # lightly damped, so ζ ≤ 0.7 keeps C physical whatever K is.
        k0 = nominal.get("K_Eff", math.inf)
        starts: tuple[float, ...] = (300.0, 1000.0, 3000.0, 10000.0, 40000.0)
        if math.isfinite(k0) and k0 not in starts:
            starts = (*starts, k0)        # a compliant nominal: start from its stiffness too
        zetas: tuple[float, ...] = (0.05, 0.3)
        if RING_K_HINT in nominal:
            # A ringing basin is narrower than the grid's steps, in K and in ζ (the
            # ringing is seen because it is lightly damped): start at the hint first.
            k = nominal[RING_K_HINT]
            starts = (*(min(max(k * r, 60.0), 1.9e5) for r in (1.0, 0.9, 1.1)), *starts)
            zetas = (0.02, *zetas)
        return [Param("K_Eff", 50.0, 2e5, log=True, start=starts, torque_scaled=True),
                Param("zeta", 0.0, 0.7, start=zetas)]

    def gate(self, current: Fit, b: CycleBatch) -> dict[str, float] | None:
        from pipeline.discovery import effects as fx
        if not fx.any_role(current.spec.effects, lambda e: e.clutch):
            return {}
        # A chain behind the clutch rings at its mode after each engagement: where the
        # mismatch rings, the compliance's stiffness starts (its basins are narrow).
        ring = spectrum.ringing_hz(b, current.mism)
        if ring is None:
            return {}
        return {RING_K_HINT: reduced_inertia(current.spec.I_Crk, current.spec.I_Eff)
                * (2 * math.pi * ring) ** 2}

    def plausible(self, f: Fit, b: CycleBatch, debiased: bool) -> tuple[bool, str]:
        # The chain's mode must lie below the recording's Nyquist frequency: a spring
        # ringing above it shows in the samples only as an alias of the model's own
        # discretisation (a stiff, undamped "chain" fitted a crank-locked load at 200 Hz).
        mode_hz = math.sqrt(f.spec.K / reduced_inertia(f.spec.I_Crk, f.spec.I_Eff)) \
            / (2 * math.pi)
        nyquist_hz = 0.5 / b.dt
        if mode_hz >= nyquist_hz:
            return False, (f"the chain's mode at {mode_hz:.0f} Hz lies above the recording's "
                           f"Nyquist frequency ({nyquist_hz:.0f} Hz): not a spring its "
                           "samples can show")
        return True, ""

    def describe(self, f: Fit, b: CycleBatch) -> tuple[dict[str, float], str]:
        v, se = f.spec.values, f.stderr
        params = {"K_Eff": v["K_Eff"], "C_Eff": f.spec.C, "damping_ratio": v["zeta"]}
        wz = transition_rpm(v["K_Eff"], f.spec.I_Eff)
        above = float(np.median(b.cadence)) > wz
        change = "flips from 180° to 0°" if above else "keeps 180° but its gain falls"
        k_nom = f.spec.nominal.get("K_Eff", math.inf)
        k_se = se.get("K_Eff") or 0.0
        if math.isfinite(k_nom) and abs(v["K_Eff"] - k_nom) <= max(2 * k_se, 0.01 * k_nom):
            c_nom = f.spec.nominal.get("C_Eff", 0.0)
            evidence = (f"the drivetrain's damping is {fmt(f.spec.C, None, 'N·m·s/rad', 2)}, not "
                        f"the nominal {c_nom:.2f} (damping ratio {v['zeta']:.3f}); its stiffness "
                        f"is the nominal one ({fmt(v['K_Eff'], se.get('K_Eff'), 'N·m/rad')})")
        elif math.isfinite(k_nom):
            wz0 = transition_rpm(k_nom, f.spec.I_Eff)
            evidence = (f"the drivetrain's stiffness is "
                        f"{fmt(v['K_Eff'], se.get('K_Eff'), 'N·m/rad')}, not the nominal "
                        f"{k_nom:.0f}: the transition ω_z moves from {wz0:.0f} to {wz:.0f} rpm "
                        f"(cadence {np.median(b.cadence):.0f} rpm)")
        else:
            evidence = (f"the residual's phase against torque {change}"
                        f" (transition ω_z ≈ {wz:.0f} rpm, cadence {np.median(b.cadence):.0f} "
                        f"rpm); a torsional compliance of "
                        f"{fmt(v['K_Eff'], se.get('K_Eff'), 'N·m/rad')} between crank and load "
                        "explains it")
        return params, evidence

    def limit_words(self, x: float) -> str:
        return f"a chain compliance stiffer than {x:.0f} N·m/rad"
