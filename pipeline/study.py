"""Study-level analysis (pure): each subject's representative data set per
condition, as the paper built it, averaged across subjects with the spread,
and the paper's comparisons between conditions.

:func:`trial` is the per-recording unit of work (run in parallel by the
caller); :func:`aggregate` combines the results.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np

from contract.errors import InputDataError
from pipeline.analyze import analyze
from pipeline.recording import read_mcap

GRID = 360   # points per cycle on the common crank-angle grid


def _on_grid(tau: np.ndarray, y: np.ndarray) -> list[float]:
    g = np.linspace(0.0, 1.0, GRID, endpoint=False)
    return np.interp(g, tau, y).tolist()


def trial(path: str) -> dict[str, Any]:
    """One recording → its representative cycle on a common grid and both fits.
    Raises :class:`~contract.errors.InputDataError` for a recording that is not a
    usable trial (what analysis refuses, or metadata that does not parse), like any
    other analysis; the caller's table says why."""
    rec = read_mcap(Path(path))
    md = rec.metadata
    try:
        out: dict[str, Any] = {
            "file": path, "study": md.get("study", ""), "subject": md.get("subject", ""),
            "condition": md.get("condition", ""), "trial": int(md.get("trial", "0") or 0),
            "inertia_kgm2": float(md.get("inertia_kgm2", "nan") or "nan")}
        target = float(md["target_cadence_rpm"]) if md.get("target_cadence_rpm") else None
    except ValueError as e:
        raise InputDataError(f"{path}: metadata (trial, inertia_kgm2, target_cadence_rpm): "
                             f"{e}") from None
    a = analyze(rec, target)
    d = a.to_dict()
    rc = a.rc
    out.update(ok=True, cadence_rpm=rc.cadence_rpm,
               residual_deg=_on_grid(rc.tau, np.degrees(rc.residual_smooth)),
               rigid_residual_deg=_on_grid(rc.tau, np.degrees(a.rigid.residual)),
               compliant_residual_deg=_on_grid(rc.tau, np.degrees(a.compliant.residual)),
               torque_Nm=_on_grid(rc.tau, rc.torque_smooth),
               rigid_rms_deg=d["models"]["rigid"]["rms_deg"],
               compliant_rms_deg=d["models"]["compliant"]["rms_deg"],
               K_Eff=d["models"]["compliant"]["params"]["K_Eff"],
               phase_inverted=d["models"]["rigid"]["phase_inverted"])
    return out


def aggregate(trials: list[dict[str, Any]], pairs: list[tuple[str, str]] | None = None
              ) -> dict[str, Any]:
    """Per condition: mean ± sd across subjects (last accepted trial per subject).
    ``pairs``: conditions to compare (rms difference of the mean residuals)."""
    ok = [t for t in trials if t.get("ok")]
    latest: dict[tuple[str, str], dict[str, Any]] = {}
    for t in sorted(ok, key=lambda t: t["trial"]):
        latest[(t["condition"], t["subject"])] = t
    conds: dict[str, dict[str, Any]] = {}
    for (c, _s), t in sorted(latest.items()):
        conds.setdefault(c, {"subjects": [], "residual": [], "torque": [], "rigid": [],
                             "compliant": [], "cadence": [], "K": [], "rigid_curve": [],
                             "compliant_curve": []})
        e = conds[c]
        e["subjects"].append(t["subject"])
        e["residual"].append(t["residual_deg"])
        e["rigid_curve"].append(t.get("rigid_residual_deg", [math.nan] * len(t["residual_deg"])))
        e["compliant_curve"].append(t.get("compliant_residual_deg",
                                          [math.nan] * len(t["residual_deg"])))
        e["torque"].append(t["torque_Nm"])
        e["rigid"].append(t["rigid_rms_deg"])
        e["compliant"].append(t["compliant_rms_deg"])
        e["cadence"].append(t["cadence_rpm"])
        e["K"].append(t["K_Eff"])
    summary: dict[str, Any] = {}
    for c, e in conds.items():
        r = np.array(e["residual"])
        summary[c] = {
            "subjects": e["subjects"], "n": len(e["subjects"]),
            "residual_mean_deg": r.mean(axis=0).tolist(), "residual_sd_deg": r.std(axis=0).tolist(),
            "residual_by_subject_deg": r.tolist(),
            "torque_mean_Nm": np.mean(e["torque"], axis=0).tolist(),
            "rigid_residual_mean_deg": np.mean(e["rigid_curve"], axis=0).tolist(),
            "compliant_residual_mean_deg": np.mean(e["compliant_curve"], axis=0).tolist(),
            "residual_rms_deg": float(np.sqrt(np.mean(r.mean(axis=0) ** 2))),
            "cadence_rpm": float(np.mean(e["cadence"])),
            "rigid_rms_deg": [float(np.mean(e["rigid"])), float(np.std(e["rigid"]))],
            "compliant_rms_deg": [float(np.mean(e["compliant"])), float(np.std(e["compliant"]))],
            "compliant_K_Eff": [float(np.mean(e["K"])), float(np.std(e["K"]))],
        }
    comps = []
    for a, b in pairs or []:
        if a in summary and b in summary:
            d = np.array(summary[a]["residual_mean_deg"]) - np.array(summary[b]["residual_mean_deg"])
            per = [float(np.sqrt(np.mean((np.array(x) - np.array(y)) ** 2)))
                   for s, x in zip(conds[a]["subjects"], conds[a]["residual"], strict=True)
                   for s2, y in zip(conds[b]["subjects"], conds[b]["residual"], strict=True)
                   if s == s2]
            comps.append({"a": a, "b": b, "rms_difference_deg": float(np.sqrt(np.mean(d ** 2))),
                          "per_subject_deg": per,
                          "per_subject_mean_deg": float(np.mean(per)) if per else math.nan})
    failed = [{"file": t["file"], "reason": t["reason"]} for t in trials if not t.get("ok")]
    return {"conditions": summary, "comparisons": comps, "failed": failed,
            "trials": len(trials), "analysed": len(ok)}
