"""The daemon's status part: what it has seen, as counters, a status and a summary.

Part: status (beside the stages).  Thread ownership: the slice thread feeds it
the derived batches (:meth:`Tally.samples`, :meth:`Tally.load`) and builds
the status from the stages' own counters; the summary is read once the
threads have stopped.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from daq.decode import FrameCounts
from daq.derive import CrankBatch, LoadBatch
from daq.samples import SampleStage


@dataclass
class Tally:
    """The accumulators of the derived streams."""

    samples: int = 0
    saturated_samples: int = 0
    torque_sum: float = 0.0
    torque_n: int = 0
    cycles: int = 0
    cycles_with_gaps: int = 0
    cadences: list[float] = field(default_factory=list)
    res_min: float = math.inf
    res_max: float = -math.inf
    t_eff_last: float = math.nan

    def crank(self, b: CrankBatch) -> None:
        self.samples += len(b)
        self.saturated_samples += b.saturated
        good = np.isfinite(b.torque)
        self.torque_sum += float(b.torque[good].sum())
        self.torque_n += int(good.sum())
        for c in b.cycles:
            self.cycles += 1
            self.cycles_with_gaps += bool(c.gaps)
            self.cadences.append(c.cadence_rpm)
            if len(c.residual_deg):
                self.res_min = min(self.res_min, float(c.residual_deg.min()))
                self.res_max = max(self.res_max, float(c.residual_deg.max()))

    def load(self, b: LoadBatch) -> None:
        if len(b.t_eff):
            self.t_eff_last = float(b.t_eff[-1])

    @property
    def cadence_rpm(self) -> float | None:
        return self.cadences[-1] if self.cadences else None

    @property
    def mean_torque(self) -> float | None:
        return self.torque_sum / self.torque_n if self.torque_n else None


def status_of(state: str, rig_id: str, n: FrameCounts, stage: SampleStage, tl: Tally,
              pot_out_of_range: int, heartbeat_lost: dict[str, int]) -> dict[str, Any]:
    """The counters of every stage, as published on ``status`` (docs/faults.md)."""
    a = stage.counts
    return {
        "state": state, "rig_id": rig_id,
        "frames": n.frames, "frames_by_kind": dict(n.by_kind),
        "samples": tl.samples,
        "dropped_samples": a.dropped_samples, "incomplete_samples": a.incomplete_samples,
        "missing_frames": dict(a.missing_frames), "duplicates": a.duplicates,
        "late_frames": a.late, "seq_resyncs": a.seq_resyncs,
        "seq_outliers": a.seq_outliers, "seq_realigned": dict(a.seq_realigned),
        "bus_outages": n.bus_outages, "reordered_frames": a.reordered,
        "encoder_glitches": stage.glitches.count, "stuck_episodes": stage.stuck.episodes,
        "saturated_samples": tl.saturated_samples, "pot_out_of_range": pot_out_of_range,
        "timestamp_jumps": n.timestamp_jumps, "bad_timestamps": n.bad_timestamps,
        "cut_at_stop": a.cut_at_stop,
        "unknown_id": n.unknown_id, "bad_dlc": n.bad_dlc, "bad_checksum": n.bad_checksum,
        "error_frames": n.error_frames, "extended_frames": n.extended_frames,
        "remote_frames": n.remote_frames, "bus_errors": 0,
        "cycles": tl.cycles, "cycles_with_gaps": tl.cycles_with_gaps,
        "heartbeat_lost": dict(heartbeat_lost),
        "t_eff": None if math.isnan(tl.t_eff_last) else tl.t_eff_last,
        "cadence_rpm": tl.cadence_rpm,
    }


def summary(st: dict[str, Any], tally: Tally, mcap: str | None) -> dict[str, Any]:
    """The end-of-session summary from the final status and the tally."""
    cad = np.array(tally.cadences)
    return {
        "samples": st["samples"],
        "frames": st["frames"],
        "drops": st["dropped_samples"] + st["incomplete_samples"],
        "dropped_samples": st["dropped_samples"],
        "incomplete_samples": st["incomplete_samples"],
        "cycles": st["cycles"],
        "mean_cadence_rpm": float(cad.mean()) if len(cad) else None,
        "mean_torque_Nm": tally.mean_torque,
        "residual_range_deg": [tally.res_min, tally.res_max] if tally.cycles else None,
        "mcap": mcap,
        "counters": st,
    }
