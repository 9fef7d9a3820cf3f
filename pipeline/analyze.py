"""``analyze``: both models fitted to one recording, as the paper did.

Returns plain data (:class:`Analysis`, with :meth:`Analysis.to_dict` for
``--json``); figures are drawn by the CLI layer from the same object.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from contract import paper
from contract.errors import ConfigError
from pipeline import analysis as an
from pipeline.models import DriveParams
from pipeline.recording import Recording, check_torque_scale
from pipeline.transfer import RAD2DEG, transition_rpm

SWEEP_SPREAD_RPM = 15.0
SWEEP_REFINEMENTS = 2   # passes of sweep_points with the fitted model (docs/analysis.md)
TARGET_TOLERANCE = 0.05   # a selection further than 5 % from the asked-for cadence is warned


@dataclass
class Analysis:
    source: str
    rc: an.RepresentativeCycle
    rigid: an.CycleFit
    compliant: an.CycleFit
    response: an.ResponsePoints
    response_fit: an.ResponseFit
    sweep: bool
    nominal: dict[str, Any]
    target_rpm: float | None = None
    input_warnings: list[str] = field(default_factory=list)
    K_Eff_start: tuple[float, str] = (paper.K_EFF_CHAIN, "assumed")   # (N m/rad, source)

    @property
    def warnings(self) -> list[str]:
        """What the caller should know: samples left out of the recording, a target
        cadence no cycle run came near."""
        out = list(self.input_warnings)
        k, source = self.K_Eff_start
        if source == "assumed":
            out.append(f"no K_Eff measured or configured for this rig: the compliant fit "
                       f"starts from the paper's chain, {k:g} N·m/rad (run `ergorig "
                       "calibrate stiffness` to measure it)")
        got = self.rc.cadence_rpm
        if self.target_rpm is not None and abs(got - self.target_rpm) > \
                TARGET_TOLERANCE * self.target_rpm:
            out.append(f"target cadence {self.target_rpm:g} rpm: the closest run of cycles is "
                       f"at {got:.1f} rpm (the recording's cycles span "
                       f"{min(c.cadence_rpm for c in self.rc.all_cycles):.1f}–"
                       f"{max(c.cadence_rpm for c in self.rc.all_cycles):.1f} rpm)")
        return out

    @property
    def phase_inverted(self) -> bool:
        """True when the rigid model's residual is anti-correlated with the measured one."""
        return bool(np.corrcoef(self.rigid.residual, self.rc.residual_smooth)[0, 1] < 0)

    def to_dict(self) -> dict[str, Any]:
        rc, cp, rf = self.rc, self.compliant.params, self.response_fit
        sel = rc.cycles
        return {
            "source": self.source,
            "cadence_rpm": rc.cadence_rpm,
            "selected_cycles": {"count": len(sel), "first_k": sel[0].k, "last_k": sel[-1].k,
                                "t_start_s": sel[0].t0, "t_end_s": sel[-1].t1,
                                "cadences_rpm": [c.cadence_rpm for c in sel],
                                "available": len(rc.all_cycles)},
            "smoothing": {"torque_harmonics": 10, "torque_power": rc.torque_power,
                          "residual_harmonics": 4, "residual_power": rc.residual_power,
                          "smoothing_rms_deg": rc.smoothing_rms_deg,
                          # over the cycles averaged (the paper's 72–88 %; docs/analysis.md)
                          "residual_power_cycles": rc.residual_power_cycles,
                          "torque_power_cycles": rc.torque_power_cycles},
            "curves": {
                "crank_angle_deg": (rc.tau * 360.0).tolist(),
                "torque_Nm": rc.torque_smooth.tolist(),
                "residual_deg": (rc.residual_smooth * RAD2DEG).tolist(),
                "rigid_residual_deg": (self.rigid.residual * RAD2DEG).tolist(),
                "compliant_residual_deg": (self.compliant.residual * RAD2DEG).tolist(),
            },
            "models": {
                "rigid": {"rms_deg": self.rigid.rms_deg, "rms_raw_deg": self.rigid.rms_raw_deg,
                          "torque_change_rms_Nm": self.rigid.torque_change_rms,
                          "phase_inverted": self.phase_inverted,
                          "params": {"I_Eff": self.rigid.params.I_Eff,
                                     "T_Eff": self.rigid.params.T_Eff}},
                "compliant": {"rms_deg": self.compliant.rms_deg,
                              "rms_raw_deg": self.compliant.rms_raw_deg,
                              "torque_change_rms_Nm": self.compliant.torque_change_rms,
                              "params": {"I_Eff": cp.I_Eff, "K_Eff": cp.K_Eff, "C_Eff": cp.C_Eff,
                                         "I_Crk": cp.I_Crk, "T_Eff": self.compliant.params.T_Eff},
                              "stderr": rf.stderr,
                              "transition_rpm": transition_rpm(cp.K_Eff, cp.I_Eff),
                              "K_Eff_start": {"value": self.K_Eff_start[0],
                                              "source": self.K_Eff_start[1]}},
            },
            "bode": {
                "source": "cadence sweep" if self.sweep else "harmonics of the averaged cycle",
                "points": {"cadence_rpm": self.response.cadence_rpm.tolist(),
                           "harmonic": self.response.harmonic.tolist(),
                           "omega_rad_s": self.response.omega.tolist(),
                           "gain_db": self.response.gain_db.tolist(),
                           "phase_deg": self.response.phase_deg.tolist()},
                "fit": {"params": {"I_Eff": cp.I_Eff, "K_Eff": cp.K_Eff, "C_Eff": cp.C_Eff},
                        "stderr": rf.stderr, "n_points": rf.n_points,
                        "rms_error_deg_per_Nm": rf.rms_error},
            },
            "nominal": self.nominal,
            "warnings": self.warnings,
        }


def analyze(rec: Recording, target_rpm: float | None = None, torque_budget: float = 1.0,
            cycles_per_point: int = 3) -> Analysis:
    """Fit the rigid and compliant models to a recording."""
    if torque_budget < 0:
        raise ConfigError(f"torque_budget {torque_budget:g} N·m: expected 0 or more")
    if target_rpm is not None and not target_rpm > 0:
        raise ConfigError(f"target cadence {target_rpm:g} rpm: expected above 0")
    check_torque_scale(rec)
    nom = rec.nominal
    rc = an.representative_cycle(rec, target_rpm)
    rigid = an.fit_cycle(rc, DriveParams.from_total(nom.I_Eff, nom.I_Crk), torque_budget)
    cad = np.array([c.cadence_rpm for c in rc.all_cycles])
    sweep = bool(np.ptp(cad) >= SWEEP_SPREAD_RPM)
    pts = an.cycle_harmonics(rc, (2, 4, 6))
    free: tuple[str, ...] = ("K_Eff", "C_Eff")
    if sweep:
        pts = an.sweep_points(rec, cycles_per_point)
        free = ("I_Eff", "K_Eff", "C_Eff")
    # The compliant fit starts from the recording's K_Eff (measured by the stiffness
    # step, or configured); without one it says it starts from the paper's chain.
    k_source: str
    if nom.K_Eff:
        k0, k_source = nom.K_Eff, nom.K_Eff_source or "configured"
    else:
        k0, k_source = paper.K_EFF_CHAIN, "assumed"
    c0 = nom.C_Eff if nom.C_Eff is not None else 1.0
    p0 = DriveParams.from_total(nom.I_Eff, nom.I_Crk, K_Eff=k0, C_Eff=c0)
    rf = an.fit_frequency_response(pts, p0, free)
    if sweep:
        # Take out what the extraction adds beyond the model's response (see
        # sweep_points); twice, each time with the model just fitted.
        for _ in range(SWEEP_REFINEMENTS):
            pts = an.sweep_points(rec, cycles_per_point, model=rf.params)
            rf = an.fit_frequency_response(pts, rf.params, free)
    comp = an.fit_cycle(rc, rf.params, torque_budget)
    return Analysis(source=rec.source, rc=rc, rigid=rigid, compliant=comp, response=pts,
                    response_fit=rf, sweep=sweep, nominal=nom.model_dump(), target_rpm=target_rpm,
                    input_warnings=rec.warnings, K_Eff_start=(k0, k_source))


def model_bode_curves(a: Analysis, rpm: np.ndarray) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """Gain/phase of the rigid (nominal) and fitted compliant models at the 2nd harmonic."""
    from pipeline.transfer import bode

    cp = a.compliant.params
    return {
        "rigid": bode(DriveParams.from_total(a.rigid.params.I_Eff, cp.I_Crk), rpm),
        "compliant": bode(cp, rpm),
    }

