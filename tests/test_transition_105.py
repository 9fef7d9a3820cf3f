"""The paper's Monark transition measured 105 rpm against eq. 7's 114.7: on a virtual
Monark whose chain is soft enough to put it there, while the analysis is told the
nominal 3000 N·m/rad, discover names the stiffness, not an inertia error with a gain
(which is what it named before a compliant nominal's K could be refitted)."""

from __future__ import annotations

import math
from pathlib import Path

import pytest

from contract import paper
from contract.config import deep_merge
from discovery_service.parallel import fit_in_processes
from harness import reproduce
from pipeline.discovery import discover
from pipeline.recording import read_mcap
from pipeline.transfer import transition_rpm
from rig.virtual import load_sim_config, record_simulation


@pytest.mark.slow
@pytest.mark.timeout(600)
def test_discover_names_a_soft_chain_not_an_inertia_error(tmp_path: Path):
    # The stiffness whose zero ω_z = √(K/I_load) sits at 105 rpm on the Monark's load side.
    K = round((105.0 * math.pi / 15) ** 2 * (paper.I_EFF_MONARK - 0.06))
    soft = {"drive": {"K_Eff": K}}
    assert transition_rpm(K, 5.2 - 0.06) == pytest.approx(105.0, abs=0.5)
    nom = reproduce.nominal("monark", 20.7)
    sim = load_sim_config(None, deep_merge(
        {"preset": "monark", "seed": 32, "brake": {"T_Eff": 28.7},
         "rider": {"plan": [{"rpm": 65, "duration_s": 25}, {"rpm": 85, "duration_s": 3600}]}},
        soft))
    rec = read_mcap(record_simulation(sim, tmp_path, 50.0, condition="soft-chain", nominal=nom))
    d = discover(rec, fit_all=fit_in_processes()).to_dict()
    names = [e["name"] for e in d["effects"]]
    assert names == ["drivetrain_compliance"], d["effects"]
    e = d["effects"][0]
    assert e["params"]["K_Eff"] == pytest.approx(K, rel=0.05)
    assert "not the nominal 3000" in e["evidence"]
