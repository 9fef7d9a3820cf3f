"""Discrepancy discovery on recordings with concealed effects: seeded,
randomised scenarios (rider, noise, protocol, inertia and effect parameters
all drawn from the seed), plus a recording from an independent simulator."""

from __future__ import annotations

import json
import math
from pathlib import Path

import pytest

from contract import paper
from discovery_service.parallel import fit_in_processes
from ergorig.main import main
from pipeline.discovery import discover
from pipeline.discovery.fitting import rms_deg
from pipeline.discovery.models import mismatch
from pipeline.discovery.passes.checks import FOLLOW_MIN
from pipeline.recording import read_mcap
from rig.virtual import record_scenario
from sim_hw.concealed import scenario
from tests.independent_sim import record

pytestmark = [pytest.mark.timeout(400)]


def _run(effects, seed: int, tmp: Path):
    sc = scenario(effects, seed)
    return sc, discover(read_mcap(record_scenario(sc, tmp)), fit_all=fit_in_processes()).to_dict()


@pytest.mark.slow
def test_null_recording_claims_nothing(tmp_path: Path):
    d = discover(read_mcap(record_scenario(scenario((), 11), tmp_path)),
                 fit_all=fit_in_processes())
    r = d.to_dict()
    assert r["effects"] == [] and r["residual_explained"]
    assert r["rms_after_deg"] < 0.02
    # No line at a non-crank order, so no wheel load is even fitted.
    tried = {c["effect"] for st in r["steps"] for c in st.get("candidates", [])}
    assert "periodic_load" not in tried
    # Explained, with what it could not have seen: an inertia error at its limit moves
    # the mismatch by the acceptance test's bar (half the held-out rms for a 20 % cut).
    lim = {x["effect"]: x for x in r["detection_limits"]}
    assert set(lim) == {"inertia_error", "torque_sensor_gain", "sensor_delay",
                        "sensor_lowpass", "drivetrain_compliance"}
    x, spec = lim["inertia_error"], d.final.spec
    assert x["bar_deg"] == pytest.approx(0.5 * r["rms_after_deg"])
    at = spec.plus("inertia_error").with_values({"I_Eff": spec.I_Eff * (1 + x["limit"])})
    moved = rms_deg(mismatch(at, d.batch) - d.final.mism, d.batch)
    assert moved == pytest.approx(x["bar_deg"], rel=0.1)
    assert 0 < x["limit"] < 0.5
    assert "could not have shown an inertia error under" in r["summary"]


def _slow(*values):
    return pytest.param(*values, marks=pytest.mark.slow)


# Whole discoveries, one effect each: the slow tier (the fast one checks the engine's
# parts: tests/test_discovery_models.py and the rest of this file).
@pytest.mark.parametrize("effect,seed,param,tol", [
    _slow("drivetrain_compliance", 12, "K_Eff", ("rel", 0.15)),
    _slow("sensor_delay", 13, "delay_s", ("abs", 0.002)),
    _slow("freewheel_decoupling", 17, "I_Crk", ("rel", 0.3)),
    _slow("speed_dependent_resistance", 18, "c2", ("rel", 0.3)),
    _slow("sensor_lowpass", 20, "cutoff_hz", ("rel", 0.1)),
    _slow("drivetrain_backlash", 902, "backlash_deg", ("rel", 0.15)),
])
def test_single_effect_named_with_its_parameter(tmp_path: Path, effect, seed, param, tol):
    sc, r = _run((effect,), seed, tmp_path)
    assert [e["name"] for e in r["effects"]] == [effect], r["summary"]
    got, want = r["effects"][0]["params"][param], sc.truth[param]
    kind, t = tol
    assert abs(got - want) <= (t * want if kind == "rel" else t), (got, want)
    assert r["rms_after_deg"] < r["rms_before_deg"] and r["residual_explained"], r["summary"]
    assert r["effects"][0]["evidence"]
    if effect == "freewheel_decoupling":
        # A threshold without a standard error is said to be undetermined, in the JSON
        # and in words; one with it is given with its error.
        e = r["effects"][0]
        known = math.isfinite(e["stderr"]["threshold_Nm"])
        assert ("threshold_Nm" in e.get("undetermined", [])) is not known
        assert ("is not determined by this recording" in e["evidence"]) is not known
        # The clutch's inertia has one either way, and it covers the truth.
        se = e["stderr"]["I_Crk"]
        assert math.isfinite(se) and abs(got - want) <= 4 * se + 0.01 * want, (got, want, se)


def _scale(e: dict, nominal_I: float) -> float:
    p = e["params"]
    return p["I_Eff"] / nominal_I if e["name"] == "inertia_error" else p["gain"]


@pytest.mark.slow
@pytest.mark.parametrize("effect,seed", [("inertia_error", 14), ("torque_sensor_gain", 19)])
def test_an_inertia_error_and_a_torque_gain_are_reported_as_confusable(tmp_path: Path,
                                                                      effect, seed):
    """With T_Eff refitted the two give the same recording: whichever is named, the
    other is its alternative, with the experiment that separates them, and neither is
    said to be identified."""
    sc, r = _run((effect,), seed, tmp_path)
    I_nom = sc.nominal["I_Eff"]
    true_scale = sc.truth["I_Eff"] / I_nom if effect == "inertia_error" else sc.truth["gain"]
    (e,) = r["effects"]
    assert e["name"] in ("inertia_error", "torque_sensor_gain"), r["summary"]
    assert abs(_scale(e, I_nom) - true_scale) < 0.01
    assert e["identified"] is False
    # The cause: its share of the mismatch follows its prediction revolution by revolution.
    assert e["follows_prediction"]["slope"] == pytest.approx(1.0, abs=0.1)
    (alt,) = r["alternatives"]
    other = ({"inertia_error", "torque_sensor_gain"} - {e["name"]}).pop()
    assert alt["instead_of"] == e["name"] and alt["effects"] == [other]
    assert abs(alt["z"]) < 2 or abs(alt["val_rms_deg"] / r["rms_after_deg"] - 1) < 0.01
    static = next(x for x in alt["separating_experiments"]
                  if x["experiment"] == "known_static_torque")
    tau = static["predicted_reading_Nm"]["inertia_error"]
    assert static["predicted_difference_Nm"] == pytest.approx(abs(true_scale - 1) * tau,
                                                              abs=0.2)
    inert = next(x for x in alt["separating_experiments"]
                 if x["experiment"] == "known_added_inertia")
    assert inert["predicted_difference_deg"] > 0 and inert["added_kgm2"] > 0
    assert "cannot tell them apart" in r["summary"]


@pytest.mark.slow
def test_a_gain_beside_a_compliance_is_told_from_an_inertia_error(tmp_path: Path):
    """Beside a fitted compliance an inertia error and a torque gain are nearly one
    signature (the gain scales the stiffness and the crank's inertia too).  On seed
    981 the search names an inertia error; the gain, swapped in its place, fits 5 %
    better.  At paired t = 2.0 that was short of a claim, and the two were left
    confusable; the signed-rank test tells them apart (z 4.3), the gain replaces the
    inertia error, and the compliance's stiffness comes out at the truth (the
    inertia error's K was 9 % stiff, the gain's share)."""
    sc, r = _run(("drivetrain_compliance", "torque_sensor_gain"), 981, tmp_path)
    p = {e["name"]: e for e in r["effects"]}
    assert set(p) == {"drivetrain_compliance", "torque_sensor_gain"}, r["summary"]
    assert any(st.get("swapped") == "inertia_error" for st in r["steps"])
    assert p["torque_sensor_gain"]["params"]["gain"] == pytest.approx(sc.truth["gain"],
                                                                      abs=0.005)
    assert p["drivetrain_compliance"]["params"]["K_Eff"] == pytest.approx(sc.truth["K_Eff"],
                                                                          rel=0.01)
    assert p["torque_sensor_gain"]["identified"] and r["alternatives"] == []


@pytest.mark.slow
def test_an_inertia_error_seen_only_where_the_cadence_changes_is_named(tmp_path: Path):
    """Seed 990, compliance + a −5.8 % inertia error: the inertia shows mostly in the
    three cycles where the cadence steps, which it improves 50-fold, and slightly in
    every other.  All 39 held-out cycles improve, yet the paired t is 2.4 (the three
    make the spread); the signed-rank test counts 39 of 39, and the inertia is named."""
    sc, r = _run(("drivetrain_compliance", "inertia_error"), 990, tmp_path)
    p = {e["name"]: e["params"] for e in r["effects"]}
    assert set(p) == {"drivetrain_compliance", "inertia_error"}, r["summary"]
    assert p["inertia_error"]["I_Eff"] == pytest.approx(sc.truth["I_Eff"], rel=0.01)
    assert p["drivetrain_compliance"]["K_Eff"] == pytest.approx(sc.truth["K_Eff"], rel=0.05)
    assert r["residual_explained"]


@pytest.mark.slow
def test_both_members_of_a_pair_are_named(tmp_path: Path):
    sc, r = _run(("drivetrain_compliance", "sensor_delay"), 15, tmp_path)
    assert sorted(e["name"] for e in r["effects"]) == ["drivetrain_compliance", "sensor_delay"]
    p = {e["name"]: e["params"] for e in r["effects"]}
    assert abs(p["drivetrain_compliance"]["K_Eff"] / sc.truth["K_Eff"] - 1) < 0.15
    assert abs(p["sensor_delay"]["delay_s"] - sc.truth["delay_s"]) < 0.002


@pytest.mark.slow
def test_a_delay_and_a_low_pass_together_are_both_named(tmp_path: Path):
    """Seed 996: a 12.0 ms delay and a 15.7 Hz low-pass.  The delay is accepted first
    with their summed lag (21.6 ms); the low-pass, tried beside it and jointly refitted,
    takes its share back.  Before, it was tried only in a step where a delay was a
    candidate, so the pair was named as one delay and left unexplained."""
    sc, r = _run(("sensor_delay", "sensor_lowpass"), 996, tmp_path)
    p = {e["name"]: e["params"] for e in r["effects"]}
    assert sorted(p) == ["sensor_delay", "sensor_lowpass"], r["summary"]
    assert abs(p["sensor_delay"]["delay_s"] - sc.truth["delay_s"]) < 0.001
    assert p["sensor_lowpass"]["cutoff_hz"] == pytest.approx(sc.truth["cutoff_hz"], rel=0.05)
    assert r["residual_explained"] is True


@pytest.mark.slow
@pytest.mark.parametrize("seed", [16, 602])
def test_out_of_library_effect_is_reported_as_unexplained(tmp_path: Path, seed):
    """An off-centre encoder: nothing in the library is named for it.  On seed 602 a
    sensor delay takes 23 % of its mismatch and passes the acceptance test, but less
    than is left above the floor: it is reported as a partial fit, not a finding."""
    _sc, r = _run("outside", seed, tmp_path)
    assert r["effects"] == [], r["summary"]
    assert r["residual_explained"] is False
    u = r["unexplained"]
    assert u["harmonic"] == 1 and u["locked_to"] == "crank angle"
    assert "no effect in the library" in r["summary"]
    for p in u["partial_fits"]:
        # Less than is left, or a share that does not follow the effect's prediction.
        assert (p["share_of_mismatch"] < 0.5 if p.get("slope") is None
                else p["slope"] < FOLLOW_MIN) and "not named" in r["summary"]


@pytest.mark.slow
def test_no_spring_rings_above_the_recordings_nyquist_frequency(tmp_path: Path):
    """A load locked to the crank angle, recorded at 200 Hz (every fifth sample of the
    virtual rig's 1 kHz).  A chain as stiff as 89,000 N·m/rad, undamped, rings at
    194 Hz, above the 100 Hz the samples can show: its aliased response took the load
    to the floor, and a compliance was named.  It is not a spring the data can show,
    so nothing is named, and the load is left unexplained, locked to the crank."""
    import dataclasses

    sc = scenario("outside:crank_locked_load", 1002)
    rec = read_mcap(record_scenario(sc, tmp_path))
    rec = dataclasses.replace(rec, t=rec.t[::5], angle=rec.angle[::5], torque=rec.torque[::5],
                              sample_rate_hz=rec.sample_rate_hz / 5)
    r = discover(rec, fit_all=fit_in_processes()).to_dict()
    assert r["effects"] == [], r["summary"]
    assert r["residual_explained"] is False
    assert r["unexplained"]["locked_to"] == "crank angle"
    why = [c["note"] for st in r["steps"] for c in st.get("candidates", [])]
    assert any("Nyquist" in w for w in why), why


@pytest.mark.slow
@pytest.mark.parametrize("fault", ["crank_locked_load", "clock_drift"])
def test_a_short_recording_is_checked_as_a_long_one_is(tmp_path: Path, fault):
    """Seed 1004, 20 s: 19 revolutions.  The checks that a named effect's constant is
    one (halves, cadence) and follows its own prediction ran only from 24 revolutions,
    so a sensor delay was named for a crank-locked load (0.076° → 0.036°) and for a
    clock drifting.  They run on every recording discovery accepts (12 or more), and
    on these the delay's halves disagree: nothing is named."""
    sc = scenario(f"outside:{fault}", 1004, seconds=20.0)
    r = discover(read_mcap(record_scenario(sc, tmp_path)), fit_all=fit_in_processes()).to_dict()
    assert r["cycles"]["total"] < 24
    assert r["effects"] == [], r["summary"]
    assert r["residual_explained"] is False
    assert [d["effect"] for d in r["unexplained"]["drifting"]] == ["sensor_delay"]


@pytest.mark.slow
def test_a_delay_that_grows_through_the_recording_is_not_named(tmp_path: Path):
    """Outside the library: the dynamometers' clock drifts against the encoder's (here
    ~100 ppm), so their lag grows through the recording.  A constant delay takes some of
    it; fitted on each half, it is a different delay, and nothing is named."""
    sc, r = _run("outside:clock_drift", 920, tmp_path)
    assert r["effects"] == [] and r["residual_explained"] is False, r["summary"]
    d = r["unexplained"]["drifting"][0]
    assert d["effect"] == "sensor_delay" and d["second_half"] > d["first_half"]
    # The lag grew by the drift over the time between the halves' centres, ~37 s.
    grown = 1e-6 * sc.sim["sensors"]["clock_drift_ppm"] * 0.5 * sc.seconds
    assert abs((d["second_half"] - d["first_half"]) - grown) < 0.5 * grown
    assert "is not named" in r["summary"]


@pytest.mark.slow
@pytest.mark.parametrize("seed,z_min", [(930, 4.0), (981, 3.0)])
def test_a_cutoff_that_follows_the_cadence_is_not_named(tmp_path: Path, seed, z_min):
    """Outside the library: each dynamometer's tangential channel reads 3–8 % of its
    normal force, a torque error shaped like the push and so locked to the crank angle.
    On seed 930 a 46 Hz low-pass fitted it to the noise floor and was called explained;
    refitted on four consecutive blocks at 65–85 rpm its cut-off follows the cadence
    (a time constant would not), so nothing is named.  On seed 981 a 35 Hz low-pass
    and an inertia error took it to 1.2 floors; the cut-off's slope is 0.72 ± 0.21,
    short of the 4 standard errors other constants need, past the 3 a lag needs when
    its slope is past half way to the crank-locked one."""
    _sc, r = _run("outside:force_crosstalk", seed, tmp_path)
    assert r["effects"] == [] and r["residual_explained"] is False, r["summary"]
    d = r["unexplained"]["drifting"][0]
    assert d["effect"] == "sensor_lowpass" and d["against"] == "cadence"
    assert 0.5 < d["slope"] < 1.5          # an angle-locked error: cut-off ∝ cadence
    assert d["z"] >= z_min
    assert r["unexplained"]["locked_to"] == "crank angle"
    assert "scales as cadence^" in r["summary"]


@pytest.mark.slow
def test_an_alternative_never_carries_an_effect_taken_out(tmp_path: Path):
    """Seed 993's crosstalk: a low-pass and an inertia error were fitted, the low-pass
    was taken out (its cut-off follows the cadence), and the inertia error's
    alternative, fitted beside the low-pass, still listed it.  The counterparts are
    refitted against the model as it is; the residual stays unexplained.

    The inertia error (−4 %) took the crosstalk's share in phase with the torque, and
    was named.  Its share does not follow its own prediction from one revolution to
    the next (slope 0.19 against 1): it is a partial fit, and nothing is named."""
    _sc, r = _run("outside:force_crosstalk", 993, tmp_path)
    assert any(st.get("drifting") == "sensor_lowpass" for st in r["steps"])
    assert r["residual_explained"] is False
    assert r["effects"] == [], r["summary"]
    (p,) = [p for p in r["unexplained"]["partial_fits"] if p["effect"] == "inertia_error"]
    assert p["slope"] < FOLLOW_MIN and "not named" in r["summary"]
    kept = {e["name"] for e in r["effects"]}
    for a in r["alternatives"]:
        assert "sensor_lowpass" not in a["effects"]
        assert set(a["effects"]) - {a["instead_of"]} <= kept | {"torque_sensor_gain",
                                                                "inertia_error"}
    for e in r["effects"]:
        assert "sensor_lowpass" not in e.get("confusable_with", [])


@pytest.mark.slow
def test_a_floor_above_the_mismatch_explains_nothing(tmp_path: Path):
    """Seed 701's choppy freewheel recording by a rider without the reflex that pushes
    through a slow dead centre: the crank stalls and rocks where the torque crosses
    zero, so adjacent revolutions differ far more than the held-out mismatch (the
    "noise floor" was 8.2° against a 1.48° mismatch), and the residual was called
    explained.  It is not."""
    sc = scenario(("freewheel_decoupling",), 701)
    del sc.sim["rider"]["speed_reflex_time_s"]     # the rider who stalls
    r = discover(read_mcap(record_scenario(sc, tmp_path)), fit_all=fit_in_processes()).to_dict()
    assert r["noise_floor_deg"] > 2 * r["rms_after_deg"]
    assert r["residual_explained"] is False
    assert "nothing is claimed explained" in r["unexplained"]["floor_unreliable"]
    assert "no noise floor can be given" in r["summary"]


@pytest.mark.slow
@pytest.mark.parametrize("preset,amp,order,seed", [("monark", 1.0, 3.06, 6)])
def test_a_load_turning_with_the_wheel_is_found_and_modelled(tmp_path: Path, preset, amp,
                                                             order, seed):
    """A load periodic in the wheel's rotation changes from one revolution to the next;
    the adjacent-revolution floor alone would call it noise.  Its line is found at a
    non-crank order, and the periodic load fitted there takes it out: amplitude and
    order as concealed, the residual at the floor with no line left."""
    sc = scenario((), seed, preset=preset)
    sc.sim["load"] = {"periodic_Nm": amp, "periodic_order": order}
    r = discover(read_mcap(record_scenario(sc, tmp_path)), fit_all=fit_in_processes()).to_dict()
    (e,) = r["effects"]
    assert e["name"] == "periodic_load", r["summary"]
    assert e["params"]["order"] == pytest.approx(order, abs=0.01)
    assert e["params"]["amplitude_Nm"] == pytest.approx(amp, rel=0.1)
    assert r["residual_explained"] and r["non_synchronous"]["lines"] == []
    assert "not a crank harmonic" in r["summary"]


@pytest.mark.slow
def test_a_wheel_load_beside_a_compliance_is_found_by_its_line(tmp_path: Path):
    """Seed 981: a 3.2 N·m load at order 3.74 on the road emulator moves the angle by
    a few thousandths of a degree, a 5 % cut in held-out error beside the noise,
    short of the 20 % an effect needs.  Its line is its signature: the model with the
    load leaves no line, so it earns its place.  (The search used to start the load's
    order from the first step's line: fits returned from worker processes carry their
    own nominal, and the hint never reached the second step.)"""
    sc, r = _run(("drivetrain_compliance", "periodic_load"), 981, tmp_path)
    p = {e["name"]: e["params"] for e in r["effects"]}
    assert set(p) == {"drivetrain_compliance", "periodic_load"}, r["summary"]
    assert p["periodic_load"]["order"] == pytest.approx(sc.truth["order"], abs=0.02)
    assert p["periodic_load"]["amplitude_Nm"] == pytest.approx(sc.truth["amplitude_Nm"],
                                                               rel=0.15)
    assert r["residual_explained"] and r["non_synchronous"]["lines"] == []


@pytest.mark.slow
def test_two_effects_short_alone_are_fitted_together(tmp_path: Path):
    """Seed 981: a wheel load at order 1.20, beating slowly against the crank, and an
    aerodynamic resistance each cut the held-out error by 2.6 and 2.8 standard errors
    alone, short of the 3 a claim needs.  Fitted as a pair they reach the floor, and
    each earns its place beside the other."""
    sc, r = _run(("speed_dependent_resistance", "periodic_load"), 981, tmp_path)
    p = {e["name"]: e["params"] for e in r["effects"]}
    assert set(p) == {"speed_dependent_resistance", "periodic_load"}, r["summary"]
    assert r["steps"][0]["accepted"] in ("periodic_load+speed_dependent_resistance",
                                         "speed_dependent_resistance+periodic_load")
    assert p["periodic_load"]["order"] == pytest.approx(sc.truth["order"], abs=0.01)
    assert p["speed_dependent_resistance"]["c2"] == pytest.approx(sc.truth["c2"], rel=0.1)
    assert r["residual_explained"]


@pytest.mark.slow
def test_a_stand_in_for_a_swapped_effect_is_pruned_again(tmp_path: Path):
    """Seed 981, freewheel + a 9.6 Hz low-pass: the search took a delay first, then the
    freewheel, then an inertia error for what the delay missed of the low-pass; the
    swap after selection put the low-pass in, and the inertia error stayed named.
    Pruned again against the model with the low-pass, it goes."""
    sc, r = _run(("freewheel_decoupling", "sensor_lowpass"), 981, tmp_path)
    p = {e["name"]: e["params"] for e in r["effects"]}
    assert set(p) == {"freewheel_decoupling", "sensor_lowpass"}, r["summary"]
    assert any(st.get("swapped") == "sensor_delay" for st in r["steps"])
    assert any(st.get("pruned") == "inertia_error" for st in r["steps"])
    assert p["sensor_lowpass"]["cutoff_hz"] == pytest.approx(sc.truth["cutoff_hz"], rel=0.1)
    assert p["freewheel_decoupling"]["I_Crk"] == pytest.approx(sc.truth["I_Crk"], rel=0.3)


@pytest.mark.slow
def test_cli_on_an_independent_simulators_csv(tmp_path: Path, capsys):
    csv = record(tmp_path / "lab2.csv", I_Eff=60.0, K=4000.0, C=2.0, rpm=70, seconds=30)
    assert main(["discover", str(csv), "--json", "--report", str(tmp_path / "rep")]) == 0
    out = json.loads(capsys.readouterr().out)
    assert [e["name"] for e in out["effects"]] == ["drivetrain_compliance"], out["summary"]
    assert abs(out["effects"][0]["params"]["K_Eff"] / 4000 - 1) < 0.15
    assert set(out) >= {"base_model", "noise_floor_deg", "rms_before_deg", "rms_after_deg",
                        "effects", "residual_explained", "unexplained"}
    # A compliance is named, so the gain and the inertia are profiled too.
    assert set(out["report"]) == {"mismatch", "harmonics", "spectrum", "conditions",
                                  "trajectories", "profiles"}
    assert [p["effect"] for p in out["profiles"]] == ["torque_sensor_gain", "inertia_error"]
    for p in out["report"].values():
        assert Path(p).stat().st_size > 10_000
    for h in out["location_after"]["harmonics"]:
        assert h["noise_amplitude_deg"] > 0


def test_discover_refuses_bad_input(tmp_path: Path, capsys):
    p = tmp_path / "x.csv"
    p.write_text("t_s,crank_angle_deg\n0,0\n")
    (tmp_path / "x.yaml").write_text("sample_rate_hz: 1000\nmodel: {I_Eff: 5, T_Eff: 20}\n")
    assert main(["discover", str(p), "--json"]) == 2
    assert "missing column" in json.loads(capsys.readouterr().out)["error"]


@pytest.mark.slow
@pytest.mark.parametrize("seed", [32, 42])
def test_damping_is_not_biased_by_torque_noise(tmp_path: Path, seed):
    """Errors in variables: the noisy measured torque drives the model.  With 2 N·m
    of torque noise (the case that the noise's contribution taken out of the cost
    alone left too high: docs/discovery.md), the damping is refitted on the
    Wiener-smoothed torque and comes out within the issue's ±0.05 of the truth.
    On seed 42 least squares paired a ζ of 0.64 with a spurious 6.6 ms delay; the
    delay, debiased, went to nothing and is not named."""
    sc = scenario(("drivetrain_compliance",), seed, preset="road")
    sc.sim["sensors"]["force_noise_N"] = 8.3          # about 2 N·m of torque noise
    zeta = sc.truth["damping_ratio"]
    r = discover(read_mcap(record_scenario(sc, tmp_path)), fit_all=fit_in_processes()).to_dict()
    assert [e["name"] for e in r["effects"]] == ["drivetrain_compliance"]
    (e,) = r["effects"]
    assert abs(e["params"]["damping_ratio"] - zeta) < 0.05, (e["params"], zeta)
    # The ζ this recording cannot reject hold the truth, and the damping is said to be
    # determined only when all of them are within 0.05 of the fitted one.
    lo, hi = e["damping_ratio_range"]
    assert lo <= e["params"]["damping_ratio"] <= hi and lo - 0.01 <= zeta <= hi + 0.01
    wide = max(e["params"]["damping_ratio"] - lo, hi - e["params"]["damping_ratio"]) > 0.05
    assert ("damping_ratio" in e.get("undetermined", [])) is wide
    assert ("is not determined by this recording" in e["evidence"]) is wide


@pytest.mark.slow
def test_a_delay_beside_a_chain_is_named_through_2_nm_of_noise(tmp_path: Path):
    """A true 13 ms delay beside a nearly undamped chain: least squares, with 2 N·m
    of torque noise, pins ζ at 0.7 once the delay is free, and the pair was refused
    for the pin.  Judged on its debiased fit the delay is named, and ζ is physical."""
    sc = scenario(("drivetrain_compliance", "sensor_delay"), 1011)
    sc.sim["sensors"]["force_noise_N"] = 2.0 / (paper.CRANK_LENGTH_M * math.sqrt(2))
    r = discover(read_mcap(record_scenario(sc, tmp_path)), fit_all=fit_in_processes()).to_dict()
    got = {e["name"]: e["params"] for e in r["effects"]}
    assert set(got) == {"drivetrain_compliance", "sensor_delay"}, got
    assert abs(got["sensor_delay"]["delay_s"] - sc.truth["delay_s"]) < 0.002, got
    assert abs(got["drivetrain_compliance"]["damping_ratio"]
               - sc.truth["damping_ratio"]) < 0.05, (got, sc.truth)
    # A damping left open leaves the delay open along the trade, and both say so.
    chain, delay = (next(e for e in r["effects"] if e["name"] == n)
                    for n in ("drivetrain_compliance", "sensor_delay"))
    if "damping_ratio" in chain.get("undetermined", []):
        lo, hi = delay["delay_s_range"]
        assert lo <= delay["params"]["delay_s"] <= hi
        assert "not determined apart from it" in delay["evidence"]
    else:
        assert "delay_s_range" not in delay


def _run_noisy(effects, seed: int, tmp: Path, noise_Nm: float = 2.0):
    sc = scenario(effects, seed)
    sc.sim["sensors"]["force_noise_N"] = noise_Nm / (paper.CRANK_LENGTH_M * math.sqrt(2))
    return sc, discover(read_mcap(record_scenario(sc, tmp)), fit_all=fit_in_processes()).to_dict()


@pytest.mark.slow
def test_a_crosstalk_is_not_named_where_the_check_is_weak(tmp_path: Path):
    """Seed 1022's crosstalk at 2 N·m, fitted as a 62 Hz low-pass whose cut-off's
    cadence slope could not tell it from a constant.  Its share of the mismatch
    follows the low-pass's prediction from one revolution to the next less than it
    stays put (slope under 0.5, with a wide error): it is a partial fit, and nothing
    is named."""
    _sc, r = _run_noisy("outside:force_crosstalk", 1022, tmp_path)
    assert r["effects"] == [], r["summary"]
    assert r["residual_explained"] is False
    ps = {p["effect"]: p for p in r["unexplained"]["partial_fits"]}
    assert ps["sensor_lowpass"]["slope"] < FOLLOW_MIN and "not named" in r["summary"]


@pytest.mark.slow
def test_a_chain_that_stood_in_for_an_inertia_error_is_backed_out(tmp_path: Path):
    """Seed 1042 at 2 N·m: an inertia error and a 26.7 Hz low-pass were taken at the
    first step by a stiff chain and a delay.  Beside them the inertia error sends
    the chain's K to its rigid bound: the chain is backed out, the inertia error
    named at its true value, and the lag as a delay with the low-pass as its
    alternative, or as the low-pass."""
    sc, r = _run_noisy(("inertia_error", "sensor_lowpass"), 1042, tmp_path)
    assert any(st.get("backed_out", {}).get("instead_of") == "drivetrain_compliance"
               and st.get("accepted") == "inertia_error" for st in r["steps"]), r["steps"]
    got = {e["name"]: e["params"] for e in r["effects"]}
    assert "drivetrain_compliance" not in got and "inertia_error" in got, got
    assert got["inertia_error"]["I_Eff"] == pytest.approx(sc.truth["I_Eff"], rel=0.01)
    lp = got.get("sensor_lowpass") or next(
        a["params"] for a in r["alternatives"] if "sensor_lowpass" in a["effects"])
    assert lp["cutoff_hz"] == pytest.approx(sc.truth["cutoff_hz"], rel=0.1)


def test_the_wiener_smoother_keeps_the_torque_and_drops_the_noise():
    """The smoothed torque that drives the damping's refit: the rider's harmonics
    kept to a fraction of a percent, white noise of the estimated level cut
    more than 30-fold in power, and the noise it lets through is what ``filtered_white`` draws."""
    import numpy as np

    from pipeline.discovery.data import filtered_white, wiener_gain

    dt, sigma = 1e-3, 2.0
    t = np.arange(60_000) * dt
    true = 50 + 20 * np.sin(2 * np.pi * 1.2 * t) + 8 * np.sin(2 * np.pi * 3.6 * t + 1)
    x = true + np.random.default_rng(3).normal(0, sigma, t.size)
    H = wiener_gain(x, sigma, dt)
    sm = np.fft.irfft(H * np.fft.rfft(x - x.mean()), x.size) + x.mean()
    err = sm - true
    assert np.mean(err ** 2) < sigma ** 2 / 30
    line = np.fft.rfft(sm)[72] / np.fft.rfft(true)[72]          # 1.2 Hz
    assert abs(abs(line) - 1) < 0.005
    left = filtered_white(H, sigma, x.size, seed=4)
    assert 0.3 < np.std(left) / np.sqrt(np.mean(err ** 2)) < 3


def test_parameter_stderr_counts_cycles_not_samples():
    """Within a revolution the mismatch's samples are far from independent; the cycle
    is the unit.  A constant fitted to 40 cycles of strongly correlated noise: the
    cluster-robust stderr matches the scatter of the estimate over many draws, where
    the plain per-sample formula is far too small."""
    import numpy as np

    from pipeline.discovery.fitting import cluster_cov

    rng = np.random.default_rng(5)
    C, L = 40, 500
    est, se_cluster, se_plain = [], [], []
    for _ in range(200):
        # Each cycle: a slow random wave (correlated over the whole cycle) plus white noise.
        t = np.linspace(0, 1, L)
        y = (rng.normal(0, 1, (C, 1)) * np.sin(np.pi * t) + rng.normal(0, 0.2, (C, L))).ravel()
        jac = np.ones((C * L, 1))
        a = y.mean()
        r = y - a
        est.append(a)
        se_cluster.append(float(np.sqrt(cluster_cov(jac, r, np.full(C, L))[0, 0])))
        se_plain.append(float(np.sqrt(r @ r / (C * L - 1) / (C * L))))
    sd = float(np.std(est))
    assert 0.8 < np.median(se_cluster) / sd < 1.25
    assert np.median(se_plain) / sd < 0.2


@pytest.mark.slow
def test_pruning_judges_each_effect_by_its_own_parameters():
    """Seed 981, compliance + freewheel: the model had a freewheel and a compliance
    whose ζ pinned at its bound, and pruning took the freewheel out (z 6.7 without
    it) for the compliance's pinned damping, leaving the compliance named with ζ at
    the bound.  Each effect is judged by its own parameters there."""
    import numpy as np

    from pipeline.discovery.fitting import Fit
    from pipeline.discovery.judging import plausible_fit
    from pipeline.discovery.models import Spec

    s = Spec({"I_Eff": 5.2, "I_Crk": 0.06, "T_Eff": 20.0, "K_Eff": math.inf},
             ("freewheel_decoupling", "drivetrain_compliance"),
             {"threshold_Nm": 0.0, "I_Crk": 0.2, "K_Eff": 6500.0, "zeta": 0.7})
    f = Fit(s, 0.1, 0.1, np.ones(4), {}, ["zeta"], np.zeros((4, 4)))
    assert plausible_fit("freewheel_decoupling", f, None, own=True) == (True, "")
    assert not plausible_fit("drivetrain_compliance", f, None, own=True)[0]
    assert not plausible_fit("freewheel_decoupling", f, None)[0]


@pytest.mark.slow
def test_a_chain_ringing_behind_a_freewheel_is_found_at_its_stiffness(tmp_path: Path):
    """Seed 997 on the road drive: a freewheel behind a lightly damped chain (K 5,800
    N·m/rad, ζ 0.025, I_Crk 0.41 kg·m²).  The chain rings at its mode, 19 Hz, after
    every engagement.  Each cycle was started with the spring at rest, and the
    stiffness searched from a grid coarser than its ringing basins, so it came out at
    9,400 N·m/rad with ζ at its 0.70 bound.  Now the cycles start after a pre-roll
    (as free play's do), the stiffness starts where the mismatch rings, and the
    damping's bias correction searches a grid of ζ, not one bracket over its range."""
    from pipeline.discovery import data as dd
    from pipeline.discovery import spectrum
    from pipeline.discovery.fitting import fit
    from pipeline.discovery.models import Spec

    sc = scenario(("drivetrain_compliance", "freewheel_decoupling"), 997)
    rec = read_mcap(record_scenario(sc, tmp_path))
    # The freewheel alone leaves the chain's ringing in the mismatch, at its mode.
    b = dd.wiener_smoothed(dd.build(rec))
    nom = {"I_Eff": rec.nominal.I_Eff, "I_Crk": rec.nominal.I_Crk,
           "T_Eff": rec.nominal.T_Eff, "K_Eff": math.inf, "C_Eff": 0.0}
    alone = fit(Spec(nom).with_effect("freewheel_decoupling"), b)
    d = sc.sim["drive"]
    i_red = d["I_Crk"] * (d["I_Eff"] - d["I_Crk"]) / d["I_Eff"]
    mode_hz = math.sqrt(d["K_Eff"] / i_red) / (2 * math.pi)
    assert spectrum.ringing_hz(b, alone.mism) == pytest.approx(mode_hz, rel=0.05)
    r = discover(rec, fit_all=fit_in_processes()).to_dict()
    p = {e["name"]: e["params"] for e in r["effects"]}
    assert set(p) == {"drivetrain_compliance", "freewheel_decoupling"}, r["summary"]
    assert p["drivetrain_compliance"]["K_Eff"] == pytest.approx(sc.truth["K_Eff"], rel=0.05)
    assert abs(p["drivetrain_compliance"]["damping_ratio"] - sc.truth["damping_ratio"]) < 0.01
    assert p["freewheel_decoupling"]["I_Crk"] == pytest.approx(sc.truth["I_Crk"], rel=0.05)


@pytest.mark.slow
def test_a_second_effect_near_the_floor_is_named_when_it_takes_the_rest(tmp_path: Path):
    """Seed 997 on the road drive: a compliance and a +5.3 % inertia error.  With the
    compliance alone the held-out mismatch is 0.0083° against a 0.0058° floor, 1.42×
    it, beyond the explained test's bar; the inertia error takes it to 0.0065°, within
    it.  That is a 20 % cut at most, short of the acceptance bar, so it went unnamed and
    the residual unexplained.  Taking most of what was left above the floor, it is
    named (and kept by pruning), and the residual is explained."""
    sc, r = _run(("drivetrain_compliance", "inertia_error"), 997, tmp_path)
    p = {e["name"]: e["params"] for e in r["effects"]}
    assert set(p) == {"drivetrain_compliance", "inertia_error"}, r["summary"]
    assert p["inertia_error"]["I_Eff"] == pytest.approx(sc.truth["I_Eff"], rel=0.01)
    assert p["drivetrain_compliance"]["K_Eff"] == pytest.approx(sc.truth["K_Eff"], rel=0.05)
    assert r["residual_explained"] is True
