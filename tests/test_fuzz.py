"""Fuzzing the inputs the outside world controls: only clear, typed errors.

Bounded (a few hundred examples each) so that CI stays fast; every failure
must be an :class:`~contract.errors.ErgorigError` with a message, never a
crash or a traceback from deep inside.
"""

from __future__ import annotations

import string
from pathlib import Path

import yaml
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from calibration.files import load_calibration
from contract.config import load_config
from contract.errors import DecodeError, ErgorigError
from daq import codec as C
from pipeline.recording import read
from rig.config import RigConfig

CODEC = C.load_codec()
FUZZ = settings(max_examples=300, deadline=None,
                suppress_health_check=[HealthCheck.function_scoped_fixture])

yaml_scalars = st.one_of(st.none(), st.booleans(), st.integers(-10**6, 10**6),
                         st.floats(allow_nan=True, allow_infinity=True),
                         st.text(string.printable, max_size=20))
yaml_values = st.recursive(yaml_scalars, lambda inner: st.one_of(
    st.lists(inner, max_size=4), st.dictionaries(st.text(string.ascii_letters + "_", min_size=1,
                                                         max_size=12), inner, max_size=4)),
    max_leaves=12)
known_keys = st.sampled_from(sorted(RigConfig.model_fields))


@FUZZ
@given(fid=st.sampled_from([*sorted(CODEC.layouts), 0x555]), data=st.binary(max_size=12))
def test_codec_decode_never_crashes(fid: int, data: bytes):
    try:
        out = CODEC.decode(fid, data)
    except DecodeError as e:
        assert str(e)
    else:
        assert set(out) >= {"Seq", "Checksum"}


@FUZZ
@given(doc=st.dictionaries(st.one_of(known_keys, st.text(string.ascii_letters, min_size=1,
                                                           max_size=10)),
                           yaml_values, max_size=5))
def test_rig_config_loader_gives_clear_errors(tmp_path: Path, doc: dict):
    p = tmp_path / "rig.yaml"
    p.write_text(yaml.safe_dump(doc))
    try:
        load_config(RigConfig, str(p), env_prefix="ERGORIG_FUZZ_")
    except ErgorigError as e:
        assert str(p) in str(e)


@FUZZ
@given(text=st.one_of(st.text(max_size=300), st.builds(yaml.safe_dump, yaml_values)))
def test_calibration_loader_gives_clear_errors(tmp_path: Path, text: str):
    p = tmp_path / "cal.yaml"
    p.write_text(text, encoding="utf-8")
    try:
        load_calibration(p, require_pot=False)
    except ErgorigError as e:
        assert str(p) in str(e)


csv_cell = st.one_of(st.floats(allow_nan=True, allow_infinity=True).map(repr),
                     st.text(string.printable.replace("\n", "").replace("\r", ""), max_size=8))


@FUZZ
@given(header=st.lists(st.sampled_from(["t_s", "crank_angle_deg", "crank_torque_Nm", "x",
                                        "t_eff_Nm", ""]), min_size=0, max_size=5),
       rows=st.lists(st.lists(csv_cell, min_size=0, max_size=5), max_size=30),
       sidecar=yaml_values)
def test_csv_and_sidecar_reader_gives_clear_errors(tmp_path: Path, header: list, rows: list,
                                                   sidecar):
    p = tmp_path / "rec.csv"
    p.write_text("\n".join([",".join(header), *(",".join(r) for r in rows)]) + "\n")
    p.with_suffix(".yaml").write_text(yaml.safe_dump(sidecar))
    try:
        read(p)
    except ErgorigError as e:
        assert str(e)
