"""Transfer functions from crank torque to crank angle (paper appendix).

* ``G1(s) = 1 / (I_Eff s²)`` — noncompliant, eq. (A1)
* ``G2(s)`` — compliant, eq. (A2)
* ``G3(s) = (s² + ω_z²) / (K_Eff s²)`` — compliant with ``I_Crk → 0``, eq. (A3)

Frequencies are in rad/s.  Because two torque cycles occur per crank
revolution, the dominant 2nd harmonic at cadence ``rpm`` has
``ω = rpm·π/15`` and ``rpm = ω·15/π`` (the paper's conversion factor).
"""

from __future__ import annotations

import math

import numpy as np

from pipeline.models import DriveParams

RAD2DEG = 180.0 / math.pi


def g1(s: np.ndarray | complex, I_Eff: float, c1: float = 0.0) -> np.ndarray | complex:
    """Eq. (A1): θ1/T_c for the noncompliant model (rad/(N·m)).

    ``c1`` adds a viscous resistance ``c1·ω`` (0 in the paper).
    """
    return 1.0 / (I_Eff * s * s + c1 * s)


def g2(s: np.ndarray | complex, p: DriveParams) -> np.ndarray | complex:
    """Eq. (A2): θ1/T_c for the compliant model (rad/(N·m)).

    With ``p.rigid`` this is exactly eq. (A1) (the ``K → ∞`` limit).
    """
    if p.rigid:
        return g1(s, p.I_Eff, p.c1)
    ic, ir, c, k = p.I_Crk, p.I_Ref, p.C_Eff, p.K_Eff
    num = ir * s * s + (c + p.c1) * s + k
    den = (s * s * (ic * ir * s * s + ((ic + ir) * c + ic * p.c1) * s + (ic + ir) * k + p.c1 * c)
           + s * p.c1 * k)
    # With c1 = 0 this is the paper's (A2) verbatim.
    return num / den


def g3(s: np.ndarray | complex, K_Eff: float, I_Ref: float) -> np.ndarray | complex:
    """Eq. (A3): compliant model with ``I_Crk → 0`` and no damping."""
    wz2 = K_Eff / I_Ref
    return (s * s + wz2) / (K_Eff * s * s)


def omega_z(K_Eff: float, I_Ref: float) -> float:
    """Transfer-function zero ``√(K_Eff/I_Ref)`` (rad/s)."""
    return math.sqrt(K_Eff / I_Ref)


def omega_p(p: DriveParams) -> float:
    """Nonzero natural frequency ``√((I_Crk+I_Ref)K/(I_Crk I_Ref))`` (rad/s)."""
    if p.rigid or p.I_Crk == 0:
        return math.inf
    return math.sqrt(p.I_Eff * p.K_Eff / (p.I_Crk * p.I_Ref))


def rad_s_to_rpm(omega: float | np.ndarray) -> float | np.ndarray:
    """2nd-harmonic frequency (rad/s) to cadence (rpm): ``× 15/π``."""
    return omega * 15.0 / math.pi


def rpm_to_rad_s(rpm: float | np.ndarray) -> float | np.ndarray:
    """Cadence (rpm) to 2nd-harmonic frequency (rad/s): ``× π/15``."""
    return rpm * math.pi / 15.0


def transition_rpm(K_Eff: float, I_Eff: float) -> float:
    """Eq. (7): ``ω_z [rpm] ≈ √(K_Eff/I_Eff)·15/π``."""
    return math.sqrt(K_Eff / I_Eff) * 15.0 / math.pi


def bode(p: DriveParams, rpm: np.ndarray, harmonic: int = 2) -> tuple[np.ndarray, np.ndarray]:
    """Model frequency response of the crank-angle residual to crank torque.

    Parameters
    ----------
    p : DriveParams
    rpm : array of cadences (rpm)
    harmonic : which harmonic of the crank rotation (2 for two legs)

    Returns
    -------
    gain_db : 20·log10(|θ|/|T|) with θ in degrees, T in N·m
    phase_deg : phase of θ relative to T, unwrapped, in [-360, 0]
    """
    w = np.asarray(rpm, float) * 2 * math.pi / 60.0 * harmonic
    h = np.asarray(g2(1j * w, p)) * RAD2DEG
    gain = 20 * np.log10(np.abs(h))
    phase = np.degrees(np.unwrap(np.angle(h)))
    return gain, wrap_phase_below_zero(phase)


def wrap_phase_below_zero(phase_deg: np.ndarray) -> np.ndarray:
    """Shift phases by multiples of 360° into (-360, 0] (the paper's Fig. 5 range)."""
    ph = np.asarray(phase_deg, float)
    return ph - 360.0 * np.ceil(ph / 360.0 - 1e-9)
