"""The benchmark's bookkeeping (never its timings: those live in ``ergorig bench``)."""

from __future__ import annotations

import subprocess
import sys

import pytest

from ergorig.bench import combine_rounds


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


def test_the_floor_puts_one_sample_per_encoder_frame_and_nothing_else(free_port):
    # The floor bounds naive ÷ ours, so it must do exactly its stated work on the
    # same traffic: every sample out, once, in order, shaped like ours.
    import json
    import threading
    import time

    import can
    import orjson
    import zenoh

    from daq import codec as C
    from daq.config import ZenohConfig
    from daq.publisher import zenoh_config
    from ergorig.bench_naive import FloorLoop
    from ergorig.virtual_rig import load_sim_config
    from sim_hw.rig import VirtualRig

    frames = VirtualRig(load_sim_config(None, {"rig_id": "bench"}), keep_truth=False
                        ).step_block(300)
    n_enc = sum(m.arbitration_id == C.ENCODER for m in frames)
    ep = f"tcp/127.0.0.1:{free_port}"
    got: list[dict] = []
    tx = can.Bus(interface="virtual", channel="floor-test", preserve_timestamps=True)
    rx = can.Bus(interface="virtual", channel="floor-test")
    pub_s = zenoh.open(zenoh_config(ZenohConfig(listen=[ep])))
    sub_s = zenoh.open(zenoh.Config.from_json5(json.dumps({
        "mode": "client", "connect": {"endpoints": [ep]},
        "scouting": {"multicast": {"enabled": False}}})))
    try:
        sub = sub_s.declare_subscriber("ergorig/bench/crank/sample",
                                       lambda s: got.append(orjson.loads(s.payload.to_bytes())))
        loop = FloorLoop(rx, pub_s, "bench")
        stop = threading.Event()
        t = threading.Thread(target=loop.run, args=(stop,))
        t.start()
        probe = pub_s.declare_publisher("ergorig/bench/crank/sample")
        while not probe.matching_status.matching:   # readiness: the subscription arrived
            time.sleep(0.005)
        probe.undeclare()
        for m in frames:
            tx.send(m)
        end = time.monotonic() + 10
        while len(got) < n_enc and time.monotonic() < end:
            time.sleep(0.01)
        stop.set()
        t.join()
        loop.close()
        sub.undeclare()
    finally:
        sub_s.close()
        pub_s.close()
        tx.shutdown()
        rx.shutdown()
    assert loop.frames == len(frames) and loop.samples == n_enc == 300
    assert [g["seq"][0] for g in got] == list(range(300))
    assert set(got[0]) == {"seq", "t", "torque", "angle", "flags", "t_rx"}
