"""Soak with every fault kind at random: no good sample lost, no bad value unflagged.

A virtual-rig session of ``--minutes`` with every kind of fault
(docs/faults.md) injected at random times and rates, its live
``crank/sample`` stream subscribed over Zenoh.  Then, against the
simulator's ground truth, sample by sample:

- a *good* sample (none of its frames hit by a fault) must be on the
  recorded on ``/crank/sample`` unflagged;
- every unflagged value, recorded or live, must equal the truth within
  what the sensors' noise and resolution allow (torque within
  ``TORQUE_TOL_NM``, angle within ``ANGLE_TOL_DEG``, a tenth of a sample's
  travel at 60 rpm, so a sample placed one index off is caught).

Run: ``.venv/bin/python -m benchmarks.fault_soak [--minutes 10] [--seed 1] [--json]``
(``tests/test_fault_soak.py`` runs a short one).  Exit 1 when either rule fails.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import threading
from pathlib import Path
from typing import Any

import numpy as np

from contract import streams as S

TORQUE_TOL_NM = 5.0     # force noise gives ~0.5 N·m rms; a wrong value is far off
ANGLE_TOL_DEG = 0.05    # resolution 0.022°; one sample at 60 rpm is 0.36°

RATE = ("drop", "duplicate", "reorder", "corrupt", "unknown_id", "wrong_dlc", "error_frame",
        "encoder_glitch", "seq_jump", "extended_spoof")
EPISODE = ("burst", "stuck", "saturate", "pot_disconnect", "heartbeat_loss", "seq_reset",
           "clock_jump")


def schedule(seconds: float, seed: int) -> dict[str, Any]:
    """Every fault kind, at random: rates for the per-frame kinds, a few episodes of
    the others spread over the session, and outages."""
    rng = np.random.default_rng(seed)
    nodes = ("encoder", "pedal_r", "pedal_l")
    inject: list[dict[str, Any]] = []
    for kind in RATE:
        f: dict[str, Any] = {"kind": kind, "probability": float(rng.uniform(2e-4, 1.5e-3))}
        if kind == "seq_jump":
            f.update(node=str(rng.choice(nodes)), seq_offset=int(rng.integers(30, 30000)))
        inject.append(f)
    per = max(1, int(seconds / 60))          # episodes of each kind per minute
    # One sensor cannot be stuck and saturated at once: sensor episodes on a channel
    # do not overlap (everything else may).
    busy: dict[str, list[tuple[float, float]]] = {"pedal_r": [], "pedal_l": []}
    for kind in EPISODE:
        n = 1 if kind == "clock_jump" else per + 1
        for at in np.sort(rng.uniform(2.0, seconds - 3.0, n)).tolist():
            f = {"kind": kind, "at_s": round(at, 3)}
            if kind == "burst":
                f["samples"] = int(rng.integers(5, 200))
            elif kind in ("stuck", "saturate", "pot_disconnect", "heartbeat_loss"):
                f["duration_s"] = round(float(rng.uniform(0.2, 1.5)), 3)
                f["channel"] = str(rng.choice(("pedal_r", "pedal_l")))
                f["node"] = str(rng.choice((*nodes, "brake")))
                if kind in ("stuck", "saturate"):
                    span = (f["at_s"] - 0.1, f["at_s"] + f["duration_s"] + 0.1)
                    free = [c for c in busy if all(span[1] < a or span[0] > b
                                                   for a, b in busy[c])]
                    if not free:
                        continue
                    f["channel"] = free[0] if f["channel"] not in free else f["channel"]
                    busy[f["channel"]].append(span)
            elif kind == "seq_reset":
                f["node"] = str(rng.choice(nodes))
            elif kind == "clock_jump":
                f["jump_s"] = float(rng.choice((-3.0, 7.0)))
            inject.append(f)
    outages = [{"at_s": round(at, 3), "duration_s": round(float(rng.uniform(0.1, 2.0)), 3)}
               for at in np.sort(rng.uniform(2.0, seconds - 3.0, per)).tolist()]
    return {"seed": seed, "inject": inject, "outages": outages}


def run(seconds: float, seed: int = 1, workdir: Path | None = None) -> dict[str, Any]:
    import zenoh

    from contract import streams as S
    from daq.config import ZenohConfig
    from daq.publisher import zenoh_config
    from rig.session import free_loopback_port
    from rig.virtual import run_virtual_rig

    faults = schedule(seconds, seed)
    ep = f"tcp/127.0.0.1:{free_loopback_port()}"
    live: dict[int, tuple[float, float | None, int]] = {}
    lock = threading.Lock()
    box: dict[str, Any] = {}

    def on(s: zenoh.Sample) -> None:
        d = json.loads(s.payload.to_bytes())
        with lock:
            for k, tq, a, f in zip(d["seq"], d["torque"], d["angle"], d["flags"], strict=True):
                live[k] = (tq, a, f)

    def started(daemon: Any, stop: Any) -> None:
        conf = ZenohConfig(mode="client", listen=[], connect=[ep])
        while "session" not in box:          # readiness: the daemon's endpoint listens
            try:
                box["session"] = zenoh.open(zenoh_config(conf))
            except zenoh.ZError:
                threading.Event().wait(0.05)
        box["sub"] = box["session"].declare_subscriber(S.CRANK_SAMPLE.key("virtual"), on)

    keep: dict[str, Any] = {}
    with tempfile.TemporaryDirectory(prefix="ergorig-fault-soak-") as tmp:
        d = workdir or Path(tmp)
        try:
            summ = run_virtual_rig(seconds, d, zenoh_listen=[ep], realtime=True,
                                   started=started, keep=keep,
                                   sim_overrides={"faults": faults})
        finally:
            if "sub" in box:
                box["sub"].undeclare()
            if "session" in box:
                box["session"].close()
        mcap = Path(summ["mcap"])
        torque, angle = _channel(mcap, "torque"), _channel(mcap, "angle")
        onset = _stuck_onsets(mcap)
    truth = keep["rig"].truth.arrays()
    affected = keep["runner"].injector.affected
    silent = _silent_samples(faults["outages"], len(truth["t"]))
    t_tq = truth["torque"]
    t_ang = np.degrees(np.mod(truth["theta1"], 2 * np.pi))
    n = len(t_tq)
    lost, bad_rec, bad_live = [], [], []
    blind: set[int] = set()
    for k in range(n):
        rec_t, rec_a = torque.get(k), angle.get(k)
        good = k not in affected and k not in silent
        if good and (rec_t is None or rec_t[1] or rec_t[0] is None or rec_a is None
                     or rec_a[0] is None):
            lost.append(k)
        if rec_t is not None and not rec_t[1] and rec_t[0] is not None \
                and abs(rec_t[0] - t_tq[k]) > TORQUE_TOL_NM:
            if k in onset:
                blind.add(k)
            else:
                bad_rec.append(("torque", k, rec_t[0], float(t_tq[k])))
        if rec_a is not None and not rec_a[1] and rec_a[0] is not None \
                and _adiff(rec_a[0], t_ang[k]) > ANGLE_TOL_DEG:
            bad_rec.append(("angle", k, rec_a[0], float(t_ang[k])))
        lv = live.get(k)
        if lv is not None and not lv[2]:
            if abs(lv[0] - t_tq[k]) > TORQUE_TOL_NM:
                if k in onset:
                    blind.add(k)
                else:
                    bad_live.append(("torque", k, lv[0], float(t_tq[k])))
            if lv[1] is not None and _adiff(lv[1], t_ang[k]) > ANGLE_TOL_DEG:
                bad_live.append(("angle", k, lv[1], float(t_ang[k])))
    c = summ["counters"]
    return {
        "seconds": seconds, "seed": seed, "samples": n, "injected": summ.get("injected", {}),
        "samples_hit": len(affected | silent), "good_samples_lost": len(lost),
        "unflagged_bad_recorded": len(bad_rec), "unflagged_bad_live": len(bad_live),
        "stuck_onset_unflagged": len(blind),
        "live_samples": len(live), "examples": {"lost": lost[:5], "recorded": bad_rec[:5],
                                                "live": bad_live[:5]},
        "counters": {k: c[k] for k in ("seq_outliers", "seq_realigned", "bus_outages",
                                       "timestamp_jumps", "encoder_glitches", "stuck_episodes",
                                       "bad_checksum", "bad_dlc", "dropped_samples",
                                       "incomplete_samples", "late_frames")},
        "faults": faults,
    }


def _channel(mcap: Path, field: str) -> dict[int, tuple[float | None, int]]:
    """One field of ``/crank/sample`` (``torque``, ``angle``) with its flags, by seq."""
    from pipeline.mcap_file import messages

    return {d["seq"]: (d[field], d["flags"]) for _, _, d in messages(mcap, [S.CRANK_SAMPLE.ch])}


def _stuck_onsets(mcap: Path) -> set[int]:
    """Samples that begin a run of identical pedal readings, before the stuck rule
    can tell it from a live channel (the first ``STUCK_SAMPLES - 1``): the one blind
    spot of detecting a stuck sensor by repetition, counted on its own."""
    from daq.validate import STUCK_SAMPLES
    from pipeline.mcap_file import messages

    rows = {d["seq"]: d for _, _, d in messages(mcap, [S.CRANK_SAMPLE.ch])}
    out: set[int] = set()
    for side in ("r", "l"):
        last, run = None, 0
        for k in sorted(rows):
            d = rows[k]
            pair = (d[f"normal_{side}_N"], d[f"tangential_{side}_N"])
            if pair[0] is None or pair[1] is None:
                continue
            run = run + 1 if pair == last else 0
            last = pair
            if 0 < run < STUCK_SAMPLES - 1:      # repeats, but not yet enough to tell
                out.add(k)
    return out


def _adiff(a: float, b: float) -> float:
    return abs((a - b + 180.0) % 360.0 - 180.0)


def _silent_samples(outages: list[dict[str, float]], n: int) -> set[int]:
    # In real time the runner silences blocks of one sample: those at_s ≤ k·dt < end.
    k = np.arange(n)
    t = k * 0.001
    hit = np.zeros(n, dtype=bool)
    for o in outages:
        hit |= (o["at_s"] <= t) & (t < o["at_s"] + o["duration_s"])
    return set(k[hit].tolist())


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--minutes", type=float, default=10.0)
    p.add_argument("--seed", type=int, default=1)
    p.add_argument("--json", action="store_true")
    a = p.parse_args()
    r = run(a.minutes * 60, a.seed)
    if not a.json:
        r.pop("faults")
    print(json.dumps(r, indent=2))
    return 0 if not (r["good_samples_lost"] or r["unflagged_bad_recorded"]
                     or r["unflagged_bad_live"]) else 1


if __name__ == "__main__":
    sys.exit(main())
