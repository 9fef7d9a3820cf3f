"""Typed configuration: unknown keys and bad values are clear errors naming
the file and field; precedence is defaults < file < environment < CLI."""

from __future__ import annotations

from pathlib import Path

import pytest

from contract.config import load_config
from contract.errors import ConfigError
from rig.config import RigConfig
from rig.virtual import load_sim_config


def test_unknown_key_names_file_and_field(tmp_path: Path):
    f = tmp_path / "rig.yaml"
    f.write_text("rig_id: lab1\nzenoh:\n  lisen: [tcp/127.0.0.1:7447]\n")
    with pytest.raises(ConfigError) as e:
        load_config(RigConfig, f)
    assert str(f) in str(e.value) and "zenoh.lisen" in str(e.value) and "unknown key" in str(e.value)


def test_out_of_range_value_names_the_range(tmp_path: Path):
    f = tmp_path / "rig.yaml"
    f.write_text("crank_length_m: 1.7\n")
    with pytest.raises(ConfigError) as e:
        load_config(RigConfig, f)
    msg = str(e.value)
    assert "crank_length_m" in msg and "0.25" in msg and "1.7" in msg


def test_yaml_syntax_error_names_the_line(tmp_path: Path):
    f = tmp_path / "rig.yaml"
    f.write_text("rig_id: lab1\nbus: {interface: socketcan\n")
    with pytest.raises(ConfigError, match=r"rig\.yaml:\d+: not valid YAML"):
        load_config(RigConfig, f)


def test_precedence_defaults_file_env_cli(tmp_path: Path):
    f = tmp_path / "rig.yaml"
    f.write_text("rig_id: fromfile\ncrank_length_m: 0.175\nzenoh: {listen: [tcp/127.0.0.1:1]}\n")
    env = {"ERGORIG_CRANK_LENGTH_M": "0.172", "ERGORIG_ZENOH__LISTEN": "[tcp/127.0.0.1:2]"}
    cfg = load_config(RigConfig, f, env_prefix="ERGORIG_", environ=env,
                      overrides={"zenoh": {"listen": ["tcp/127.0.0.1:3"]}})
    assert cfg.rig_id == "fromfile"            # file over default
    assert cfg.crank_length_m == 0.172         # environment over file
    assert cfg.zenoh.listen == ["tcp/127.0.0.1:3"]  # command line over environment
    assert cfg.tdc_offset_deg == 0.0           # default


def test_defaults_are_loopback_without_multicast():
    cfg = RigConfig()
    assert cfg.zenoh.listen == ["tcp/127.0.0.1:7447"] and cfg.zenoh.multicast_scouting is False
    assert cfg.bus.interface != "udp_multicast"


def test_udp_multicast_is_not_an_accepted_interface():
    with pytest.raises(ConfigError, match=r"bus\.interface"):
        load_config(RigConfig, overrides={"bus": {"interface": "udp_multicast"}})


def test_sim_config_presets_and_errors(tmp_path: Path):
    assert load_sim_config(None, {"preset": "monark"}).drive.I_Eff == 5.2
    assert load_sim_config(None).drive.I_Eff == 101.6
    f = tmp_path / "sim.yaml"
    f.write_text("drive: {I_Crk: 200}\n")
    with pytest.raises(ConfigError, match=r"drive\.I_Crk"):
        load_sim_config(str(f))


def test_every_shipped_config_validates():
    from calibration.files import load_calibration

    root = Path(__file__).parent.parent / "deploy"
    rigs = sorted((root / "config").glob("*.yaml"))
    assert rigs, "deploy/config ships example rig configs"
    for p in rigs:
        load_config(RigConfig, p)
    for p in sorted((root / "calibration").glob("example-*.yaml")):
        load_calibration(p)
    for p in sorted((root / "sim").glob("*.yaml")):
        load_sim_config(str(p))
    from calibration.wizard import load_plan

    for kind in ("pot", "stiffness"):
        load_plan(kind, str(root / "calibration" / f"{kind}-plan.yaml"))
    import json

    import zenoh

    zs = sorted((root / "zenoh").glob("*.json5"))
    assert len(zs) >= 3
    for p in zs:
        zenoh.Config.from_file(str(p))            # Zenoh's own parser and schema
    json.loads((root / "foxglove" / "ergorig-live.json").read_text())
    for unit in [*root.glob("*.service"), *root.glob("*/*.service")]:
        text = unit.read_text()
        assert "[Service]" in text and "ExecStart=" in text, unit


@pytest.mark.parametrize("key", ["interface", "Interface", "bustype", "channel", "bitrate"])
def test_bus_options_never_override_the_typed_fields(tmp_path: Path, key: str):
    f = tmp_path / "rig.yaml"
    f.write_text(f"bus:\n  interface: socketcan\n  options: {{{key}: udp_multicast}}\n")
    with pytest.raises(ConfigError, match=r"bus.options.*set by bus.interface"):
        load_config(RigConfig, f)
