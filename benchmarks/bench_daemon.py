"""The daemon's benchmark, as a script or under pytest-benchmark.

As a script it is ``ergorig bench`` (same arguments, same table, same JSON)::

    .venv/bin/python -m benchmarks.bench_daemon [--seconds 20] [--rounds 3] [--json]

Under pytest-benchmark (``make bench-pytest``), each phase is a benchmark
with its figures in ``extra_info``, so ``--benchmark-json`` and
``--benchmark-compare`` keep a history across commits::

    .venv/bin/python -m pytest benchmarks/bench_daemon.py -n 0 --benchmark-only

Nothing here asserts on timing: a shared machine's figures vary by 1.5×
from one hour to the next (docs/performance.md).  The benchmarks assert
only that the phases did their work (every sample arrived, every frame was
replayed).
"""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Any

import pytest

from harness import bench

try:
    import pytest_benchmark  # noqa: F401  (the plugin provides the ``benchmark`` fixture)
except ImportError:
    _HAVE_PLUGIN = False
else:
    _HAVE_PLUGIN = True
pytestmark = pytest.mark.skipif(not _HAVE_PLUGIN,
                                reason="needs pytest-benchmark (make bench-pytest installs it)")


@pytest.fixture(scope="module")
def replay_input(tmp_path_factory: pytest.TempPathFactory) -> tuple[Any, ...]:
    wd = tmp_path_factory.mktemp("replay")
    _, frames, cal = bench.replay_log(60.0, wd)
    return wd, frames, cal


def test_replay_60_s_log(benchmark: Any, replay_input: tuple[Any, ...]) -> None:
    wd, frames, cal = replay_input
    runs: list[dict[str, Any]] = []

    def one() -> None:
        runs.append(bench.replay_once(frames, cal, wd / f"run{len(runs)}"))

    benchmark.pedantic(one, rounds=3, iterations=1)
    factors = [60.0 / r["wall_s"] for r in runs]
    benchmark.extra_info["replay_realtime_factor_runs"] = factors
    assert all(r["summary"]["samples"] == 60000 for r in runs)


def test_simulator_one_second(benchmark: Any) -> None:
    from rig.virtual import load_sim_config
    from sim_hw.rig import VirtualRig

    rig = VirtualRig(load_sim_config(None, {"rig_id": bench.RIG}), keep_truth=False)
    frames = benchmark.pedantic(lambda: rig.step_block(1000), rounds=10, iterations=1)
    benchmark.extra_info["sim_realtime_factor"] = 1.0 / benchmark.stats.stats.mean
    assert len(frames) >= 3000


@pytest.mark.parametrize("kind", ["ours", "naive", "floor"])
def test_live_phase(benchmark: Any, kind: str, tmp_path: Path) -> None:
    out = benchmark.pedantic(bench.live_phase, args=(kind, 6.0, 2.0, 1, tmp_path, lambda s: None),
                             rounds=1, iterations=1)
    benchmark.extra_info.update({k: out[k] for k in ("cpu_fraction", "latency_p50_ms",
                                                     "latency_p99_ms", "threads")
                                 if k in out})
    assert out["samples"] >= 7000            # 8 s at 1 kHz, all of it through the daemon
    if kind == "ours":
        assert out["lost_samples"] == 0


def main(argv: list[str] | None = None) -> int:
    from ergorig.main import main as ergorig_main

    return ergorig_main(["bench", *(sys.argv[1:] if argv is None else argv)])


if __name__ == "__main__":
    sys.exit(main())
