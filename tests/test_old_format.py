"""Recordings made before ``/crank/sample`` still read, export and analyse the same.

``fixtures/old-format-2026-12-17.mcap`` was recorded by the daemon as it was
on 2026-12-17 (commit 8136d97), before one message per sample: torque and
angle on ``/crank/torque`` and ``/crank/angle``, the pedals on ``/pedals``
(``ergorig virtual-rig --duration 6.5 --fast --sim-config
fixtures/old-format-2026-12-17.sim.yaml``: 110 rpm, 11 cycles).  Its raw
frames are replayed through today's daemon into a new-format recording; the
two must give the same samples and the same analysis.  The torque is the same to
the last bit; the angle within rounding (1e-12 rad): the old daemon re-based it at
each slice, today's at every 50th sample (``daq.derive.ANCHOR_SAMPLES``), so the
last bit of a live recording's angle no longer depends on how its frames were
sliced.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import orjson
import pytest
from mcap.reader import make_reader

from calibration.files import load_calibration
from contract import streams as S
from ergorig.main import main
from pipeline.analyze import analyze
from pipeline.recording import read_mcap
from rig.config import RigConfig
from rig.session import daemon_session

OLD = Path(__file__).parent / "fixtures" / "old-format-2026-12-17.mcap"


def _channels(path: Path) -> set[str]:
    with open(path, "rb") as fh:
        summ = make_reader(fh).get_summary()
    assert summ is not None
    return {c.topic for c in summ.channels.values()}


def _replayed(tmp_path: Path) -> Path:
    """The old file's raw frames through today's daemon, with its calibration."""
    import can

    with open(OLD, "rb") as fh:
        reader = make_reader(fh)
        meta = next(m for m in reader.iter_metadata() if m.name == "ergorig").metadata
        fh.seek(0)
        slices = [orjson.loads(m.data) for _s, _c, m in
                  make_reader(fh).iter_messages(topics=[S.CAN_FRAMES.ch])]
    cal_file = tmp_path / "calibration-virtual.yaml"
    cal_file.write_text(meta["calibration"], encoding="utf-8")
    cal = load_calibration(cal_file, rig_id="virtual")
    cfg = RigConfig(zenoh={"enabled": False}, recording={"directory": str(tmp_path / "new")},
                    drive=json.loads(meta["nominal_model"]))
    with can.Bus(interface="virtual", channel="old-format") as bus, \
            daemon_session(cfg, bus, cal) as s:
        for d in slices:
            s.daemon.process([can.Message(timestamp=ts, arbitration_id=i, is_extended_id=x,
                                          is_error_frame=e, data=bytes.fromhex(h))
                              for ts, i, x, e, h in zip(d["timestamp"], d["id"], d["extended"],
                                                        d["error"], d["data"], strict=True)])
        s.daemon.finish()
        assert s.recorder is not None
        return s.recorder.path


@pytest.fixture(scope="module")
def both(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    return OLD, _replayed(tmp_path_factory.mktemp("old-format"))


def test_the_fixture_is_the_old_format_and_today_writes_the_new(both):
    old, new = both
    assert {"/crank/torque", "/crank/angle", "/pedals"} <= _channels(old)
    assert S.CRANK_SAMPLE.ch not in _channels(old)
    assert S.CRANK_SAMPLE.ch in _channels(new)
    assert not {"/crank/torque", "/crank/angle", "/pedals"} & _channels(new)


def test_old_and_new_recordings_hold_the_same_samples(both):
    a, b = (read_mcap(p) for p in both)
    assert len(a.t) == len(b.t) > 6000
    np.testing.assert_array_equal(a.torque, b.torque)
    np.testing.assert_array_equal(np.isnan(a.angle), np.isnan(b.angle))
    np.testing.assert_allclose(a.angle, b.angle, rtol=0, atol=1e-12)
    assert a.nominal == b.nominal


def _same(a: object, b: object, where: str = "") -> None:
    """Equal structure and text, integers exact, floats within what rounding moves a
    fit's end point (the replay's angle, 3e-14 rad off, moved the compliant fit's
    standard errors by 1.7e-7 of themselves and its residual curve by 6e-12°)."""
    if isinstance(a, dict) and isinstance(b, dict):
        assert a.keys() == b.keys(), where
        for k in a:
            _same(a[k], b[k], f"{where}.{k}")
    elif isinstance(a, list) and isinstance(b, list):
        assert len(a) == len(b), where
        for i, (x, y) in enumerate(zip(a, b, strict=True)):
            _same(x, y, f"{where}[{i}]")
    elif isinstance(a, float) and isinstance(b, float):
        assert a == pytest.approx(b, rel=1e-6, abs=1e-10, nan_ok=True), where
    else:
        assert a == b, where


def test_old_and_new_recordings_analyse_to_the_same_numbers(both):
    a, b = (analyze(read_mcap(p), 110.0).to_dict() for p in both)
    for d in (a, b):
        d.pop("source")
    _same(a, b)
    assert a["selected_cycles"]["count"] == 10


def test_export_reads_the_old_format(tmp_path, capsys):
    out = tmp_path / "old.csv"
    assert main(["export", str(OLD), "--csv", str(out), "--json"]) == 0
    rows = out.read_text().splitlines()
    assert rows[0] == "t_s,crank_angle_deg,crank_torque_Nm" and len(rows) > 6000
    json.loads(capsys.readouterr().out)
