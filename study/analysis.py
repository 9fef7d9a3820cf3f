"""A study's analysis: every trial on Dask, then the study (the paper's way).

Part of the study service.  The trials go through the batch service
(:func:`batch.run_batch`, kind ``trial``): one Dask task each, on a local
cluster by default or at a distributed scheduler's address, with its results
table when a folder is given (a rerun into it analyses only what is new).
The science is :mod:`pipeline.study`, pure and per recording.
"""

from __future__ import annotations

import json
import tempfile
from collections.abc import Callable
from contextlib import nullcontext
from pathlib import Path
from typing import Any

from batch import run_batch
from batch.table import read_result
from contract.errors import InputDataError
from pipeline.study import aggregate


def analyze_study(study_dir: Path, *, workers: int | None = None, scheduler: str | None = None,
                  progress: Callable[[int, int, str], None] | None = None,
                  results: Path | None = None) -> dict[str, Any]:
    """Every trial under ``study_dir`` (Dask: local processes by default, or a
    Dask distributed scheduler's address), then the study.  ``results``: the
    batch's results folder (its table, journal and each trial's JSON); without
    it they go to a temporary folder, removed after."""
    paths = sorted(str(p) for p in Path(study_dir).rglob("*.mcap") if not p.name.startswith("."))
    if not paths:
        raise InputDataError(f"{study_dir}: no .mcap recordings found")

    def said(st: Any) -> None:
        if progress is not None and st.last is not None:
            progress(st.finished, st.total - st.skipped, st.last["source"])

    with (nullcontext(str(results)) if results is not None
          else tempfile.TemporaryDirectory(prefix="ergorig-study-")) as folder:
        run = run_batch(paths, "trial", Path(folder), scheduler=scheduler, workers=workers,
                        progress=said)
        trials = []
        for p, row in run["by_source"].items():
            if row["status"] == "done":
                trials.append(read_result(row) | {"file": p})
            else:
                trials.append({"file": p, "ok": False, "reason": row["error"]})
    # Conditions at the same cadence: the heaviest configuration against the lightest.
    by_cad: dict[float, dict[str, float]] = {}
    for r in trials:
        if r.get("ok"):
            by_cad.setdefault(round(r["cadence_rpm"] / 5) * 5, {})[r["condition"]] = \
                r["inertia_kgm2"]
    pairs = []
    for cad in sorted(by_cad):
        cs = by_cad[cad]
        if len(cs) >= 2:
            pairs.append((max(cs, key=cs.__getitem__), min(cs, key=cs.__getitem__)))
    out = aggregate(trials, pairs)
    # Trials that failed the quality check on the spot (session.json), with the reason.
    qf = []
    for sj in Path(study_dir).rglob("session.json"):
        for t in json.loads(sj.read_text(encoding="utf-8")).get("trials", []):
            if not t.get("accepted"):
                qf.append({"file": t["file"], "reason": "; ".join(t.get("quality", []))})
    out["failed"] = out["failed"] + qf
    out["per_trial"] = [{k: r.get(k) for k in ("file", "subject", "condition", "trial", "ok",
                                                "cadence_rpm", "rigid_rms_deg",
                                                "compliant_rms_deg", "K_Eff", "reason")}
                        for r in trials]
    out["findings"] = findings(out)
    if results is not None:
        out["results"] = run["parquet"]
    return out


def findings(out: dict[str, Any]) -> list[dict[str, Any]]:
    """The paper's qualitative findings, checked on this study."""
    res = []
    conds = out["conditions"]
    for comp in out["comparisons"]:
        res.append({"finding": f"{comp['a']} and {comp['b']} differ in crank-angle residual "
                               "(the paper: 0.63° at 60 rpm, 0.80° at 75 rpm)",
                    "passed": comp["rms_difference_deg"] > 0.3,
                    "detail": f"{comp['rms_difference_deg']:.2f}° rms (mean over subjects "
                              f"{comp['per_subject_mean_deg']:.2f}°)"})
        a = conds[comp["a"]]
        res.append({"finding": f"{comp['a']} (high inertia) needs the compliant model: it "
                               "fits better than the noncompliant one",
                    "passed": a["compliant_rms_deg"][0] < a["rigid_rms_deg"][0],
                    "detail": f"compliant {a['compliant_rms_deg'][0]:.3f}° vs noncompliant "
                              f"{a['rigid_rms_deg'][0]:.3f}°"})
    return res
