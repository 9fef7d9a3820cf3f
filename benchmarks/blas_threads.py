"""What BLAS threads cost discovery's fits, side by side.

``python -m benchmarks.blas_threads [--seed S] [--rounds N]``: records the seeded
compliance + delay + speed scenario, fits its compliance, and then times one
discovery step (the other candidates fitted beside it, ``fit_in_processes``) with
BLAS left at its default threads and limited to one, alternating ``--rounds`` times
so that both see the same machine.  Also one ``discover`` of the recording each way.
Prints seconds and the ratio; docs/performance.md quotes it.
"""

from __future__ import annotations

import argparse
import contextlib
import statistics
import tempfile
import time
from pathlib import Path

from contract.pools import one_blas_thread
from discovery_service.parallel import fit_in_processes
from pipeline.discovery import data as dd
from pipeline.discovery import discover
from pipeline.discovery.fitting import fit
from pipeline.discovery.models import Spec
from pipeline.recording import read_mcap
from rig.virtual import record_scenario
from sim_hw.concealed import scenario

CANDIDATES = ("freewheel_decoupling", "speed_dependent_resistance", "inertia_error",
              "sensor_delay", "sensor_lowpass")


def _blas(limited: bool) -> contextlib.AbstractContextManager[object]:
    return one_blas_thread() if limited else contextlib.nullcontext()


def main() -> None:
    ap = argparse.ArgumentParser(prog="python -m benchmarks.blas_threads")
    ap.add_argument("--seed", type=int, default=980)
    ap.add_argument("--rounds", type=int, default=3)
    a = ap.parse_args()
    sc = scenario(("drivetrain_compliance", "sensor_delay", "speed_dependent_resistance"),
                  a.seed)
    with tempfile.TemporaryDirectory() as d:
        rec = read_mcap(record_scenario(sc, Path(d)))
    b = dd.wiener_smoothed(dd.build(rec))
    n = rec.nominal
    base = fit(Spec({"I_Eff": n.I_Eff, "I_Crk": n.I_Crk, "T_Eff": n.T_Eff,
                     "K_Eff": float("inf"), "C_Eff": 0.0}).with_effect("drivetrain_compliance"), b)
    specs = [base.spec.with_effect(c) for c in CANDIDATES]
    fit_all = fit_in_processes()
    unlimited = fit_in_processes(one_thread=False)
    times: dict[bool, list[float]] = {False: [], True: []}
    for _ in range(a.rounds):
        for limited in (False, True):
            with _blas(limited):
                t = time.perf_counter()
                (fit_all if limited else unlimited)(specs, b)
                times[limited].append(time.perf_counter() - t)
    step = {k: statistics.median(v) for k, v in times.items()}
    print(f"one step, {len(specs)} candidates, 2 workers: default threads {step[False]:.2f} s, "
          f"one thread {step[True]:.2f} s, ratio {step[False] / step[True]:.2f}")
    whole = {}
    for limited in (False, True):
        with _blas(limited):
            t = time.perf_counter()
            discover(rec, fit_all=fit_all if limited else unlimited)
            whole[limited] = time.perf_counter() - t
    print(f"discover: default threads {whole[False]:.1f} s, one thread {whole[True]:.1f} s, "
          f"ratio {whole[False] / whole[True]:.2f}")


if __name__ == "__main__":
    main()
