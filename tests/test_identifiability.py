"""Identifiability from the models: what a recording cannot tell (the dynamometers'
gain, the inertia) is found by profiles with the rest refitted, never from a table, and
active discovery designs the experiment that tells it."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from contract.config import load_config
from discovery_service.active import believed_drive
from discovery_service.parallel import fit_in_processes
from ergorig.main import main
from pipeline.discovery import discover
from pipeline.recording import read_csv, read_mcap
from rig.config import RigConfig
from rig.virtual import load_sim_config, record_simulation
from tests.independent_sim import record

ROOT = Path(__file__).resolve().parents[1]
HIDDEN = ROOT / "deploy" / "discover"
K_TRUE = 3000.0


def _baseline(tmp_path: Path, hidden: dict, seconds: float = 45.0):
    nominal = believed_drive(load_config(RigConfig, None))
    path = record_simulation(load_sim_config(None, hidden), tmp_path, seconds,
                             nominal=nominal, condition="baseline")
    return discover(read_mcap(path), fit_all=fit_in_processes())


@pytest.mark.slow
def test_a_gain_hidden_in_the_stiffness_is_not_called_identified(tmp_path: Path):
    """Above ω_z a torque gain goes into K.  The rest-held standard error of K is a
    fraction of a per cent and misses the truth; the profile over the gain, the rest
    refitted, leaves K open over a range that holds it, and the report says so."""
    d = _baseline(tmp_path, {"preset": "road", "sensors": {"torque_gain": 1.08}})
    (e,) = d.effects
    assert e["name"] == "drivetrain_compliance"
    k, k_se = e["params"]["K_Eff"], d.final.stderr["K_Eff"]
    assert abs(k - K_TRUE) > 10 * k_se              # the held stderr would have misled
    assert e["identified"] is False and "torque_sensor_gain" in e["weak_directions"]
    lo, hi = e["profile_range"]["K_Eff"]
    assert lo < K_TRUE < hi
    gain = next(p for p in d.profiles if p["effect"] == "torque_sensor_gain")
    assert not gain["told"]
    assert f"K = {k:.4g}/g" in e["evidence"] and "static torque" in e["evidence"]
    # Every claim of the profile is the engine's held-out test: a point ruled out is
    # worse than the final model by it; a better one is a lead, never a claim.
    for row in gain["profile"]:
        assert not (row["ruled_out"] and row["better"])
    assert all(v > 1.0 for v in gain["better_than_reference"])


@pytest.mark.slow
def test_where_the_inertia_shows_the_gain_is_told_and_the_effect_identified(tmp_path: Path):
    """The same machinery says the opposite where the recording can tell: a rigid
    drive over three cadence plateaus shows the inertia, so the gain is told to ±2 %
    and a resistance named in torque units is identified."""
    hidden = {"preset": "monark", "drive": {"K_Eff": None, "wind_c2": 0.04}, "brake": {"T_Eff": 15.0},
              "rider": {"plan": [{"rpm": 50, "duration_s": 15}, {"rpm": 70, "duration_s": 15},
                                 {"rpm": 90, "duration_s": 15}]}}
    nominal = believed_drive(load_config(RigConfig, str(HIDDEN / "rig-monark.yaml")))
    path = record_simulation(load_sim_config(None, hidden), tmp_path, 45.0, nominal=nominal,
                             condition="baseline")
    d = discover(read_mcap(path), fit_all=fit_in_processes())
    names = [e["name"] for e in d.effects]
    assert "speed_dependent_resistance" in names, d.effects
    gain = next(p for p in d.profiles if p["effect"] == "torque_sensor_gain")
    assert gain["told"], gain["interval"]
    e = next(e for e in d.effects if e["name"] == "speed_dependent_resistance")
    assert "torque_sensor_gain" not in e.get("weak_directions", [])


def _active(capsys, hidden: str) -> dict:
    assert main(["discover", "--active", "--rig", "virtual", "--json", "--seconds", "60",
                 "--sim-config", str(HIDDEN / hidden)]) == 0
    return json.loads(capsys.readouterr().out)


@pytest.mark.slow
def test_active_reads_a_hidden_gain_with_a_static_torque(capsys):
    """Issue #41's first proof: road preset, one 60 rpm baseline, a hidden gain of
    1.08.  The loop designs the static torque for the gain (the most information per
    minute), and the result is gain 1.08 ± 0.02 and K 3000 ± 5 %, no inertia error."""
    o = _active(capsys, "hidden-road-gain-8pct.yaml")
    base = next(e for e in o["baseline"]["effects"] if e["name"] == "drivetrain_compliance")
    assert base["identified"] is False
    kinds = [x["experiment"] for x in o["experiments"]]
    assert kinds[0] == "known_static_torque", kinds
    by = {e["name"]: e for e in o["effects"]}
    assert set(by) == {"drivetrain_compliance", "torque_sensor_gain"}, o["summary"]
    assert by["torque_sensor_gain"]["params"]["gain"] == pytest.approx(1.08, abs=0.02)
    assert by["drivetrain_compliance"]["params"]["K_Eff"] == pytest.approx(K_TRUE, rel=0.05)
    assert o["identified"], o["summary"]


@pytest.mark.slow
def test_active_rides_a_plateau_below_the_transition_for_a_hidden_inertia(capsys):
    """Issue #41's second proof: a hidden I_Eff of 94.5 (nominal 101.6).  The loop
    designs a cadence plateau below ω_z, rides it, and I_Eff comes out within 3 %."""
    o = _active(capsys, "hidden-road-inertia-7pct.yaml")
    plateau = next(x for x in o["experiments"] if x["experiment"] == "cadence_plateau")
    assert "below the transition" in plateau["change"], plateau["change"]
    by = {e["name"]: e for e in o["effects"]}
    assert by["inertia_error"]["params"]["I_Eff"] == pytest.approx(94.5, rel=0.03)
    assert by["drivetrain_compliance"]["params"]["K_Eff"] == pytest.approx(K_TRUE, rel=0.05)
    assert "torque_sensor_gain" not in by


def _clipped_copy(src: Path, dst: Path, at: float) -> Path:
    """``src`` with its torque clipped at ``at`` N·m, as a saturating channel writes
    it: every sample over the range reads the range."""
    lines = src.read_text().splitlines()
    out = [lines[0]]
    for line in lines[1:]:
        t, a, q = line.split(",")
        v = float(q)
        out.append(f"{t},{a},{min(v, at):.4f}")
    dst.write_text("\n".join(out) + "\n")
    dst.with_suffix(".yaml").write_text(src.with_suffix(".yaml").read_text())
    return dst


@pytest.mark.slow
def test_a_clipped_torque_channel_is_named_as_clipping_never_as_an_effect(tmp_path: Path):
    """Flat tops at one value: where most revolutions hold one, nothing is fitted and
    the report says the channel clips; where a few do, they are left out and the rest
    is analysed; an unclipped recording says nothing of clipping."""
    src = record(tmp_path / "lab.csv", I_Eff=60.0, K=4000.0, C=2.0, rpm=60, seconds=25)
    clean = discover(read_csv(src))
    assert "clipped" not in (clean.unexplained or {}) and not clean.input_warnings
    peak = max(float(x.split(",")[2]) for x in src.read_text().splitlines()[1:])
    full = discover(read_csv(_clipped_copy(src, tmp_path / "all.csv", 0.85 * peak)))
    assert full.effects == [] and not full.residual_explained
    clip = full.unexplained["clipped"]
    assert clip["refused"] and clip["at_Nm"] == pytest.approx(0.85 * peak, abs=1e-3)
    assert full.to_dict()["summary"].startswith("The torque channel is clipped")
    # A range just under the six highest pedal strokes' peaks: a few revolutions clip.
    q = np.array([float(x.split(",")[2]) for x in src.read_text().splitlines()[1:]])
    strokes = np.sort(q[: len(q) // 500 * 500].reshape(-1, 500).max(axis=1))
    some = discover(read_csv(_clipped_copy(src, tmp_path / "some.csv", strokes[-6] - 0.8)))
    assert any("clipped" in w for w in some.input_warnings), some.unexplained
    assert some.batch.n < clean.batch.n
    assert [e["name"] for e in some.effects] == [e["name"] for e in clean.effects]
