"""Export: the interchange CSV + sidecar round-trips, and raw frames become
candump/ASC logs that python-can replays frame for frame."""

from __future__ import annotations

from pathlib import Path

import can
import numpy as np
import pytest

from contract.errors import InputDataError
from ergorig.commands.export import write_can_log, write_interchange
from pipeline.recording import read_csv, read_mcap
from rig.config import RigConfig
from rig.session import daemon_session
from sim_hw.rig import VirtualRig
from tests.helpers import noiseless_sim


@pytest.fixture(scope="module")
def recording(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, list[can.Message]]:
    tmp = tmp_path_factory.mktemp("rec")
    rig = VirtualRig(noiseless_sim())
    cfg = RigConfig(zenoh={"enabled": False}, recording={"directory": str(tmp)})
    frames: list[can.Message] = []
    with daemon_session(cfg, None, None) as s:  # type: ignore[arg-type]
        for _ in range(300):
            f = rig.step_block(10)
            frames += f
            s.daemon.process(f)
        s.daemon.finish()
        path = s.recorder.path  # type: ignore[union-attr]
    return path, frames


def test_interchange_round_trip(recording, tmp_path: Path):
    path, _ = recording
    rec = read_mcap(path)
    out = write_interchange(rec, tmp_path / "rec.csv")
    back = read_csv(out)
    assert len(back.t) == len(rec.t) == 3000
    np.testing.assert_allclose(back.torque, rec.torque, atol=1e-5)
    np.testing.assert_allclose(back.angle - back.angle[0], rec.angle - rec.angle[0], atol=1e-6)
    assert back.nominal.I_Eff == rec.nominal.I_Eff and back.sample_rate_hz == 1000.0
    assert out.read_text().splitlines()[0] == "t_s,crank_angle_deg,crank_torque_Nm"


@pytest.mark.parametrize("suffix", [".log", ".asc"])
def test_can_logs_replay_through_python_can(recording, tmp_path: Path, suffix: str):
    path, frames = recording
    out = tmp_path / f"frames{suffix}"
    assert write_can_log(path, out) == len(frames)
    replayed = list(can.LogReader(str(out)))
    assert len(replayed) == len(frames)
    for a, b in zip(replayed[::97], frames[::97], strict=True):
        assert a.arbitration_id == b.arbitration_id and bytes(a.data) == bytes(b.data)


@pytest.mark.parametrize("body,match", [
    ("t_s,crank_angle_deg\n0,0\n", "missing column"),
    ("t_s,crank_angle_deg,crank_torque_Nm\n" + "".join(
        f"{i / 1000},{i * 0.36 % 360},20\n" for i in range(20)).replace("0.005,", "0.004,", 1),
     "not increasing"),
    ("t_s,crank_angle_deg,crank_torque_Nm\n" + "".join(
        f"{i / 1000},{i * 0.36 % 360},{'nan' if i == 7 else 20}\n" for i in range(20)),
     r":9 \[crank_torque_Nm\]"),
    ("t_s,crank_angle_deg,crank_torque_Nm\n" + "".join(
        f"{i / 500},{i * 0.36 % 360},20\n" for i in range(20)), "does not match"),
    ("t_s,crank_angle_deg,crank_torque_Nm\n" + "".join(
        f"{(i + (5 if i > 10 else 0)) / 1000},{i * 0.36 % 360},20\n" for i in range(20)), "gap"),
])
def test_malformed_csv_is_a_clear_error(tmp_path: Path, body: str, match: str):
    p = tmp_path / "x.csv"
    p.write_text(body)
    (tmp_path / "x.yaml").write_text("sample_rate_hz: 1000\nmodel: {kind: rigid, I_Eff: 5.2, "
                                     "T_Eff: 20.7}\n")
    with pytest.raises(InputDataError, match=match):
        read_csv(p)


def test_sidecar_errors_name_the_field(tmp_path: Path):
    p = tmp_path / "x.csv"
    p.write_text("t_s,crank_angle_deg,crank_torque_Nm\n0,0,1\n")
    (tmp_path / "x.yaml").write_text("sample_rate_hz: 1000\nmodel: {kind: stiff, I_Eff: 5.2}\n")
    with pytest.raises(InputDataError, match=r"model\.kind"):
        read_csv(p)
