"""A clipped torque channel: flat tops at one value, found before any effect is fitted.

A channel that saturates reports its full scale wherever the applied torque exceeds
it, so the torque that drives every model is wrong exactly at the peaks.  Fitted
anyway, the lost peak torque is taken up by whatever effect best absorbs a smaller
push at the peaks (an inertia error of −19 % on a blind recording clipped at
45 N·m).  No effect of the library is a clipped channel, so discovery looks for it
first, in the recorded torque itself:

- a flat top is a run of at least :data:`MIN_RUN` consecutive samples at the
  recording's extreme value (within a hundredth of its quantum: saturated samples
  are equal, not merely close);
- the channel is clipped when there are at least :data:`MIN_RUNS` such runs.

A smooth peak at 1 kHz stays within a quantum of its top for a few samples, once in a
recording; noise breaks even that.  The revolutions that hold a flat top are left
out; where too few are left, nothing is fitted.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from pipeline.discovery import data as dd

MIN_RUN = 5          # samples at the extreme in a row (5 ms at 1 kHz)
MIN_RUNS = 3         # flat tops, each in its own place
#: Revolutions left after the clipped ones are taken out, at the least, to go on.
MIN_KEPT_SHARE = 0.5
MIN_KEPT = 12


def _runs(at: np.ndarray) -> list[tuple[int, int]]:
    """Start and end (exclusive) of each run of True in ``at``."""
    d = np.diff(np.concatenate([[0], at.astype(np.int8), [0]]))
    return list(zip(np.flatnonzero(d == 1), np.flatnonzero(d == -1), strict=True))


def flat_tops(torque: np.ndarray) -> dict[str, Any] | None:
    """The channel's flat tops, or None: the value, the side (top or bottom), and the
    runs as sample ranges."""
    x = torque[np.isfinite(torque)]
    if len(x) < MIN_RUN * MIN_RUNS:
        return None
    levels = np.unique(x)
    step = float(np.min(np.diff(levels))) if len(levels) > 1 else 0.0
    for side, v in (("top", float(levels[-1])), ("bottom", float(levels[0]))):
        tol = max(0.01 * step, 1e-12 * max(abs(v), 1.0))
        at = np.isfinite(torque) & (np.abs(torque - v) <= tol)
        runs = [(a, b) for a, b in _runs(at) if b - a >= MIN_RUN]
        if len(runs) >= MIN_RUNS:
            n = int(sum(b - a for a, b in runs))
            return {"at_Nm": v, "side": side, "runs": len(runs), "samples": n,
                    "share": n / len(x), "ranges": runs}
    return None


def clipped_cycles(b: dd.CycleBatch, tops: dict[str, Any]) -> np.ndarray:
    """Which cycles of ``b`` hold a sample of a flat top, as a boolean per cycle."""
    hit = np.zeros(len(b.full_torque), dtype=bool)
    for a, z in tops["ranges"]:
        hit[a:z] = True
    idx = np.clip(b.index, 0, len(hit) - 1).astype(int)
    return np.any(hit[idx] & b.mask, axis=1)


def words(tops: dict[str, Any], left_out: int, total: int, refused: bool) -> str:
    head = (f"The torque channel is clipped: {tops['samples']} samples "
            f"({100 * tops['share']:.1f} %) sit at exactly {tops['at_Nm']:.2f} N·m, its "
            f"{'largest' if tops['side'] == 'top' else 'smallest'} value, in "
            f"{tops['runs']} flat tops of {MIN_RUN} samples or more. There the recorded torque "
            "is not the one that drove the crank")
    if refused:
        return (head + f", and {left_out} of {total} revolutions hold one: too few are left "
                "to fit, so no effect is named (fitted anyway, an effect of the library would "
                "stand in for the lost peak torque). Record with the channel's range above the rider's "
                "peak torque.")
    return (head + f"; the {left_out} of {total} revolutions that hold one are left out.")
