"""Discovery over many seeds: what it names on null, single-effect, paired and
out-of-library recordings, and how often it is wrong.

Run: .venv/bin/python -m benchmarks.discovery_seeds [--seeds N] [--first S] [--case C]
     [--seconds S] [--noise-Nm N] [--rate-hz R] [--json OUT]
Each case is a virtual-rig recording (75 s by default) with a randomised rider,
noise, cadence protocol, inertia and effect parameters (sim_hw.concealed);
``--noise-Nm`` sets the torque noise, ``--rate-hz`` analyses it as a slower DAQ
would have sampled it.
"""

from __future__ import annotations

import argparse
import dataclasses
import itertools
import json
import math
import tempfile
import time
from pathlib import Path

import numpy as np

from contract import paper
from contract.errors import ErgorigError
from contract.pools import one_blas_thread
from discovery_service.parallel import fit_in_processes
from pipeline.discovery import discover
from pipeline.discovery.fitting import NOISE_RATIO
from pipeline.recording import Recording, read_mcap
from rig.virtual import record_scenario
from sim_hw.concealed import IMPOSSIBLE, LIBRARY, OUTSIDE, scenario

TOL = {"K_Eff": ("rel", 0.15), "delay_s": ("abs", 0.002), "I_Eff": ("rel", 0.03),
       "I_Crk": ("rel", 0.30), "gain": ("rel", 0.03), "cutoff_hz": ("rel", 0.10),
       "amplitude_Nm": ("rel", 0.15), "order": ("abs", 0.02),
       "backlash_deg": ("rel", 0.15), "damping_ratio": ("abs", 0.05)}


def param_ok(name: str, got: float, want: float) -> bool:
    kind, tol = TOL[name]
    return abs(got - want) <= (tol * abs(want) if kind == "rel" else tol)


def resistance_ok(p: dict, sc) -> bool:
    rpms = [q["rpm"] for q in sc.sim["rider"]["plan"]] + [q.get("to_rpm") or q["rpm"]
                                                           for q in sc.sim["rider"]["plan"]]
    w = np.linspace(min(rpms), max(rpms), 20) * 2 * np.pi / 60
    true = sc.sim["brake"]["T_Eff"] + sc.truth["c2"] * w ** 2
    got = p["T0"] + p["c1"] * w + p["c2"] * w ** 2
    span = float(true.max() - true.min())
    return bool(np.abs((got - got.mean()) - (true - true.mean())).max() <= max(0.05 * span, 0.3))


def _decimated(rec: Recording, rate_hz: float) -> Recording:
    """Every k-th sample: the recording a DAQ running at ``rate_hz`` would have made
    (sampled, not filtered: the dynamometers and encoder report instants)."""
    k = round(rec.sample_rate_hz / rate_hz)
    if k <= 1:
        return rec
    return dataclasses.replace(rec, t=rec.t[::k], angle=rec.angle[::k], torque=rec.torque[::k],
                               sample_rate_hz=rec.sample_rate_hz / k)


def run_case(effects: tuple[str, ...] | str, seed: int, seconds: float = 75.0,
             noise_Nm: float | None = None, rate_hz: float = 1000.0) -> dict:
    sc = scenario(effects, seed, seconds=seconds)
    if noise_Nm is not None:
        # Torque noise of the two dynamometers' tangential forces on the crank.
        sc.sim["sensors"]["force_noise_N"] = noise_Nm / (paper.CRANK_LENGTH_M * math.sqrt(2))
    with tempfile.TemporaryDirectory() as d:
        path = record_scenario(sc, Path(d))
        t0 = time.perf_counter()
        try:
            with one_blas_thread():
                r = discover(_decimated(read_mcap(path), rate_hz),
                             fit_all=fit_in_processes()).to_dict()
        except ErgorigError as e:
            # A refusal (too few cycles, a recording it cannot analyse) is a row: it names
            # nothing, so it is never a false claim, and never a correct one either.
            return {"case": sc.name, "seed": seed, "seconds": seconds, "noise_Nm": noise_Nm,
                    "rate_hz": rate_hz, "named": [], "truth": sc.truth, "params": {},
                    "explained": False, "correct": False, "refused": str(e),
                    "rms_before": math.nan, "rms_after": math.nan, "noise_floor": math.nan,
                    "discover_s": time.perf_counter() - t0}
        el = time.perf_counter() - t0
    named = [e["name"] for e in r["effects"]]
    outside = isinstance(effects, str) and effects.startswith("outside")
    params_ok = True
    # An inertia error and a torque gain are one signature (T_Eff refitted): naming either
    # is right when it is marked unidentified with the true one as its alternative, and
    # its scale is the true one.
    scale = {"inertia_error", "torque_sensor_gain"}
    expected = sorted(sc.effects)
    both = scale <= set(sc.effects)
    if both:
        # Both hidden: only their product is in the data (the model sees τ/g with g·I),
        # so one of the two, marked confusable, at the product's scale is right.
        expected = sorted([x for x in sc.effects if x not in scale] + ["scale"])
    for found in r["effects"]:
        if both and found["name"] in scale:
            named[named.index(found["name"])] = "scale"
            s_got = found["params"]["I_Eff"] / sc.nominal["I_Eff"] if found["name"] == "inertia_error" \
                else found["params"]["gain"]
            s_true = sc.truth["gain"] * sc.truth["I_Eff"] / sc.nominal["I_Eff"]
            params_ok &= abs(s_got - s_true) <= 0.03 * s_true and bool(found.get("confusable_with"))
            continue
        truth_scale = next((x for x in sc.effects if x in scale), None)
        if found["name"] in scale and truth_scale and truth_scale != found["name"] \
                and truth_scale in found.get("confusable_with", []):
            named[named.index(found["name"])] = truth_scale
            s_got = found["params"]["I_Eff"] / sc.nominal["I_Eff"] if found["name"] == "inertia_error" \
                else found["params"]["gain"]
            s_true = sc.truth["I_Eff"] / sc.nominal["I_Eff"] if truth_scale == "inertia_error" \
                else sc.truth["gain"]
            params_ok &= abs(s_got - s_true) <= 0.03 * s_true
            continue
        lag = {"sensor_delay", "sensor_lowpass"}
        truth_lag = next((x for x in sc.effects if x in lag), None)
        if found["name"] in lag and truth_lag and truth_lag != found["name"] \
                and not lag <= set(sc.effects) and truth_lag in found.get("confusable_with", []):
            # A delay and a low-pass left confusable: right when the alternative is the
            # true one, at the true value.
            alt = next(a for a in r["alternatives"] if a["instead_of"] == found["name"])
            named[named.index(found["name"])] = truth_lag
            for k, want in sc.truth.items():
                if k in alt["params"] and k in TOL and k in ("delay_s", "cutoff_hz"):
                    params_ok &= param_ok(k, alt["params"][k], want)
            continue
        for k, want in sc.truth.items():
            if k in found["params"] and k in TOL:
                params_ok &= param_ok(k, found["params"][k], want)
        if found["name"] == "speed_dependent_resistance" and "c2" in sc.truth:
            # c1 and c2 trade off over a narrow cadence range: judge the curve.  (A
            # speed term named where none is hidden is wrong by its name.)
            params_ok &= resistance_ok(found["params"], sc)
    correct = (not named and not r["residual_explained"]) if outside \
        else (sorted(named) == expected and params_ok)
    return {"case": sc.name, "seed": seed, "seconds": seconds, "noise_Nm": noise_Nm,
            "rate_hz": rate_hz, "named": named, "truth": sc.truth,
            "params": {e["name"]: e["params"] for e in r["effects"]},
            "confusable": {e["name"]: e.get("confusable_with", []) for e in r["effects"]},
            # Each named effect's revolution-by-revolution slope (1 for the cause), and
            # what was taken out as a partial fit.
            "follows": {e["name"]: e.get("follows_prediction") for e in r["effects"]},
            "partial": [{k: p.get(k) for k in ("effect", "slope", "slope_se",
                                               "share_of_mismatch")}
                        for p in (r["unexplained"] or {}).get("partial_fits", [])],
            # A compliance's damping: the range the recording cannot reject, whether it
            # was said to be undetermined, and whether the true ζ is in that range.
            "zeta": _zeta_row(r, sc),
            "explained": r["residual_explained"], "correct": bool(correct),
            "rms_before": r["rms_before_deg"], "rms_after": r["rms_after_deg"],
            "noise_floor": r["noise_floor_deg"], "white_floor": r["white_noise_floor_deg"],
            "floor_unreliable": (r["unexplained"] or {}).get("floor_unreliable"),
            "discover_s": el, "refused": None,
            # The nominal model's mismatch already within the floor by discover's own
            # test: the effect, as drawn, was not in the data to be found.
            "at_floor": r["rms_before_deg"] <= NOISE_RATIO * r["noise_floor_deg"]}


def _zeta_row(r: dict, sc) -> dict | None:
    e = next((x for x in r["effects"] if x["name"] == "drivetrain_compliance"), None)
    if e is None or "damping_ratio" not in sc.truth or "damping_ratio_range" not in e:
        return None
    lo, hi = e["damping_ratio_range"]
    want = sc.truth["damping_ratio"]
    return {"got": e["params"]["damping_ratio"], "true": want, "range": [lo, hi],
            "undetermined": "damping_ratio" in e.get("undetermined", []),
            "covers": bool(lo - 0.01 <= want <= hi + 0.01),
            "within_0.05": bool(abs(e["params"]["damping_ratio"] - want) <= 0.05)}


def _write(path: str, rows: list[dict]) -> None:
    Path(path).write_text(json.dumps(rows, indent=1, default=lambda x: None
                                     if isinstance(x, float) and math.isnan(x) else x))


def _at_floor(rows: list[dict]) -> int:
    """Rows missed whose effect, as drawn, was within the noise floor from the start."""
    return sum(bool(r.get("at_floor")) and not r["correct"] and not r["named"] for r in rows)


def _classes(rows: list[dict]) -> dict[str, list[dict]]:
    out: dict[str, list[dict]] = {}
    for r in rows:
        c = r["case"]
        k = "null" if c == "null" else "outside" if c.startswith("outside") else \
            {1: "single", 2: "pair"}.get(c.count("+") + 1, "triple")
        out.setdefault(k, []).append(r)
    return out


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--seeds", type=int, default=4)
    ap.add_argument("--first", type=int, default=100, help="first seed")
    ap.add_argument("--json", metavar="OUT")
    ap.add_argument("--case", action="append", metavar="C",
                    help="only this case (repeatable): an effect, several joined by '+', "
                         "'null' or 'outside:NAME'")
    ap.add_argument("--seconds", type=float, default=75.0, help="recording length")
    ap.add_argument("--set", choices=("all", "core"), default="all",
                    help="all: null, every effect, every pair, compliance + delay + speed "
                         "and each out-of-library fault (50 cases a seed); core: null, every "
                         "effect, two pairs and the out-of-library faults (16)")
    ap.add_argument("--noise-Nm", type=float, help="torque noise (default: the scenario's)")
    ap.add_argument("--rate-hz", type=float, default=1000.0,
                    help="analyse every k-th sample, as a DAQ at this rate would record")
    a = ap.parse_args()
    cases: list[tuple[str, ...] | str] = [
        (), *[(e,) for e in LIBRARY],
        *[p for p in itertools.combinations(LIBRARY, 2) if set(p) not in IMPOSSIBLE],
        ("drivetrain_compliance", "sensor_delay", "speed_dependent_resistance"),
        *[f"outside:{o}" for o in OUTSIDE]]
    if a.set == "core":
        cases = [(), *[(e,) for e in LIBRARY], ("drivetrain_compliance", "sensor_delay"),
                 ("inertia_error", "speed_dependent_resistance"),
                 *[f"outside:{o}" for o in OUTSIDE]]
    if a.case:
        cases = [() if c == "null" else c if c.startswith("outside") else tuple(c.split("+"))
                 for c in a.case]
    rows = []
    for seed in range(a.first, a.first + a.seeds):
        for c in cases:
            row = run_case(c, seed, a.seconds, a.noise_Nm, a.rate_hz)
            rows.append(row)
            if a.json:     # as it goes: a run that stops keeps what it did
                _write(a.json, rows)
            verdict = "REFUSED" if row["refused"] else "OK" if row["correct"] else \
                "MISSED AT FLOOR" if row["at_floor"] and not row["named"] else "WRONG"
            print(f"{row['case']:45s} seed {seed}: named {row['named']} "
                  f"{verdict}  {row['rms_before']:.3f}→"
                  f"{row['rms_after']:.3f}° (noise {row['noise_floor']:.3f}) "
                  f"{row['discover_s']:.1f} s", flush=True)
    by: dict[str, list[dict]] = {}
    for r in rows:
        by.setdefault(r["case"], []).append(r)
    print("\ncase                                           correct  (missed at floor)")
    for k, v in by.items():
        print(f"{k:45s} {sum(r['correct'] for r in v)}/{len(v)}  ({_at_floor(v)})")
    print("\nclass       correct  missed at floor")
    for k, v in _classes(rows).items():
        print(f"{k:10s}  {sum(r['correct'] for r in v):3d}/{len(v):<3d}  {_at_floor(v)}")
    null = [r for r in rows if r["case"] == "null"]
    print(f"false discoveries on null recordings: {sum(bool(r['named']) for r in null)}/{len(null)}")
    refused = [r for r in rows if r["refused"]]
    print(f"refused: {len(refused)}/{len(rows)}"
          + "".join(f"\n  {r['case']} seed {r['seed']}: {r['refused']}" for r in refused))
    print(f"max discover time: {max(r['discover_s'] for r in rows):.1f} s")
    zs = [r["zeta"] for r in rows if r.get("zeta")]
    if zs:
        off = [z for z in zs if not z["within_0.05"]]
        print(f"compliances named: {len(zs)}; ζ within 0.05 {len(zs) - len(off)}; said "
              f"undetermined {sum(z['undetermined'] for z in zs)} (of the {len(off)} off by "
              f"more: {sum(z['undetermined'] for z in off)}); the range holds the truth in "
              f"{sum(z['covers'] for z in zs)}")


if __name__ == "__main__":
    main()
