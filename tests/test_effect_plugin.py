"""A lab's own effect, added as a package of its own: discovery finds it.

The package is ``tests/fixtures/effect_plugin`` (one file and a pyproject that
registers it in the ``ergorig.effects`` entry-point group).  Each test installs it
as an installer would, the package and its ``.dist-info`` with the entry point in a
site directory of its own, and runs ergorig in a process with that directory on
its path: nothing is registered in this process, and the engine is not touched.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

PLUGIN = Path(__file__).parent / "fixtures" / "effect_plugin"
ENTRY = "crank_locked_load = ergorig_crank_load:CrankLockedLoad"


def install(site: Path, entry: str = ENTRY) -> Path:
    """What ``pip install tests/fixtures/effect_plugin`` leaves in site-packages."""
    site.mkdir(parents=True, exist_ok=True)
    shutil.copytree(PLUGIN / "ergorig_crank_load", site / "ergorig_crank_load")
    info = site / "ergorig_crank_load-0.1.0.dist-info"
    info.mkdir()
    (info / "METADATA").write_text("Metadata-Version: 2.1\nName: ergorig-crank-load\n"
                                   "Version: 0.1.0\n")
    (info / "entry_points.txt").write_text(f"[ergorig.effects]\n{entry}\n")
    return site


def run(args: list[str], site: Path | None) -> subprocess.CompletedProcess[str]:
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
    if site is not None:
        env["PYTHONPATH"] = str(site)
    return subprocess.run([sys.executable, *args], env=env, capture_output=True, text=True,
                          check=False)


def test_an_installed_effect_joins_the_library_after_the_built_ins(tmp_path: Path):
    site = install(tmp_path / "site")
    code = ("from pipeline.discovery import effects as fx\n"
            "from pipeline.discovery.models import EFFECTS, HINTS, TORQUE_SCALED\n"
            "import json\n"
            "print(json.dumps({'names': EFFECTS, 'hints': HINTS, 'scaled': TORQUE_SCALED,\n"
            "                  'load': [type(fx.get(n)).__module__ for n in fx.names()][-1]}))")
    with_it, without = run(["-c", code], site), run(["-c", code], None)
    assert with_it.returncode == 0, with_it.stderr
    got, base = json.loads(with_it.stdout), json.loads(without.stdout)
    assert got["names"] == [*base["names"], "crank_locked_load"]
    assert got["load"] == "ergorig_crank_load"
    assert base["load"].startswith("pipeline.discovery.effects.")
    assert "crank_load_order" in got["hints"]
    # Its torques scale with a dynamometer gain, as the library's do (Param.torque_scaled).
    assert {"lock_a_Nm", "lock_b_Nm"} <= set(got["scaled"]) - set(base["scaled"])


@pytest.mark.parametrize("entry, says", [
    ("crank_locked_load = ergorig_crank_load:Missing", "cannot load"),
    ("crank_locked_load = ergorig_crank_load:ORDER_HINT", "must be a"),
    ("twice = pipeline.discovery.effects.compliance:Compliance", "already registered"),
    ("stiff_crank = ergorig_crank_load.clash:Clash", "K_Eff already used by drivetrain_compliance"),
    ("bare = pipeline.discovery.effects.base:Effect", "with a name"),
    ("other = pipeline.discovery.models:Spec", "must be a"),
])
def test_a_broken_effect_package_is_named_not_half_loaded(tmp_path: Path, entry: str,
                                                          says: str):
    site = install(tmp_path / "site", entry)
    r = run(["-c", "import pipeline.discovery"], site)
    assert r.returncode != 0
    assert "ergorig.effects" in r.stderr and says in r.stderr, r.stderr[-600:]


@pytest.fixture(scope="module")
def crank_locked(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, dict]:
    """A rigid road recording with a load locked to the crank (seed 23: 4.16 N·m at
    crank order 1, phase 44.9°), an effect the library does not have."""
    from rig.virtual import record_scenario
    from sim_hw.concealed import scenario

    sc = scenario("outside:crank_locked_load", 23)
    return record_scenario(sc, tmp_path_factory.mktemp("crank_locked")), sc.sim["load"]


@pytest.mark.slow
def test_discovery_finds_the_installed_effect_in_a_recording(tmp_path: Path, crank_locked):
    path, truth = crank_locked
    r = run(["-m", "ergorig.main", "discover", str(path), "--json"], install(tmp_path / "site"))
    assert r.returncode == 0, r.stdout[-800:] + r.stderr[-800:]
    out = json.loads(r.stdout)
    assert [e["name"] for e in out["effects"]] == ["crank_locked_load"], out["summary"]
    p = out["effects"][0]["params"]
    assert p["order"] == truth["periodic_order"]
    assert p["amplitude_Nm"] == pytest.approx(truth["periodic_Nm"], rel=0.05)
    assert abs((p["phase_deg"] - truth["periodic_phase_deg"] + 180) % 360 - 180) < 5
    assert out["residual_explained"] is True
    assert out["effects"][0]["identified"] is True


@pytest.mark.slow
def test_without_it_the_same_recording_is_left_unexplained(crank_locked):
    path, _ = crank_locked
    r = run(["-m", "ergorig.main", "discover", str(path), "--json"], None)
    assert r.returncode == 0, r.stdout[-800:] + r.stderr[-800:]
    out = json.loads(r.stdout)
    assert out["effects"] == [], out["summary"]
    assert out["residual_explained"] is False
    assert out["unexplained"]["locked_to"] == "crank angle"
