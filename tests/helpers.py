"""Test helpers shared by several test modules (no fixtures here)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from ergorig.virtual_rig import load_sim_config
from pipeline import cycles as cy
from sim_hw.rig import VirtualRig


def noiseless_sim(**over: Any):
    sensors = {"force_noise_N": 0.0}
    sensors.update(over.pop("sensors", {}))
    brake = {"pot_noise_V": 0.0}
    brake.update(over.pop("brake", {}))
    return load_sim_config(None, {"sensors": sensors, "brake": brake, **over})


def truth_residual(rig: VirtualRig) -> tuple[np.ndarray, np.ndarray]:
    """Ground-truth residual (deg) per sample index, NaN outside complete cycles."""
    tr = rig.truth.arrays()
    theta = tr["theta1"]
    c = cy.segment_cycles(tr["t"], theta)
    return tr["t"], np.degrees(cy.residual_trace(tr["t"], theta, c))


def mcap_channel(path: Path, topic: str) -> list[dict]:
    import orjson
    from mcap.reader import make_reader

    with open(path, "rb") as fh:
        return [orjson.loads(m.data) for _s, _c, m in
                make_reader(fh).iter_messages(topics=[topic])]
