"""One recording, one task: what a Dask worker runs, and the row it gives back.

A :class:`Job` names the recording by its path (the workers share the
client's file system) or carries its bytes (they do not: the worker writes
them to a temporary folder and reads them there).  :func:`run_job` never
raises for a bad recording: it returns a row whose status says what happened:

- ``done``: the analysis or discovery ran; the row holds its main figures and
  the result is the full JSON (what ``ergorig analyze|discover --json`` prints);
- ``refused``: the recording or its sidecar was not accepted as input (what
  exits 2 on the command line), with the reason;
- ``failed``: the work itself broke (exit 1 or 3 on the command line, or an
  error the code did not expect), with the error text.

A worker lost mid-task raises nothing here: Dask gives the task to another
worker (:mod:`batch.run`).  Discovery runs in the worker's own process, with
BLAS on one thread: the cluster's workers are the parallelism, and nested
process pools on the same cores cost more than they give (docs/batch.md).
"""

from __future__ import annotations

import json
import os
import socket
import tempfile
import time
from collections.abc import Callable
from contextlib import nullcontext
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from contract.errors import CalibrationError, ConfigError, InputDataError, ProtocolError
from contract.pools import one_blas_thread

KINDS = ("analyze", "discover", "trial")
# What exits 2 on the command line: the recording or its sidecar is refused.
REFUSED = (InputDataError, ConfigError, CalibrationError, ProtocolError)


@dataclass(frozen=True)
class Job:
    """``source``: the recording's path as the client resolved it.  ``payload``:
    file name → bytes (the recording, and an interchange CSV's sidecar) when the
    workers do not share the client's file system; ``None`` when they do."""

    source: str
    digest: str
    kind: str
    options: dict[str, Any] = field(default_factory=dict)
    payload: dict[str, bytes] | None = None
    sidecar: str | None = None


def _analyze(path: Path, sidecar: Path | None, opts: dict[str, Any]
             ) -> tuple[dict[str, Any], dict[str, Any]]:
    from pipeline.analyze import analyze
    from pipeline.recording import read

    out = analyze(read(path, sidecar), opts.get("target_cadence"),
                  opts.get("torque_budget", 1.0)).to_dict()
    r, c = out["models"]["rigid"], out["models"]["compliant"]
    return out, {"cadence_rpm": out["cadence_rpm"], "rigid_rms_deg": r["rms_deg"],
                 "compliant_rms_deg": c["rms_deg"], "I_Eff": r["params"]["I_Eff"],
                 "T_Eff": r["params"]["T_Eff"], "K_Eff": c["params"]["K_Eff"],
                 "C_Eff": c["params"]["C_Eff"], "transition_rpm": c["transition_rpm"],
                 "warnings": len(out["warnings"])}


def _discover(path: Path, sidecar: Path | None, opts: dict[str, Any]
              ) -> tuple[dict[str, Any], dict[str, Any]]:
    from pipeline.discovery import discover
    from pipeline.recording import read

    out = discover(read(path, sidecar)).to_dict()
    effects = out["effects"]
    return out, {"rms_before_deg": out["rms_before_deg"], "rms_after_deg": out["rms_after_deg"],
                 "noise_floor_deg": out["noise_floor_deg"],
                 "residual_explained": bool(out["residual_explained"]),
                 "effects": "+".join(e["name"] for e in effects),
                 "effect_params": json.dumps({e["name"]: e["params"] for e in effects},
                                             sort_keys=True),
                 "warnings": len(out["warnings"])}


def _trial(path: Path, sidecar: Path | None, opts: dict[str, Any]
           ) -> tuple[dict[str, Any], dict[str, Any]]:
    """A study's trial (:func:`pipeline.study.trial`): its cycle on the common grid."""
    from pipeline.study import trial

    out = trial(str(path))
    return out, {k: out.get(k) for k in ("cadence_rpm", "rigid_rms_deg", "compliant_rms_deg",
                                          "K_Eff", "subject", "condition", "trial")}


WORK: dict[str, Callable[[Path, Path | None, dict[str, Any]],
                         tuple[dict[str, Any], dict[str, Any]]]] = {
    "analyze": _analyze, "discover": _discover, "trial": _trial}


def run_job(job: Job) -> dict[str, Any]:
    """``{"row": …, "result": …}``: the table's row, and the full JSON (``None``
    unless done).  Never raises for what the recording is."""
    t0 = time.perf_counter()
    row: dict[str, Any] = {"status": "done", "error": None}
    result: dict[str, Any] | None = None
    with (tempfile.TemporaryDirectory(prefix="ergorig-batch-") if job.payload is not None
          else nullcontext(None)) as tmp:
        if job.payload is not None:
            assert tmp is not None
            for name, data in job.payload.items():
                (Path(tmp) / name).write_bytes(data)
            path = Path(tmp) / Path(job.source).name
            sidecar = Path(tmp) / Path(job.sidecar).name if job.sidecar else None
        else:
            path = Path(job.source)
            sidecar = Path(job.sidecar) if job.sidecar else None
        try:
            with one_blas_thread():
                result, figures = WORK[job.kind](path, sidecar, job.options)
            row.update(figures)
        except REFUSED as e:
            row.update(status="refused", error=_text(e, tmp, job.source))
        except Exception as e:          # the batch goes on: the row says what broke
            row.update(status="failed", error=f"{type(e).__name__}: "
                                              f"{_text(e, tmp, job.source)}")
    row.update(elapsed_s=time.perf_counter() - t0, version=_version(),
               worker=f"{socket.gethostname()}:{os.getpid()}")
    return {"row": row, "result": result}


def _version() -> str:
    """The worker's ergorig version: a cluster's workers may run another install."""
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version("ergorig")
    except PackageNotFoundError:
        return "unknown"


def _text(e: BaseException, tmp: str | None, source: str) -> str:
    """The error's text, naming the recording as the user gave it (not the
    worker's temporary copy)."""
    s = str(e)
    if tmp:
        s = s.replace(str(Path(tmp) / Path(source).name), source).replace(tmp, str(Path(source).parent))
    return s
