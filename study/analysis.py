"""A study's analysis: every trial in parallel, then the study (the paper's way).

Part of the study service.  The trials run in Dask worker processes (local by
default, or a distributed scheduler's address); the science is
:mod:`pipeline.study`, pure and per recording.
"""

from __future__ import annotations

import json
import os
from collections.abc import Callable
from pathlib import Path
from typing import Any

from contract.errors import InputDataError


def analyze_study(study_dir: Path, *, workers: int | None = None, scheduler: str | None = None,
                  progress: Callable[[int, int, str], None] | None = None) -> dict[str, Any]:
    """Every trial under ``study_dir``, in parallel (Dask: local processes by
    default, or a Dask distributed scheduler's address), then the study."""
    import dask
    from dask.callbacks import Callback

    from pipeline.study import aggregate, trial

    paths = sorted(str(p) for p in Path(study_dir).rglob("*.mcap") if not p.name.startswith("."))
    if not paths:
        raise InputDataError(f"{study_dir}: no .mcap recordings found")
    tasks = [dask.delayed(trial)(p, dask_key_name=f"trial-{i}") for i, p in enumerate(paths)]
    done = [0]

    class _Progress(Callback):
        def _posttask(self, key: Any, result: Any, dsk: Any, state: Any, worker_id: Any) -> None:
            done[0] += 1
            if progress is not None:
                progress(done[0], len(paths), str(result.get("file", key)))

    if scheduler:
        from distributed import Client

        with Client(scheduler) as client:
            futs = client.compute(tasks)
            results = []
            for i, f in enumerate(futs):
                results.append(f.result())
                if progress is not None:
                    progress(i + 1, len(paths), results[-1]["file"])
    else:
        import multiprocessing as mp
        from functools import partial

        from dask.multiprocessing import initialize_worker_process

        from contract.pools import process_pool

        # Our pool, not Dask's own: stopped by Ctrl-C, it terminates the workers at
        # once (Dask's waited for every trial already queued), and one trial per
        # dispatch so that each is reported as it ends.
        n = workers or os.cpu_count() or 2
        with process_pool(n, mp.get_context("spawn"),
                          partial(initialize_worker_process, user_initializer=None)) as pool, \
                _Progress():
            results = list(dask.compute(*tasks, scheduler="processes", pool=pool,
                                        chunksize=1))
    # Conditions at the same cadence: the heaviest configuration against the lightest.
    by_cad: dict[float, dict[str, float]] = {}
    for r in results:
        if r.get("ok"):
            by_cad.setdefault(round(r["cadence_rpm"] / 5) * 5, {})[r["condition"]] = \
                r["inertia_kgm2"]
    pairs = []
    for cad in sorted(by_cad):
        cs = by_cad[cad]
        if len(cs) >= 2:
            pairs.append((max(cs, key=cs.__getitem__), min(cs, key=cs.__getitem__)))
    out = aggregate(results, pairs)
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
                        for r in results]
    out["findings"] = findings(out)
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
