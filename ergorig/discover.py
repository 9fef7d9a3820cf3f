"""``ergorig discover`` composition: run discovery on a file, or on a
concealed-effect recording made by the virtual rig (``--demo``)."""

from __future__ import annotations

import tempfile
from pathlib import Path
from typing import Any

from ergorig.parallel import fit_in_processes
from ergorig.virtual_rig import load_sim_config, record_simulation
from pipeline.discovery import Discovery, discover
from pipeline.recording import read, read_mcap
from sim_hw.concealed import Scenario, scenario


def record_scenario(sc: Scenario, out_dir: Path) -> Path:
    sim = load_sim_config(None, sc.sim)
    return record_simulation(sim, out_dir, sc.seconds, nominal=sc.nominal, condition=sc.name)


def run_file(path: str, sidecar: str | None, progress: Any = None) -> Discovery:
    return discover(read(path, sidecar), progress=progress, fit_all=fit_in_processes())


def run_demo(effect: str, seed: int, out_dir: Path | None, progress: Any = None
             ) -> tuple[Discovery, Scenario, Path]:
    effects: tuple[str, ...] | str = () if effect == "none" else tuple(effect.split("+"))
    if effect == "outside":
        effects = "outside"
    sc = scenario(effects, seed)
    d = out_dir or Path(tempfile.mkdtemp(prefix="ergorig-discover-"))
    if progress:
        progress(f"recording a {sc.seconds:.0f} s virtual-rig session hiding: {sc.name}")
    path = record_scenario(sc, d)
    return discover(read_mcap(path), progress=progress, fit_all=fit_in_processes()), sc, path
