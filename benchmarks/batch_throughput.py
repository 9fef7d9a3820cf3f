"""What the batch service gives and costs, side by side on one machine.

``python -m benchmarks.batch_throughput [--recordings N] [--seed S]``: records N
seeded concealed-effect sessions on the virtual rig (compliance, and compliance
with other effects, drawn from the seed), then discovers all of them

1. directly, one after another in this process: single-process (``discover``
   with its fits in series: the work itself), and as ``ergorig discover`` runs,
   with its pool of 2 processes;
2. with ``ergorig batch discover`` on a local cluster of 1 worker, and of 2;
3. on 1 worker whose task runs discovery's own process pool (2 processes; Dask's
   workers made non-daemonic so that they may start children), against 2 workers
   running discovery single-process: the nested pools the issue asked about.

Prints recordings per minute, each configuration's wall time and the overhead
per task (batch with 1 worker, less the direct runs, per recording).
docs/batch.md quotes it.
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path
from typing import Any

from batch import run_batch
from batch.run import dask_client
from contract.pools import one_blas_thread
from pipeline.discovery import discover
from pipeline.recording import read_mcap
from rig.virtual import demo_scenario, record_scenario

MIXES = ("drivetrain_compliance", "drivetrain_compliance+sensor_delay",
         "drivetrain_compliance+speed_dependent_resistance", "drivetrain_compliance")


def _with_pool(path: str) -> float:
    """One discovery with discovery's own pool inside the task."""
    from discovery_service.parallel import fit_in_processes

    t = time.perf_counter()
    with one_blas_thread():
        discover(read_mcap(Path(path)), fit_all=fit_in_processes(2))
    return time.perf_counter() - t


def _serial(path: str) -> float:
    t = time.perf_counter()
    with one_blas_thread():
        discover(read_mcap(Path(path)))
    return time.perf_counter() - t


def _on_cluster(fn: Any, paths: list[str], workers: int, daemon: bool) -> float:
    import dask

    with dask.config.set({"distributed.worker.daemon": daemon}), \
            dask_client(None, workers) as client:
        t = time.perf_counter()
        client.gather([client.submit(fn, p, pure=False) for p in paths])
        return time.perf_counter() - t


def main() -> None:
    ap = argparse.ArgumentParser(prog="python -m benchmarks.batch_throughput")
    ap.add_argument("--recordings", type=int, default=8)
    ap.add_argument("--seed", type=int, default=11)
    a = ap.parse_args()
    with tempfile.TemporaryDirectory(prefix="ergorig-batch-bench-") as d:
        root = Path(d)
        paths = []
        for i in range(a.recordings):
            sc = demo_scenario(MIXES[i % len(MIXES)], a.seed + i)
            sub = root / "archive" / f"r{i:02d}"
            sub.mkdir(parents=True)
            paths.append(str(record_scenario(sc, sub)))
        n = len(paths)
        direct = [_serial(p) for p in paths]
        # What `ergorig discover REC` does, one recording after another: its own pool.
        pooled = [_with_pool(p) for p in paths]
        out: dict[str, Any] = {"recordings": n, "direct_s": sum(direct),
                               "direct_each_s": direct, "direct_pool_s": sum(pooled)}
        for w in (1, 2):
            t = time.perf_counter()
            s = run_batch([str(root / "archive")], "discover", root / f"res{w}", workers=w)
            wall = time.perf_counter() - t
            assert s["done"] == n, s
            out[f"batch_{w}_workers_s"] = wall
            out[f"batch_{w}_workers_per_min"] = 60 * n / wall
        out["overhead_per_task_s"] = (out["batch_1_workers_s"] - out["direct_s"]) / n
        out["nested_pool_1_worker_s"] = _on_cluster(_with_pool, paths, 1, daemon=False)
        out["single_process_2_workers_s"] = _on_cluster(_serial, paths, 2, daemon=True)
    print(json.dumps(out, indent=2))
    print(f"{n} recordings: direct {out['direct_s']:.0f} s "
          f"({60 * n / out['direct_s']:.1f}/min), with discover's pool "
          f"{out['direct_pool_s']:.0f} s ({60 * n / out['direct_pool_s']:.1f}/min); batch 1 worker "
          f"{out['batch_1_workers_s']:.0f} s ({out['batch_1_workers_per_min']:.1f}/min), "
          f"2 workers {out['batch_2_workers_s']:.0f} s "
          f"({out['batch_2_workers_per_min']:.1f}/min); overhead "
          f"{out['overhead_per_task_s']:.2f} s a task; nested pool on 1 worker "
          f"{out['nested_pool_1_worker_s']:.0f} s vs 2 single-process workers "
          f"{out['single_process_2_workers_s']:.0f} s")


if __name__ == "__main__":
    main()
