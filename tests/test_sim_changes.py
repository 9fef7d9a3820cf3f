"""The simulator's ``changes:``: a field that changes at a simulated time (issue #43's
chain that loosens, dynamometer whose gain shifts), on its sample, and refused by
name when it is not a field a run can change or out of its range."""

from __future__ import annotations

import numpy as np
import pytest
import yaml

from contract.errors import ConfigError
from rig.virtual import load_sim_config
from sim_hw.config import SimConfig
from sim_hw.rig import DT, VirtualRig

QUIET = {"sensors": {"force_noise_N": 0.0}, "brake": {"pot_noise_V": 0.0},
         "rider": {"variability_Nm": 0.0, "shape_variability": 0.0, "peak_jitter_deg": 0.0,
                   "warmup_s": 1.0}}


def _rig(changes: list[dict], **more) -> VirtualRig:
    return VirtualRig(SimConfig.model_validate({**QUIET, **more, "changes": changes}))


def _run(rig: VirtualRig, seconds: float, block: int = 100) -> dict[str, np.ndarray]:
    n = round(seconds / DT)
    for _ in range(n // block):
        rig.step_block(block)
    rig.step_block(n % block) if n % block else None
    return rig.truth.arrays()


def test_a_stiffness_change_lands_on_its_sample_whatever_the_blocks():
    plain = _run(_rig([]), 3.0)
    at = 1.2345
    a = _run(_rig([{"at_s": at, "set": {"drive.K_Eff": 2000.0}}]), 3.0, block=100)
    b = _run(_rig([{"at_s": at, "set": {"drive.K_Eff": 2000.0}}]), 3.0, block=37)
    k = round(at / DT)
    # Bit for bit the run without the change up to its sample; the same run however
    # the simulator's blocks fall; and the chain winds up further after (T/K grows).
    assert np.array_equal(a["theta1"][:k + 1], plain["theta1"][:k + 1])
    assert not np.array_equal(a["theta1"][k + 1:k + 3], plain["theta1"][k + 1:k + 3])
    assert np.array_equal(a["theta1"], b["theta1"])
    wind = lambda tr: np.mean(tr["theta1"][-1000:] - tr["theta2"][-1000:])  # noqa: E731
    assert wind(a) / wind(plain) == pytest.approx(3000.0 / 2000.0, rel=0.05)


def test_a_gain_change_scales_the_dynamometers_from_then_on():
    def forces(changes: list[dict]) -> np.ndarray:
        rig = _rig(changes)
        rows = []
        real = rig.sensors.read

        def keep(t, th, f):
            r = real(t, th, f)
            rows.append(r.forces)
            return r

        rig.sensors.read = keep          # type: ignore[method-assign]
        _run(rig, 2.0)
        return np.vstack(rows)

    plain, shifted = forces([]), forces([{"at_s": 1.0, "set": {"sensors.torque_gain": 1.06}}])
    assert np.array_equal(shifted[:1000], plain[:1000])
    assert np.allclose(shifted[1000:], 1.06 * plain[1000:])


def test_a_delay_that_starts_later_lags_from_its_sample():
    rig = _rig([{"at_s": 0.5, "set": {"sensors.torque_delay_s": 0.008}}])
    _run(rig, 1.0)
    assert rig.cfg.sensors.torque_delay_s == 0.008
    assert rig.changed == [(0.5, {"sensors.torque_delay_s": 0.008})]


def test_a_heating_brake_moves_the_resistance_and_the_pot():
    rig = _rig([{"at_s": 0.5, "set": {"brake.T_Eff": 25.0}}])
    v0 = rig.brake.pot_voltage()
    tr = _run(rig, 1.0)
    assert tr["resist"][400] == pytest.approx(SimConfig().brake.T_Eff, rel=1e-3)
    assert tr["resist"][-1] == pytest.approx(25.0, rel=1e-3)
    assert rig.brake.pot_voltage() > v0


@pytest.mark.parametrize("entry,said", [
    ({"at_s": 30, "set": {"drive.K_Eff": -5}}, "changes[0] (at_s 30): drive.K_Eff"),
    ({"at_s": 30, "set": {"drive.freewheel": True}}, "'drive.freewheel': not a field"),
    ({"at_s": 30, "set": {"drive.K_Eff": None}}, "rigid drive compliant"),
    ({"at_s": 30, "set": {"sensors.torque_gain": 9}}, "sensors.torque_gain"),
    ({"at_s": -1, "set": {"drive.K_Eff": 2000}}, "at_s"),
    ({"at_s": 30, "set": {}}, "set"),
])
def test_a_bad_change_is_refused_naming_its_entry(tmp_path, entry, said):
    f = tmp_path / "sim.yaml"
    f.write_text(yaml.safe_dump({"changes": [entry]}))
    with pytest.raises(ConfigError) as e:
        load_sim_config(str(f), {})
    assert str(f) in str(e.value) and said in str(e.value), str(e.value)
