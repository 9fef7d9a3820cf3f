"""The potentiometer → T_Eff curve forms, as pure functions.

``V`` is the pendulum potentiometer's voltage (V), ``ω`` the crank speed
(rad/s).  The cadence forms absorb flywheel wind friction, which grows with
the square of the flywheel speed.

=================  =====================================
form               T_Eff (N·m)
=================  =====================================
linear             c0 + c1·V
quadratic          c0 + c1·V + c2·V²
linear+cadence2    c0 + c1·V + c2·ω²
quadratic+cadence2 c0 + c1·V + c2·V² + c3·ω²
=================  =====================================
"""

from __future__ import annotations

import numpy as np

from contract.errors import CalibrationError

FORMS: dict[str, int] = {"linear": 2, "quadratic": 3, "linear+cadence2": 3,
                         "quadratic+cadence2": 4}


def has_cadence_term(form: str) -> bool:
    """Whether a form's T_Eff depends on cadence (a wind-friction term)."""
    if form not in FORMS:
        raise CalibrationError(f"unknown curve form {form!r}: expected one of {sorted(FORMS)}")
    return form.endswith("+cadence2")


def design(form: str, volts: np.ndarray, omega: np.ndarray) -> np.ndarray:
    """Design matrix of a form: columns multiply the coefficients."""
    v = np.asarray(volts, float)
    w = np.broadcast_to(np.asarray(omega, float), v.shape)
    one = np.ones_like(v)
    if form == "linear":
        cols = [one, v]
    elif form == "quadratic":
        cols = [one, v, v * v]
    elif form == "linear+cadence2":
        cols = [one, v, w * w]
    elif form == "quadratic+cadence2":
        cols = [one, v, v * v, w * w]
    else:
        raise CalibrationError(f"unknown curve form {form!r}: expected one of {sorted(FORMS)}")
    return np.column_stack(cols)


def evaluate(form: str, coefficients: list[float] | np.ndarray, volts: np.ndarray,
             omega: np.ndarray | float = 0.0) -> np.ndarray:
    """T_Eff (N·m) of a curve at ``volts`` and ``omega``."""
    c = np.asarray(coefficients, float)
    if len(c) != FORMS.get(form, -1):
        raise CalibrationError(f"curve {form!r} takes {FORMS.get(form)} coefficients, got {len(c)}")
    return design(form, np.atleast_1d(volts), np.atleast_1d(omega)) @ c
