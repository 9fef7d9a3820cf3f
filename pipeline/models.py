"""The paper's drive-system models as pure functions ``f(t, x, u, params)``.

Units are SI throughout: angles in rad, speeds in rad/s, torques in N·m,
inertias in kg·m², stiffness in N·m/rad, damping in N·m·s/rad.

* :func:`rigid_rhs` — the noncompliant model, eq. (1):
  ``I_Eff θ̈ = T_c − T_Eff``.  State ``x = [θ, ω]``.
* :func:`compliant_rhs` — the compliant model, eq. (2): crank-side inertia
  ``I_Crk`` and reflected load ``I_Ref`` joined by a spring ``K_Eff`` and a
  damper ``C_Eff``; ``T_Eff`` acts on the load.  State ``x = [θ1, θ2, ω1, ω2]``.
* Freewheel (one-way clutch) variants of both, which decouple the crank side
  when the contact torque through the clutch falls below a threshold
  (:mod:`pipeline.freewheel`).

``T_Eff`` may depend on the load speed (flywheel wind friction, viscous
bearing drag): ``T_Eff(ω) = T0 + c1·ω + c2·ω²`` (:func:`resistance_torque`).
The linear models are simulated exactly by :func:`simulate_lti`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from functools import lru_cache

import numpy as np
import scipy.linalg

from contract.errors import ConfigError

FloatArray = np.ndarray


@dataclass(frozen=True)
class DriveParams:
    """Parameters of the drive system, about the crank axis.

    Attributes
    ----------
    I_Crk : float
        Crank-side inertia (chainring, cranks, pedals), kg·m².
    I_Ref : float
        Load inertia reflected through the gearing, kg·m².
    K_Eff : float
        Drivetrain stiffness, N·m/rad.  ``math.inf`` gives the rigid model.
    C_Eff : float
        Drivetrain damping, N·m·s/rad.
    T_Eff : float
        Constant part ``T0`` of the resistance torque, N·m.
    c1 : float
        Viscous resistance coefficient, N·m·s/rad (on load speed).
    c2 : float
        Aerodynamic resistance coefficient, N·m·s²/rad².
    """

    I_Crk: float
    I_Ref: float
    K_Eff: float = math.inf
    C_Eff: float = 0.0
    T_Eff: float = 0.0
    c1: float = 0.0
    c2: float = 0.0

    def __post_init__(self) -> None:
        for name in ("I_Crk", "I_Ref"):
            v = getattr(self, name)
            if not (v >= 0 and math.isfinite(v)):
                raise ConfigError(f"drive parameter {name}={v!r}: expected a finite value >= 0 kg·m²")
        if self.I_Crk + self.I_Ref <= 0:
            raise ConfigError("drive parameters: I_Crk + I_Ref must be > 0 kg·m²")
        if not self.K_Eff > 0:
            raise ConfigError(f"drive parameter K_Eff={self.K_Eff!r}: expected > 0 N·m/rad (inf = rigid)")
        if self.C_Eff < 0:
            raise ConfigError(f"drive parameter C_Eff={self.C_Eff!r}: expected >= 0 N·m·s/rad")

    @property
    def I_Eff(self) -> float:
        """Total effective inertia ``I_Crk + I_Ref`` (kg·m²)."""
        return self.I_Crk + self.I_Ref

    @property
    def rigid(self) -> bool:
        return math.isinf(self.K_Eff)

    def as_rigid(self) -> DriveParams:
        """The same drive with an infinitely stiff drivetrain."""
        return replace(self, K_Eff=math.inf, C_Eff=0.0)

    @classmethod
    def from_total(
        cls, I_Eff: float, I_Crk: float, K_Eff: float = math.inf, C_Eff: float = 0.0,
        T_Eff: float = 0.0, c1: float = 0.0, c2: float = 0.0,
    ) -> DriveParams:
        """Build from the total inertia ``I_Eff`` and the crank-side share ``I_Crk``."""
        if I_Crk > I_Eff:
            raise ConfigError(f"I_Crk={I_Crk} exceeds I_Eff={I_Eff}: expected 0 <= I_Crk <= I_Eff")
        return cls(I_Crk=I_Crk, I_Ref=I_Eff - I_Crk, K_Eff=K_Eff, C_Eff=C_Eff,
                   T_Eff=T_Eff, c1=c1, c2=c2)


def reduced_inertia(I_Crk: float, I_Eff: float) -> float:
    """The chain mode's inertia ``I_Crk·I_Ref/I_Eff`` (kg·m²): the crank side against
    the load side through the spring."""
    return I_Crk * (I_Eff - I_Crk) / I_Eff


def damping_ratio(C_Eff: float, K_Eff: float, I_Crk: float, I_Eff: float) -> float:
    """The chain mode's damping ratio ``ζ = C_Eff / (2√(K_Eff·I_red))``."""
    return C_Eff / (2.0 * math.sqrt(K_Eff * reduced_inertia(I_Crk, I_Eff)))


def damping_for_ratio(zeta: float, K_Eff: float, I_Crk: float, I_Eff: float) -> float:
    """``C_Eff`` (N·m·s/rad) that gives the chain mode damping ratio ``zeta``."""
    return 2.0 * zeta * math.sqrt(K_Eff * reduced_inertia(I_Crk, I_Eff))


def resistance_torque(omega: FloatArray | float, p: DriveParams) -> FloatArray | float:
    """Resistance torque ``T0 + c1·ω + c2·ω²`` (N·m) at load speed ``omega`` (rad/s)."""
    return p.T_Eff + p.c1 * omega + p.c2 * omega * omega


def rigid_rhs(t: float, x: FloatArray, u: FloatArray, p: DriveParams) -> FloatArray:
    """Eq. (1).  ``x = [θ, ω]``, ``u = [T_c]``; returns ``dx/dt``."""
    omega = x[1]
    return np.array([omega, (u[0] - resistance_torque(omega, p)) / p.I_Eff])


def compliant_rhs(t: float, x: FloatArray, u: FloatArray, p: DriveParams) -> FloatArray:
    """Eq. (2).  ``x = [θ1, θ2, ω1, ω2]``, ``u = [T_c]``; returns ``dx/dt``."""
    th1, th2, w1, w2 = x
    spring = p.K_Eff * (th1 - th2) + p.C_Eff * (w1 - w2)
    return np.array([
        w1,
        w2,
        (u[0] - spring) / p.I_Crk,
        (spring - resistance_torque(w2, p)) / p.I_Ref,
    ])


def state_space(p: DriveParams) -> tuple[FloatArray, FloatArray]:
    """Continuous ``(A, B)`` of the linear model, inputs ``[T_c, T_resist]``.

    The resistance enters as an input so that the model stays linear: for
    ``c1`` it is folded into ``A``; ``c2`` makes the model nonlinear and is
    rejected here (use :func:`simulate_ode`).

    Returns ``A`` (n×n) and ``B`` (n×2); ``n`` is 2 (rigid) or 4 (compliant).
    """
    if p.c2 != 0.0:
        raise ConfigError("state_space: c2 != 0 makes the model nonlinear; use simulate_ode")
    if p.rigid:
        A = np.array([[0.0, 1.0], [0.0, -p.c1 / p.I_Eff]])
        B = np.array([[0.0, 0.0], [1.0 / p.I_Eff, -1.0 / p.I_Eff]])
        return A, B
    if p.I_Crk <= 0:
        raise ConfigError("compliant model needs I_Crk > 0 kg·m²")
    k, c, ic, ir = p.K_Eff, p.C_Eff, p.I_Crk, p.I_Ref
    A = np.array([
        [0, 0, 1, 0],
        [0, 0, 0, 1],
        [-k / ic, k / ic, -c / ic, c / ic],
        [k / ir, -k / ir, c / ir, -(c + p.c1) / ir],
    ], dtype=float)
    B = np.array([[0, 0], [0, 0], [1 / ic, 0], [0, -1 / ir]], dtype=float)
    return A, B


@lru_cache(maxsize=256)
def foh_matrices(p: DriveParams, dt: float) -> tuple[FloatArray, FloatArray, FloatArray]:
    A, B = state_space(p)
    n, m = A.shape[0], B.shape[1]
    M = np.zeros((n + 2 * m, n + 2 * m))
    M[:n, :n] = A * dt
    M[:n, n:n + m] = B * dt
    M[n:n + m, n + m:] = np.eye(m)
    E = scipy.linalg.expm(M)
    phi = E[:n, :n]
    g0 = E[:n, n:n + m]          # ∫ e^{Aτ} dτ B
    g1 = E[:n, n + m:]           # ∫ e^{A(h-s)} (s/h) ds B
    return phi, g0, g1


def simulate_lti(
    torque: FloatArray, dt: float, p: DriveParams, x0: FloatArray | None = None,
    resist: FloatArray | None = None,
) -> FloatArray:
    """Simulate the linear model driven by a sampled crank-torque trace.

    The torque is taken as piecewise linear between samples (first-order
    hold), for which the discretisation is exact.

    Parameters
    ----------
    torque : (N,) array, N·m
        Crank torque ``T_c`` at ``t_k = k·dt``.
    dt : float, s
    p : DriveParams
        ``c2`` must be 0.
    x0 : (n,) array, optional
        Initial state, ``[θ, ω]`` or ``[θ1, θ2, ω1, ω2]``; zeros by default.
    resist : (N,) array, optional
        Speed-independent resistance per sample; ``p.T_Eff`` when omitted.

    Returns
    -------
    (N, n) array of states.
    """
    phi, drive = _foh_drive(torque, dt, p, resist)
    n = phi.shape[0]
    x = np.zeros(n) if x0 is None else np.asarray(x0, dtype=float)
    out = np.empty((len(torque), n))
    out[0] = x
    phi_l = phi.tolist()
    xs = x.tolist()
    # A Python-float recurrence beats numpy for n <= 4 (no per-step array objects).
    for k in range(len(torque) - 1):
        d = drive[k]
        xs = [sum(phi_l[i][j] * xs[j] for j in range(n)) + d[i] for i in range(n)]
        out[k + 1] = xs
    return out


def _foh_drive(torque: FloatArray, dt: float, p: DriveParams,
               resist: FloatArray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Φ and the per-step input term ``d_k`` of the exact first-order-hold recurrence
    ``x_{k+1} = Φ x_k + d_k`` (``d_k = g0·u_k + g1·(u_{k+1} − u_k)``)."""
    phi, g0, g1 = foh_matrices(p, float(dt))
    u = np.empty((len(torque), 2))
    u[:, 0] = torque
    u[:, 1] = p.T_Eff if resist is None else resist
    du = np.zeros_like(u)
    du[:-1] = u[1:] - u[:-1]
    return phi, u @ (g0 - g1).T + (u + du) @ g1.T


def simulate_lti_angle(torque: FloatArray, dt: float, p: DriveParams,
                       x0: FloatArray | None = None,
                       resist: FloatArray | None = None) -> FloatArray:
    """The crank angle ``simulate_lti(...)[:, 0]``, by recursive filtering.

    The same recurrence, run as one IIR filter per state input (``C(zI − Φ)⁻¹`` from
    :func:`scipy.signal.ss2tf`), so it costs C speed rather than a Python loop.  Its
    double pole at z = 1 (the free crank) makes it drift from the loop by rounding:
    about 1e-5 rad over 60 s, a slow trend; use it on spans of seconds.  ``resist``:
    the resistance per sample (``p.T_Eff`` when omitted), as in :func:`simulate_lti`.
    """
    from scipy import signal

    phi, drive = _foh_drive(torque, dt, p, resist)
    n = phi.shape[0]
    x = np.zeros(n) if x0 is None else np.asarray(x0, dtype=float)
    seq = np.vstack([x[None, :], drive[:-1]])   # x_0 = x0; x_{k+1} = Φ x_k + d_k
    c = np.zeros((1, n))
    c[0, 0] = 1.0
    y = np.zeros(len(torque) + 1)
    for j in range(n):
        b = np.zeros((n, 1))
        b[j, 0] = 1.0
        num, den = signal.ss2tf(phi, b, c, np.zeros((1, 1)))
        y += signal.lfilter(num[0], den, np.append(seq[:, j], 0.0))
    return y[1:]


def simulate_ode(
    t: FloatArray, torque: FloatArray, p: DriveParams, x0: FloatArray,
    rtol: float = 1e-9, atol: float = 1e-11,
) -> FloatArray:
    """Simulate the (possibly nonlinear) model with a proper ODE solver.

    The torque is interpolated linearly between samples.  Returns the state
    at each ``t`` as an (N, n) array.
    """
    from scipy.integrate import solve_ivp

    rhs = rigid_rhs if p.rigid else compliant_rhs

    def f(tt: float, x: FloatArray) -> FloatArray:
        return rhs(tt, x, np.array([np.interp(tt, t, torque)]), p)

    sol = solve_ivp(f, (t[0], t[-1]), np.asarray(x0, float), t_eval=t, method="LSODA",
                    rtol=rtol, atol=atol, max_step=float(t[1] - t[0]) * 4)
    return sol.y.T
