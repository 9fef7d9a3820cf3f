"""Sample validation shared by the live path and the slice path: encoder
glitches and stuck force channels.

Stage: assemble and validate.

Thread ownership: none of its own.  Each path (the receive thread's
:class:`daq.livepath.LivePath`, the slice thread's
:class:`daq.daemon.Daemon`) holds its own instance; both see the same
samples in the same order, so the same reading is nulled and flagged on
``crank/sample`` and on ``crank/angle`` alike.
"""

from __future__ import annotations

import math

import numpy as np

# 200 rpm is 1.2° a sample: a reading more than this far from the last plausible
# one, per sample in between, is a glitch ...
GLITCH_DEG_PER_SAMPLE = 10.0
# ... unless the last plausible reading is this many samples old (after a gap,
# any angle is plausible).
GLITCH_MEMORY_SAMPLES = 50
# A dynamometer whose two forces repeat bit for bit for this many samples is stuck
# (with its noise, a live one never does).
STUCK_SAMPLES = 5


class EncoderGlitches:
    """Readings that jump implausibly from the last plausible one are glitches:
    flagged, counted, their angle nulled (never replaced)."""

    def __init__(self) -> None:
        self.last_deg: float | None = None
        self.last_index = 0
        self.count = 0

    def is_glitch(self, index: int, deg: float) -> bool:
        """One reading, in sample order; a plausible one becomes the reference."""
        if not math.isfinite(deg):
            return False
        if self.last_deg is not None:
            gap = index - self.last_index
            jump = abs((deg - self.last_deg + 180.0) % 360.0 - 180.0)
            if gap < GLITCH_MEMORY_SAMPLES and jump > GLITCH_DEG_PER_SAMPLE * max(gap, 1):
                self.count += 1
                return True
        self.last_deg, self.last_index = deg, index
        return False

    def mark(self, index: np.ndarray, crank_deg: np.ndarray) -> np.ndarray:
        """The same rule over a batch: a boolean mask; glitched readings set to NaN in
        place.  The usual batch, with no jump at all, is decided in one vector step."""
        out = np.zeros(len(crank_deg), dtype=bool)
        ok = np.flatnonzero(np.isfinite(crank_deg))
        if len(ok) == 0:
            return out
        if self.last_deg is None:
            self.last_deg, self.last_index = float(crank_deg[ok[0]]), int(index[ok[0]])
        d = np.diff(crank_deg[ok], prepend=self.last_deg)
        gap = np.diff(index[ok], prepend=self.last_index)
        if np.all(np.abs((d + 180.0) % 360.0 - 180.0) <= GLITCH_DEG_PER_SAMPLE
                  * np.maximum(gap, 1)):
            self.last_deg, self.last_index = float(crank_deg[ok[-1]]), int(index[ok[-1]])
            return out
        for j in ok.tolist():   # rare: walk it, one reading at a time
            if self.is_glitch(int(index[j]), float(crank_deg[j])):
                out[j] = True
                crank_deg[j] = math.nan
        return out


class StuckChannels:
    """A pedal whose two forces repeat bit for bit for ``STUCK_SAMPLES`` samples is
    stuck: flagged from then on, one episode counted per pedal until it moves again."""

    def __init__(self) -> None:
        self._st = {"r": [math.nan, math.nan, 0], "l": [math.nan, math.nan, 0]}
        self.episodes = 0
        self.new_episodes: list[str] = []    # "right"/"left", for the owner to drain

    def is_stuck(self, fn_r: float, ft_r: float, fn_l: float, ft_l: float) -> bool:
        """One sample, in order."""
        out = False
        for side, fn, ft in (("r", fn_r, ft_r), ("l", fn_l, ft_l)):
            st = self._st[side]
            run = int(st[2]) + 1 if (fn == st[0] and ft == st[1]) else 0
            st[0], st[1], st[2] = fn, ft, run
            if run == STUCK_SAMPLES - 1:
                self._episode(side)
            out = out or run >= STUCK_SAMPLES - 1
        return out

    def mark(self, v: dict[str, np.ndarray]) -> np.ndarray:
        """The same rule over a batch of samples: a boolean mask."""
        out = np.zeros(len(v["fn_r"]), dtype=bool)
        for side in ("r", "l"):
            # A sample whose frame is missing says nothing either way (the live path
            # never sees it): the run goes on across it.
            ok = np.flatnonzero(np.isfinite(v[f"fn_{side}"]) & np.isfinite(v[f"ft_{side}"]))
            if not len(ok):
                continue
            fn, ft = v[f"fn_{side}"][ok], v[f"ft_{side}"][ok]
            st = self._st[side]
            same = np.empty(len(fn), dtype=bool)
            same[0] = fn[0] == st[0] and ft[0] == st[1]
            same[1:] = (fn[1:] == fn[:-1]) & (ft[1:] == ft[:-1])
            if not same.any():
                st[0], st[1], st[2] = fn[-1], ft[-1], 0
                continue
            run = int(st[2])
            for j, eq in zip(ok.tolist(), same.tolist(), strict=True):
                run = run + 1 if eq else 0
                if run == STUCK_SAMPLES - 1:
                    self._episode(side)
                if run >= STUCK_SAMPLES - 1:
                    out[j] = True
            st[0], st[1], st[2] = fn[-1], ft[-1], run
        return out

    def _episode(self, side: str) -> None:
        self.episodes += 1
        self.new_episodes.append("right" if side == "r" else "left")
