"""Crank torque from pedal forces, and its inverse (pure geometry).

Conventions (right-side view, forward pedalling):

* The crank angle θ is measured from top dead centre in the direction of
  rotation.  The left arm is at θ + π.
* The pedal angle φ is the angle from the crank arm (spindle → pedal) to the
  pedal's forward (toe) axis, in the same sense as θ.  A level pedal has
  φ = π/2 − θ.
* The pedal dynamometer measures the force the foot applies to the pedal
  surface: ``Fn`` along the surface normal (positive into the pedal) and
  ``Ft`` along the forward axis.

With these, the force perpendicular to the crank arm in the direction of
rotation is ``Fn·cos φ + Ft·sin φ``, and the crank torque of both legs is
``T_c = L·Σ(Fn cos φ + Ft sin φ)``.  It depends on the pedal angle relative
to the crank only, which is what the encoder frame carries.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from contract import paper

#: A value or an array of values: every function here is elementwise.
Num = np.ndarray | float

DEFAULT_CRANK_LENGTH = paper.CRANK_LENGTH_M  # m, the paper's crank arm


def effective_force(fn: Num, ft: Num, phi: Num) -> Any:
    """Force perpendicular to the crank arm (N) from pedal-surface forces."""
    return fn * np.cos(phi) + ft * np.sin(phi)


def crank_torque(
    fn_r: Num, ft_r: Num, phi_r: Num, fn_l: Num, ft_l: Num, phi_l: Num,
    crank_length: float = DEFAULT_CRANK_LENGTH,
) -> Any:
    """Bilateral crank torque (N·m) from both pedals' forces (N) and angles (rad)."""
    return crank_length * (effective_force(fn_r, ft_r, phi_r) + effective_force(fn_l, ft_l, phi_l))


def pedal_forces(f_perp: np.ndarray, f_radial: np.ndarray, phi: np.ndarray
                 ) -> tuple[np.ndarray, np.ndarray]:
    """Inverse geometry: forces in the crank frame → pedal-surface ``(Fn, Ft)``.

    ``f_perp`` is along the direction of rotation, ``f_radial`` outward along
    the crank arm.  Used by the simulator to emit what a dynamometer measures.
    """
    c, s = np.cos(phi), np.sin(phi)
    return f_perp * c - f_radial * s, f_perp * s + f_radial * c
