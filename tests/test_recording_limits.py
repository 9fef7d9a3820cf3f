"""Impossible samples never silently enter a fit (#17 item 6).

A torque beyond what the dynamometers can report is refused with its line
in an interchange CSV, and excluded and counted in an MCAP recording; an
encoder spike is excluded and counted.  Analysis then gives the same
answer as without them, and says what it left out.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import cantools
import numpy as np
import pytest
import yaml

from contract import cdr
from contract import limits as L
from contract import streams as S
from contract.errors import InputDataError
from daq import codec as C
from ergorig.main import main
from pipeline import recording as R
from rig.config import RigConfig


def test_the_limit_is_the_dbcs_declared_range():
    db = cantools.database.load_file(str(C.DBC_PATH))
    for msg in ("PEDAL_R", "PEDAL_L"):
        for sig in ("ForceNormal", "ForceTangential"):
            s = db.get_message_by_name(msg).get_signal_by_name(sig)
            assert max(abs(s.minimum), abs(s.maximum)) == L.DBC_FORCE_LIMIT_N
    assert RigConfig.model_fields["crank_length_m"].metadata[1].le == L.MAX_CRANK_LENGTH_M


def _csv(tmp_path: Path, torque_at: dict[int, float], spikes: tuple[int, ...] = ()) -> Path:
    fs, n = 1000.0, 20_000
    t = np.arange(n) / fs
    theta = 2 * math.pi * 1.0 * t + 0.05 * np.sin(4 * math.pi * t)
    tq = 20 + 15 * np.sin(2 * theta)
    ang = np.degrees(theta) % 360
    for k, v in torque_at.items():
        tq[k] = v
    for k in spikes:
        ang[k] = (ang[k] + 90) % 360
    p = tmp_path / "rec.csv"
    with open(p, "w") as fh:
        fh.write("t_s,crank_angle_deg,crank_torque_Nm\n")
        for row in zip(t, ang, tq, strict=True):
            fh.write(f"{row[0]:.6f},{row[1]:.6f},{row[2]:.6f}\n")
    (tmp_path / "rec.yaml").write_text(yaml.safe_dump({
        "sample_rate_hz": fs, "model": {"I_Eff": 101.6, "T_Eff": 20.0}}))
    return p


@pytest.mark.parametrize("value", [1e30, 5000.0, -2000.0])
def test_an_impossible_torque_in_a_csv_is_refused_with_its_line(tmp_path: Path, value: float,
                                                                 capsys):
    p = _csv(tmp_path, {1234: value})
    with pytest.raises(InputDataError) as e:
        R.read_csv(p)
    msg = str(e.value)
    assert f"{p}:1236 [crank_torque_Nm]" in msg and f"{value:g}" in msg
    assert main(["analyze", str(p), "--json"]) == 2
    assert ":1236 [crank_torque_Nm]" in json.loads(capsys.readouterr().out)["error"]


def test_a_torque_within_the_range_is_kept(tmp_path: Path):
    rec = R.read_csv(_csv(tmp_path, {1234: 300.0}))
    assert rec.torque[1234] == 300.0 and rec.excluded == {} and rec.warnings == []


def test_encoder_spikes_are_excluded_and_counted(tmp_path: Path):
    rec = R.read_csv(_csv(tmp_path, {}, spikes=(500, 7000, 12_345)))
    assert rec.excluded == {"angle": 3}
    assert np.isnan(rec.angle[[500, 7000, 12_345]]).all()
    assert np.isfinite(rec.angle).sum() == len(rec.angle) - 3
    assert "3 crank-angle sample(s)" in rec.warnings[0]


@pytest.mark.slow
def test_an_impossible_torque_in_a_recording_is_excluded_counted_and_changes_nothing(
        tmp_path: Path):
    from mcap.reader import make_reader
    from mcap.writer import Writer

    from rig.virtual import run_virtual_rig

    s = run_virtual_rig(20.0, tmp_path / "a", realtime=False,
                        overrides={"zenoh": {"enabled": False}})
    src = Path(s["mcap"])
    forged = tmp_path / "forged.mcap"
    with open(src, "rb") as fi, open(forged, "wb") as fo:
        reader = make_reader(fi)
        w = Writer(fo)
        w.start()
        summ = reader.get_summary()
        assert summ is not None
        ids = {}
        for sid, sc in summ.schemas.items():
            ids[sid] = w.register_schema(sc.name, sc.encoding, sc.data)
        chans = {cid: w.register_channel(c.topic, c.message_encoding, ids.get(c.schema_id, 0),
                                         dict(c.metadata)) for cid, c in summ.channels.items()}
        for m in reader.iter_metadata():
            w.add_metadata(m.name, dict(m.metadata))
        lay = S.CRANK_SAMPLE.cdr
        assert lay is not None
        for sc, ch, m in reader.iter_messages():
            data = m.data
            if ch.topic == S.CRANK_SAMPLE.ch:
                d = cdr.decode(sc, ch, data)
                if d["seq"] in (5000, 9000):
                    d["torque"] = 1e30 if d["seq"] == 5000 else 5000.0
                    data = lay.pack({k: [np.nan if v is None else v] for k, v in d.items()},
                                    1)[0]
            w.add_message(chans[m.channel_id], m.log_time, data, m.publish_time)
        w.finish()
    clean, bad = R.read_mcap(src), R.read_mcap(forged)
    assert bad.excluded == {"torque": 2} and np.isnan(bad.torque[[5000, 9000]]).all()
    from pipeline.analyze import analyze

    a, b = analyze(clean).to_dict(), analyze(bad).to_dict()
    pa, pb = a["models"]["compliant"]["params"], b["models"]["compliant"]["params"]
    assert pb["T_Eff"] == pytest.approx(pa["T_Eff"], rel=2e-3)
    assert pb["K_Eff"] == pytest.approx(pa["K_Eff"], rel=2e-3)
    assert any("2 torque sample(s)" in w for w in b["warnings"])
