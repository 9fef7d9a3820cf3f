"""End to end in one process: virtual rig → daemon → Zenoh + MCAP, with the
simulator's ground truth as the reference."""

from __future__ import annotations

import json
import threading
from pathlib import Path

import numpy as np
import pytest
import zenoh
from mcap.reader import make_reader

from daq.config import ZenohConfig
from daq.daemon import Daemon
from daq.publisher import zenoh_config
from pipeline.recording import read_mcap
from rig.config import RigConfig
from rig.session import daemon_session
from rig.virtual import run_virtual_rig
from sim_hw.rig import VirtualRig
from tests.helpers import mcap_channel, noiseless_sim, truth_residual, wait_port


def _feed(daemon: Daemon, rig: VirtualRig, seconds: float, block: int = 7) -> None:
    n = round(seconds * 1000)
    done = 0
    while done < n:
        k = min(block, n - done)
        daemon.process(rig.step_block(k))
        done += k
    daemon.finish()


# The road drive in the fast tier, the Monark's (the same path, other numbers) in the slow.
@pytest.mark.parametrize("preset", ["road", pytest.param("monark", marks=pytest.mark.slow)])
def test_daemon_equals_ground_truth_within_quantisation(tmp_path: Path, preset: str):
    sim = noiseless_sim(preset=preset, sensors={"tdc_offset_deg": 1.5})
    rig = VirtualRig(sim)
    cfg = RigConfig(zenoh={"enabled": False}, tdc_offset_deg=1.5,
                    recording={"directory": str(tmp_path)})
    with daemon_session(cfg, None, None) as s:  # type: ignore[arg-type]
        _feed(s.daemon, rig, 12.0)
        summary = s.daemon.summary()
    assert summary["samples"] == 12000 and summary["drops"] == 0
    rec = read_mcap(Path(summary["mcap"]))
    true_tq = rig.truth.arrays()["torque"]
    err = rec.torque - true_tq
    # 0.05 N force resolution and 12-bit pedal angles: a few hundredths of a N·m.
    assert np.sqrt(np.mean(err ** 2)) < 0.05 and np.abs(err).max() < 0.2
    _, true_res = truth_residual(rig)
    res = mcap_channel(Path(summary["mcap"]), "/crank/residual")
    seq = np.array([r["seq"] for r in res])
    val = np.array([r["value"] for r in res])
    ok = np.isfinite(true_res[seq])
    assert ok.sum() > 9000
    # 14-bit encoder, q = 0.022°: one step in the angle itself, and up to one
    # more through the interpolated TDC time that sets the residual's line.
    q = 360 / sim.sensors.encoder_counts
    d = val[ok] - true_res[seq][ok]
    assert np.abs(d).max() < 2.5 * q and np.sqrt(np.mean(d ** 2)) < 1.0 * q
    cad = mcap_channel(Path(summary["mcap"]), "/crank/cadence")
    assert np.mean([c["value"] for c in cad]) == pytest.approx(60, abs=1.0)


def test_virtual_rig_realtime_publishes_and_records(tmp_path: Path, free_port: int):
    ep = f"tcp/127.0.0.1:{free_port}"
    got: dict[str, list] = {"torque": [], "residual": [], "status": [], "sample": []}
    lock = threading.Lock()

    def on_sample(s: zenoh.Sample) -> None:
        topic = str(s.key_expr).split("/", 2)[2]
        name = {"crank/torque": "torque", "crank/residual": "residual",
                "status": "status", "crank/sample": "sample"}.get(topic)
        if name:
            assert str(s.encoding) == "application/json"
            with lock:
                got[name].append(json.loads(s.payload.to_bytes()))

    result: dict = {}

    def run() -> None:
        result.update(run_virtual_rig(10.0, tmp_path, zenoh_listen=[ep]))

    th = threading.Thread(target=run)
    th.start()
    client = ZenohConfig(mode="client", listen=[], connect=[ep])
    wait_port(free_port, th.is_alive)     # readiness: the daemon's endpoint listens
    with zenoh.open(zenoh_config(client)) as sub_session:
        sub = sub_session.declare_subscriber("ergorig/virtual/**", on_sample)
        th.join(timeout=60)
        sub.undeclare()
    assert not th.is_alive()
    assert result["samples"] == 10000 and result["drops"] == 0
    # The subscriber joined ~1 s late; it must have seen the rest live.
    n_torque = sum(len(b["seq"]) for b in got["torque"])
    assert n_torque > 7000
    batch = got["torque"][-1]
    assert set(batch) >= {"seq", "t", "value"} and len(batch["seq"]) == len(batch["value"])
    assert any(len(b["value"]) > 500 for b in got["residual"])
    # The low-latency stream: one message per complete sample, the same torque
    # (same physics, same index) as the batched record, and each seen once.
    live = {m["seq"][0]: m for m in got["sample"]}
    assert len(live) == len(got["sample"]) > 7000
    batched = {q: v for b in got["torque"] for q, v in zip(b["seq"], b["value"], strict=True)}
    common = sorted(set(live) & set(batched))
    assert len(common) > 7000
    assert np.allclose([live[q]["torque"][0] for q in common], [batched[q] for q in common],
                       rtol=0, atol=1e-9)
    assert all(0.0 <= live[q]["angle"][0] < 360.0 for q in common)
    assert all(m["t_rx"] > 1.7e9 for m in got["sample"])
    # The MCAP: summary section, ≥ 9990 torque samples at 1 ms spacing, frames,
    # metadata and attachments.
    path = Path(result["mcap"])
    with open(path, "rb") as fh:
        summ = make_reader(fh).get_summary()
    assert summ is not None
    counts = {c.topic: summ.statistics.channel_message_counts.get(i, 0)
              for i, c in summ.channels.items()}
    assert counts["/crank/sample"] >= 9990
    assert "/crank/torque" not in counts and "/pedals" not in counts   # one message a sample
    frames = mcap_channel(path, "/can/frames")
    assert sum(len(f["id"]) for f in frames) == result["frames"] >= 30000
    assert {a.name for a in summ.attachment_indexes} == {"ergorig.dbc", "true-curve-virtual.yaml"}
    assert [m.name for m in summ.metadata_indexes] == ["ergorig"]
    t = np.array([m["t"] for m in mcap_channel(path, "/crank/sample")])
    assert np.allclose(np.diff(t), 0.001)
    with open(path, "rb") as fh:
        meta = next(make_reader(fh).iter_metadata()).metadata
    assert meta["rig_id"] == "virtual" and meta["calibration_hash"].startswith("sha256:")
    assert "pot:" in meta["calibration"] and "crank_length_m" in meta["config"]


def test_daemon_broadcasts_node_status(tmp_path: Path):
    import can

    from daq import codec as C

    cfg = RigConfig(zenoh={"enabled": False}, recording={"enabled": False},
                    status_interval_s=0.1)
    with can.Bus(interface="virtual", channel="ns-test") as dbus, \
            can.Bus(interface="virtual", channel="ns-test") as monitor:
        d = Daemon(cfg, dbus)
        stop = threading.Event()
        threading.Timer(0.35, stop.set).start()
        d.run(stop=stop)
        got = [m for m in iter(lambda: monitor.recv(0.05), None)
               if m.arbitration_id == C.NODE_STATUS]
    assert len(got) >= 2
    v = C.load_codec().decode(C.NODE_STATUS, got[-1].data)
    assert v["NodeId"] == 0 and v["Seq"] == len(got) - 1


def test_calibration_tare_and_tdc_are_applied(tmp_path: Path):
    """Dynamometer offsets and an encoder TDC offset, undone by the calibration file."""
    import yaml

    from calibration.files import load_calibration
    from rig.virtual import write_virtual_calibration

    offsets = (12.0, -7.5, 9.0, 4.0)
    sim = noiseless_sim(preset="monark", sensors={"force_offset_N": offsets,
                                                  "tdc_offset_deg": 3.25})
    p = write_virtual_calibration(sim, "virtual", tmp_path)
    doc = yaml.safe_load(p.read_text())
    doc["tare"] = {"offsets_N": list(offsets)}
    doc["tdc"] = {"offset_deg": 3.25}
    p.write_text(yaml.safe_dump(doc))
    cal = load_calibration(p)
    rig = VirtualRig(sim)
    cfg = RigConfig(zenoh={"enabled": False}, recording={"directory": str(tmp_path)})
    with daemon_session(cfg, None, cal) as s:  # type: ignore[arg-type]
        _feed(s.daemon, rig, 6.0)
        path = Path(s.daemon.summary()["mcap"])
    rec = read_mcap(path)
    err = rec.torque - rig.truth.arrays()["torque"]
    assert np.sqrt(np.mean(err ** 2)) < 0.05
    _, true_res = truth_residual(rig)
    res = mcap_channel(path, "/crank/residual")
    d = np.array([m["value"] for m in res]) - true_res[[m["seq"] for m in res]]
    assert np.nanmax(np.abs(d)) < 2.5 * 360 / sim.sensors.encoder_counts
