"""One validation on both paths, for every fault kind (docs/faults.md).

The same faulted frames go through the live path (``crank/sample``) and the
slice path (``/crank/sample``, as recorded).  Every sample
the live path publishes must be on the batch streams with the same flags,
the same torque and the same angle (or null on both); a sample the batch
streams flag for a missing frame must not be live at all.
"""

from __future__ import annotations

from pathlib import Path

import can
import numpy as np
import pytest

from contract.streams import FLAG_MISSING
from daq import codec as C
from daq.livepath import LivePath
from rig.config import RigConfig
from rig.session import daemon_session
from rig.virtual import load_sim_config
from sim_hw.config import FAULT_KINDS
from sim_hw.faults import FaultInjector
from sim_hw.rig import VirtualRig
from tests.helpers import mcap_channel

FAULT = {
    "drop": {"probability": 0.004}, "burst": {"at_s": 1.0, "samples": 25},
    "duplicate": {"probability": 0.004}, "reorder": {"probability": 0.004},
    "corrupt": {"probability": 0.004}, "unknown_id": {"probability": 0.01},
    "wrong_dlc": {"probability": 0.004}, "error_frame": {"probability": 0.01},
    "stuck": {"at_s": 1.0, "duration_s": 0.5}, "saturate": {"at_s": 1.0, "duration_s": 0.3},
    "encoder_glitch": {"probability": 0.004}, "pot_disconnect": {"at_s": 1.0, "duration_s": 0.5},
    "heartbeat_loss": {"at_s": 0.5, "duration_s": 1.0},
    "clock_jump": {"at_s": 1.0, "jump_s": 5.0},
    "seq_jump": {"node": "encoder", "probability": 0.002},
    "seq_reset": {"node": "pedal_l", "at_s": 1.2},
    "extended_spoof": {"probability": 0.01},
}
MISSING = FLAG_MISSING


def test_every_kind_is_driven():
    assert set(FAULT) == set(FAULT_KINDS)


@pytest.mark.parametrize("kind", FAULT_KINDS)
def test_live_and_batch_agree_sample_by_sample(kind: str, tmp_path: Path):
    sim = load_sim_config(None, {"faults": {"seed": 4, "inject": [{"kind": kind,
                                                                    **FAULT[kind]}]}})
    rig = VirtualRig(sim, keep_truth=False)
    codec = C.load_codec()
    inj = FaultInjector(sim.faults, codec)
    msgs: list[can.Message] = []
    for k in range(0, 3000, 100):
        msgs.extend(inj.apply(rig.step_block(100), k))
    assert sum(inj.injected.values()) > 0
    live: list[dict] = []
    cfg = RigConfig(zenoh={"enabled": False}, live_path=False,
                    recording={"directory": str(tmp_path)})
    lp = LivePath(codec, cfg.crank_length_m, cfg.tdc_offset_deg, None, 0.001,
                  lambda _topic, d: live.append(d), window=cfg.reorder_window)
    for m in msgs:
        lp.feed_one(m, m.timestamp)
    with can.Bus(interface="virtual", channel=f"agree-{kind}") as bus, \
            daemon_session(cfg, bus, None) as s:
        for i in range(0, len(msgs), 300):       # slices of about 100 ms
            s.daemon.process(msgs[i:i + 300])
        s.daemon.finish()
        path = s.recorder.path if s.recorder is not None else None
    assert path is not None
    rows = mcap_channel(path, "/crank/sample")
    angle = {m["seq"]: (m["angle"], m["flags"]) for m in rows}
    torque = {m["seq"]: m["torque"] for m in rows}
    seen = set()
    for d in live:
        k, a, f, tq = d["seq"][0], d["angle"][0], d["flags"][0], d["torque"][0]
        seen.add(k)
        b_angle, b_flags = angle[k]
        assert f == b_flags, (k, f, b_flags)
        assert (a is None) == (b_angle is None), k
        if a is not None:
            assert abs(a - b_angle) < 1e-9, k
        assert torque[k] == pytest.approx(tq, abs=1e-9), k
    incomplete = {k for k, (_, f) in angle.items() if f & MISSING}
    assert not (seen & incomplete)
    complete = set(angle) - incomplete
    assert len(seen) >= len(complete) - 5 and len(seen) > 2500
    assert np.isfinite([torque[k] for k in seen]).all()
