"""The stiffness the wizard measures flows on (#16 item 5): it becomes the
recording's nominal K_Eff, marked as measured, and the compliant fit's start;
without one, analysis says it assumed the paper's chain, never silently."""

from __future__ import annotations

from pathlib import Path

import pytest
import yaml

from pipeline.analyze import analyze
from pipeline.recording import read_mcap
from rig.virtual import load_sim_config, run_virtual_rig, write_virtual_calibration


@pytest.mark.slow
@pytest.mark.timeout(180)
def test_a_measured_stiffness_is_the_recordings_nominal_and_the_fits_start(tmp_path: Path):
    sim = {"drive": {"K_Eff": 4200.0}}
    cal = write_virtual_calibration(load_sim_config(None, sim), "virtual", tmp_path)
    c = yaml.safe_load(cal.read_text())
    c["stiffness"] = {"K_Eff": 4150.0, "r2": 0.999}     # as `calibrate stiffness` writes it
    cal.write_text(yaml.safe_dump(c))
    s = run_virtual_rig(20.0, tmp_path / "a", realtime=False, calibration=str(cal),
                        sim_overrides=sim, overrides={"zenoh": {"enabled": False}})
    rec = read_mcap(s["mcap"])
    assert (rec.nominal.kind, rec.nominal.K_Eff, rec.nominal.K_Eff_source) == \
        ("compliant", 4150.0, "measured")
    a = analyze(rec).to_dict()
    assert a["models"]["compliant"]["K_Eff_start"] == {"value": 4150.0, "source": "measured"}
    assert a["models"]["compliant"]["params"]["K_Eff"] == pytest.approx(4200.0, rel=0.05)
    assert not any("K_Eff" in w for w in a["warnings"])
    # Without a stiffness anywhere, the start is said to be assumed.
    s = run_virtual_rig(20.0, tmp_path / "b", realtime=False, sim_overrides=sim,
                        overrides={"zenoh": {"enabled": False}})
    b = analyze(read_mcap(s["mcap"])).to_dict()
    assert b["models"]["compliant"]["K_Eff_start"]["source"] == "assumed"
    assert any("no K_Eff measured or configured" in w for w in b["warnings"])
