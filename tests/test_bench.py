"""The benchmark's bookkeeping (never its timings: those live in ``ergorig bench``)."""

from __future__ import annotations

import subprocess
import sys

import pytest

from harness.bench import combine_rounds


def _round(cpu: float, p99: float, lost: int, mx: float) -> dict:
    return {"kind": "ours", "transport": "python-can virtual (in-process)", "cpu_fraction": cpu,
            "threads": {"MainThread": cpu / 2}, "latency_p50_ms": p99 / 5,
            "latency_p99_ms": p99, "latency_max_ms": mx, "lost_samples": lost,
            "samples": 1000, "sim_late_ms_max": mx / 2}


def test_a_phase_is_its_median_round_and_losses_add_up():
    rounds = [_round(0.30, 9.0, 0, 40.0), _round(0.15, 1.5, 2, 3.0), _round(0.17, 1.9, 0, 5.0)]
    out = combine_rounds(rounds)
    assert out["cpu_fraction"] == 0.17                 # one busy round does not decide it
    assert out["threads"] == {"MainThread": 0.085}     # the threads of the median round
    assert out["latency_p99_ms"] == 1.9
    assert out["latency_max_ms"] == 40.0               # a maximum stays the maximum
    assert out["lost_samples"] == 2 and out["samples"] == 3000
    assert out["rounds"] == rounds


@pytest.mark.parametrize("argv, says", [
    (["bench", "--rounds", "0"], "argument --rounds: expected an integer of 1 or more, got '0'"),
    (["bench", "--seconds", "-1"], "argument --seconds: expected a number above 0, got '-1'"),
    (["virtual-rig", "--duration", "nan"],
     "argument --duration: expected a number above 0, got 'nan'"),
])
def test_out_of_range_numbers_are_usage_errors(argv, says):
    p = subprocess.run([sys.executable, "-m", "ergorig.main", *argv],
                       capture_output=True, text=True, timeout=60)
    assert p.returncode == 2
    assert says in p.stderr
