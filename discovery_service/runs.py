"""``ergorig discover`` composition: run discovery on a file, or on a
concealed-effect recording made by the virtual rig (``--demo``)."""

from __future__ import annotations

import tempfile
from pathlib import Path
from typing import Any

from contract.pools import one_blas_thread
from discovery_service.parallel import fit_in_processes
from pipeline.discovery import Discovery, discover
from pipeline.recording import read, read_mcap
from rig.virtual import Scenario, demo_scenario, record_scenario


def run_file(path: str, sidecar: str | None, progress: Any = None) -> Discovery:
    with one_blas_thread():
        return discover(read(path, sidecar), progress=progress, fit_all=fit_in_processes())


def run_demo(effect: str, seed: int, out_dir: Path | None, progress: Any = None
             ) -> tuple[Discovery, Scenario, Path]:
    sc = demo_scenario(effect, seed)
    d = out_dir or Path(tempfile.mkdtemp(prefix="ergorig-discover-"))
    if progress:
        progress(f"recording a {sc.seconds:.0f} s virtual-rig session hiding: {sc.name}")
    path = record_scenario(sc, d)
    with one_blas_thread():
        found = discover(read_mcap(path), progress=progress, fit_all=fit_in_processes())
    return found, sc, path


