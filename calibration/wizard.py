"""The calibration wizard: steps, live data over Zenoh, steady state, fit, file.

The wizard never opens the bus: it subscribes to the running daemon's
topics (``ergorig/<rig>/<topic>``).  What happens at the rig between steps is an
:class:`Operator`'s business — a person at a terminal
(:class:`ConsoleOperator`), or, on the virtual rig, a virtual operator that
turns the simulated brake and tells the simulated rider what to do.

Every measurement is decided by pure code in :mod:`pipeline` (cycle
segmentation, the torque balance, the fits); this module only gathers the
samples and talks to the operator.  A point is decided on data time, not on
when the wizard happens to look: it is judged on the samples before
``since + m·DECIDE_STEP`` for m = 1, 2, … in turn, each once all of them are in,
and the first that passes is the point.  So the same samples give the same
calibration, however loaded the machine; :attr:`Wizard.watermark` says how far
the wizard has judged (the virtual rig runs no further ahead of it than its gate).

Nothing is written until the operator has seen the review: the file is written
atomically at the very end, so Ctrl-C leaves no half-written file.
"""

from __future__ import annotations

import contextlib
import datetime as dt
import math
import os
import tempfile
import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal, Protocol

import numpy as np
import orjson
import yaml
from pydantic import Field

from calibration.files import SECTIONS, load_calibration
from contract import streams as S
from contract.config import StrictModel, read_yaml, validate
from contract.errors import CalibrationError
from contract.limits import CADENCE_MAX_RPM, CADENCE_MIN_RPM
from contract.signing import Verifier
from pipeline import calfit
from pipeline.cycles import segment_cycles

Kind = Literal["pot", "stiffness", "tare", "tdc"]
POT_RANGE_V = (0.05, 6.4)
# The topics a measurement reads, and how much of each the wizard keeps at most:
# 3 minutes at 1 kHz covers a point's settling and its longest wait (40 cycles at 20 rpm).
WIZARD_TOPICS = (S.CRANK_ANGLE.topic, S.CRANK_TORQUE.topic, S.LOAD_T_EFF.topic, S.PEDALS.topic)
MAX_WINDOW_SAMPLES = 180_000
DECIDE_STEP = 200     # samples between the moments a point is judged at (0.2 s at 1 kHz)
FILE_MODE = 0o640     # a calibration file: the operator writes, the daemon's group reads


# --------------------------------------------------------------------------- plans
class UnsteadyPedalling(CalibrationError):
    """The rider, not the rig: the cadence never held steady long enough.  Redoing
    the point is the remedy the message gives (the wizard's operator decides)."""


class PlanPoint(StrictModel):
    brake_level: float | None = Field(None, ge=0, le=20, description="band brake setting")
    cadence_rpm: float | None = Field(None, ge=CADENCE_MIN_RPM, le=CADENCE_MAX_RPM)
    torque_Nm: float | None = Field(None, ge=-20, le=200, description="held torque (stiffness)")


class Plan(StrictModel):
    kind: Kind
    settle_s: float = Field(5.0, ge=0, le=60, description="ignore this long after a change")
    cycles: int = Field(10, ge=3, le=100, description="steady whole cycles per point")
    cadence_tolerance_rpm: float = Field(2.0, gt=0, le=20)
    max_drift_rpm: float = Field(0.2, gt=0, le=10, description="largest cadence change between "
                                 "the first and last steady cycle (a rider still settling)")
    max_wait_cycles: int = Field(40, ge=5, le=1000, description="give up waiting for steady "
                                                                  "pedalling after this many")
    max_wait_s: float = Field(120.0, gt=0, le=600, description="give up on a point that has "
                              "not settled after this much recorded time (any kind)")
    hold_s: float = Field(1.0, gt=0, le=30, description="steady hold per stiffness/tare/tdc point")
    points: list[PlanPoint] = Field(default_factory=list)


DEFAULT_PLANS: dict[str, dict[str, Any]] = {
    "pot": {"kind": "pot", "points": [
        {"brake_level": lv, "cadence_rpm": c}
        # Up the brake at 60 rpm, then down it at 90: small changes between points.
        # Levels 2–12 span about 6–36 N·m on the paper's rig: Table 1's 20.7 and
        # 28.7 N·m with margin either side.
        for c, lvs in ((60, (2, 4, 6, 8, 10, 12)), (90, (12, 10, 8, 6, 4, 2)))
        for lv in lvs]},
    "stiffness": {"kind": "stiffness", "points": [
        {"torque_Nm": t} for t in (0, 10, 20, 30, 40, 50, 40, 30, 20, 10, 0)]},
    "tare": {"kind": "tare", "hold_s": 2.0, "points": [{}]},
    "tdc": {"kind": "tdc", "points": [{}]},
}


def load_plan(kind: str, path: str | None) -> Plan:
    data = read_yaml(path) if path else DEFAULT_PLANS[kind]
    plan = validate(Plan, data, path or f"<default {kind} plan>")
    if plan.kind != kind:
        raise CalibrationError(f"{path} [kind]: plan is for {plan.kind!r}, not {kind!r}")
    if not plan.points:
        raise CalibrationError(f"{path or kind} [points]: the plan has no points")
    return plan


def instruction(kind: str, p: PlanPoint) -> str:
    if kind == "pot":
        return (f"set the brake to about level {p.brake_level:g} and pedal at "
                f"{p.cadence_rpm:g} rpm")
    if kind == "stiffness":
        if p.torque_Nm == 0:
            return ("rear wheel locked, right crank horizontal and forward: take your feet "
                    "off the pedals (0 N·m) and keep the crank still")
        return (f"rear wheel locked: push the right pedal (crank horizontal, forward) with "
                f"a steady {p.torque_Nm:g} N·m and hold")
    if kind == "tare":
        return "take your feet off the pedals and keep the cranks still"
    return "put the right crank exactly at top dead centre (vertical, up) and hold it still"


# --------------------------------------------------------------------------- data
class RigLink:
    """What the wizard needs of the daemon's stream for one rig, in bounded buffers.

    Only the topics a measurement reads are kept (:data:`WIZARD_TOPICS`), as
    one numpy chunk per received batch.  :meth:`forget_before` drops what the
    current point no longer needs (the wizard calls it at each new point), and
    no topic ever holds more than ``max_samples``: memory stays flat however
    long a calibration runs, and each poll costs the window, not the history.
    """

    def __init__(self, session: Any, rig_id: str, max_samples: int = MAX_WINDOW_SAMPLES,
                 verifier: Verifier | None = None):
        self.rig_id = rig_id
        self.max_samples = max_samples
        # The daemon's signature on each message (contract.signing): what does not
        # check is dropped and counted, never taken for a reading.
        self.verifier = verifier
        self._lock = threading.Lock()
        self._arrived = threading.Condition(self._lock)
        self._chunks: dict[str, deque[dict[str, np.ndarray]]] = {t: deque() for t in WIZARD_TOPICS}
        self._held: dict[str, int] = dict.fromkeys(WIZARD_TOPICS, 0)
        self._from_seq = 0
        self._latest_seq = -1
        self._latest = dict.fromkeys(WIZARD_TOPICS, -1)     # per topic
        self.status: dict[str, Any] = {}
        self.last_rx = 0.0       # any message of the daemon's (its status too)
        self.last_data = 0.0     # a batch of samples on a topic the wizard reads
        # One subscription per topic read: the daemon's other streams never reach us.
        self._subs = [session.declare_subscriber(S.key(rig_id, t), self._on)
                      for t in (*WIZARD_TOPICS, S.STATUS.topic)]

    def _on(self, s: Any) -> None:
        key, payload = str(s.key_expr), s.payload.to_bytes()
        if self.verifier is not None:
            att = s.attachment.to_bytes() if s.attachment is not None else None
            if self.verifier.check(key, payload, att) is not None:
                return
        self.ingest(key.split("/", 2)[2], payload)

    def refused(self) -> dict[str, int]:
        """Messages dropped because the daemon's signature did not check, by reason."""
        return dict(self.verifier.refused) if self.verifier is not None else {}

    def ingest(self, topic: str, payload: bytes | dict[str, Any]) -> None:
        """One message of the daemon's, as received (JSON bytes) or decoded."""
        if topic != S.STATUS.topic and topic not in self._chunks:
            with self._lock:
                self.last_rx = time.monotonic()
            return
        msg = orjson.loads(payload) if isinstance(payload, bytes) else payload
        if topic == S.STATUS.topic:
            with self._lock:
                self.last_rx = time.monotonic()
                if "event" not in msg:
                    self.status = msg
            return
        chunk: dict[str, np.ndarray] = {}
        for k, v in msg.items():
            try:
                chunk[k] = np.asarray(v if isinstance(v, list) else [v], dtype=float)
            except (TypeError, ValueError):
                continue        # a non-numeric field: the wizard reads none
        if "seq" not in chunk or not chunk["seq"].size:
            return
        n = min(len(v) for v in chunk.values())
        chunk = {k: v[:n] for k, v in chunk.items()}
        with self._lock:
            self.last_rx = self.last_data = time.monotonic()
            self._latest[topic] = max(self._latest[topic], int(chunk["seq"][-1]))
            if topic == S.CRANK_TORQUE.topic:
                self._latest_seq = max(self._latest_seq, int(chunk["seq"][-1]))
            self._arrived.notify_all()
            if chunk["seq"][-1] < self._from_seq:
                return
            q = self._chunks[topic]
            q.append(chunk)
            self._held[topic] += n
            while self._held[topic] - len(q[0]["seq"]) >= self.max_samples:
                self._held[topic] -= len(q.popleft()["seq"])

    def forget_before(self, seq: int) -> None:
        """The current point starts at ``seq``: drop every batch wholly before it."""
        with self._lock:
            self._from_seq = seq
            for topic, q in self._chunks.items():
                while q and q[0]["seq"][-1] < seq:
                    self._held[topic] -= len(q.popleft()["seq"])

    def held_samples(self) -> int:
        """Samples held over all topics (bounded by ``max_samples`` per topic)."""
        with self._lock:
            return sum(self._held.values())

    def arrays(self, topic: str, since_seq: int = 0, until_seq: int | None = None
               ) -> dict[str, np.ndarray]:
        """The topic's samples from ``since_seq`` up to (not including) ``until_seq``."""
        with self._lock:
            chunks = list(self._chunks.get(topic, ()))
        if not chunks:
            return {}
        keys = set.intersection(*(set(c) for c in chunks))
        d = {k: np.concatenate([c[k] for c in chunks]) for k in keys}
        keep = d["seq"] >= since_seq
        if until_seq is not None:
            keep &= d["seq"] < until_seq
        return {k: v[keep] for k, v in d.items()}

    def latest_seq(self) -> int:
        with self._lock:
            return self._latest_seq

    def wait_for(self, seq: int, timeout_s: float) -> bool:
        """Wait up to ``timeout_s`` until every sample up to ``seq`` has come on every
        topic a point reads.  The daemon publishes a slice's potentiometer readings before
        its samples, and its samples' topics one after another, so a later sample on each
        per-sample topic means all of them are in, the sparse potentiometer's too."""
        per_sample = (S.CRANK_ANGLE.topic, S.CRANK_TORQUE.topic, S.PEDALS.topic)

        def arrived() -> bool:
            # A topic that has never come (a stream the rig does not publish) is not
            # waited for: the judgement finds what it lacks and says so.
            seen = [self._latest[k] for k in per_sample if self._latest[k] >= 0]
            return bool(seen) and min(seen) > seq

        with self._arrived:
            return self._arrived.wait_for(arrived, timeout_s)

    def close(self) -> None:
        for sub in self._subs:
            sub.undeclare()


# --------------------------------------------------------------------------- points
@dataclass
class Point:
    values: dict[str, float]
    detail: str


@dataclass
class Wait:
    """Not ready yet: why, and how far along."""

    why: str
    progress: float = 0.0


def _consecutive(seq: np.ndarray) -> bool:
    return len(seq) > 0 and bool(seq[-1] - seq[0] == len(seq) - 1) and bool(
        (np.diff(seq) == 1).all())


def aligned(link: RigLink, since: int, until: int | None = None
            ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(t, angle_deg, torque)`` on the samples both topics delivered from ``since``
    to ``until``, in the last unbroken run (the live stream may drop a batch; a gap is
    never bridged)."""
    a = link.arrays(S.CRANK_ANGLE.topic, since, until)
    tq = link.arrays(S.CRANK_TORQUE.topic, since, until)
    if not a or not tq:
        return np.zeros(0), np.zeros(0), np.zeros(0)
    if _consecutive(a["seq"]) and _consecutive(tq["seq"]):
        # The usual case, nothing lost or repeated: the overlap by offsets.
        lo = max(a["seq"][0], tq["seq"][0])
        hi = min(a["seq"][-1], tq["seq"][-1])
        if hi < lo:
            return np.zeros(0), np.zeros(0), np.zeros(0)
        sl_a = slice(int(lo - a["seq"][0]), int(hi - a["seq"][0]) + 1)
        sl_t = slice(int(lo - tq["seq"][0]), int(hi - tq["seq"][0]) + 1)
        return a["t"][sl_a], a["value"][sl_a], tq["value"][sl_t]
    sa, ia = np.unique(a["seq"], return_index=True)
    st, it = np.unique(tq["seq"], return_index=True)
    common, ja, jt = np.intersect1d(sa, st, assume_unique=True, return_indices=True)
    if len(common) == 0:
        return np.zeros(0), np.zeros(0), np.zeros(0)
    breaks = np.flatnonzero(np.diff(common) != 1)
    start = int(breaks[-1]) + 1 if len(breaks) else 0
    ka, kt = ia[ja[start:]], it[jt[start:]]
    return a["t"][ka], a["value"][ka], tq["value"][kt]


def pot_point(link: RigLink, since: int, plan: Plan, I_Eff: float, until: int | None = None
              ) -> Point | Wait:
    """The point on the samples before ``until`` (all that came, when None)."""
    settle = since + round(plan.settle_s * 1000)
    t, ang, torque = aligned(link, settle, until)
    if len(t) < 100:
        return Wait("settling after the change")
    ok = np.isfinite(ang) & np.isfinite(torque)
    t, ang, torque = t[ok], ang[ok], torque[ok]
    th = np.unwrap(np.radians(ang))
    cycles = segment_cycles(t, th)
    if len(cycles) < plan.cycles:
        return Wait(f"{len(cycles)}/{plan.cycles} whole cycles", len(cycles) / plan.cycles)
    last = cycles[-plan.cycles:]
    cad = np.array([c.cadence_rpm for c in last])
    spread = float(np.abs(cad - cad.mean()).max())
    if spread > plan.cadence_tolerance_rpm:
        if len(cycles) > plan.max_wait_cycles:
            raise UnsteadyPedalling(
                f"unsteady pedalling: cadence varies ±{spread:.1f} rpm over the last "
                f"{plan.cycles} cycles (need ±{plan.cadence_tolerance_rpm:g}); hold a steady "
                "cadence and redo this point")
        return Wait(f"cadence steady within ±{spread:.1f} rpm (need "
                    f"±{plan.cadence_tolerance_rpm:g})", 0.5)
    T, rpm, change = calfit.torque_balance(t, torque, last, I_Eff)
    if abs(change) > plan.max_drift_rpm:
        if len(cycles) > plan.max_wait_cycles:
            raise UnsteadyPedalling(f"cadence still drifting ({change:+.1f} rpm over "
                                   f"{plan.cycles} cycles): hold a steady cadence and redo")
        return Wait(f"cadence settling ({change:+.2f} rpm drift)", 0.8)
    pot = link.arrays(S.LOAD_T_EFF.topic, settle, until)
    inwin = (pot.get("t", np.zeros(0)) >= last[0].t0) & (pot.get("t", np.zeros(0)) <= last[-1].t1)
    if not inwin.any():
        raise CalibrationError("no potentiometer frames during the point (is the brake "
                               "node on the bus?)")
    v = float(np.nanmean(pot["pot_V"][inwin]))
    if not POT_RANGE_V[0] <= v <= POT_RANGE_V[1]:
        raise CalibrationError(f"potentiometer out of range: {v:.3f} V (expected "
                               f"{POT_RANGE_V[0]}–{POT_RANGE_V[1]} V); check its wiring and "
                               "gearing to the pendulum")
    return Point({"pot_V": v, "T_Eff_Nm": T, "cadence_rpm": rpm, "cadence_change_rpm": change},
                 f"pot {v:.3f} V  T_Eff {T:.2f} N·m  at {rpm:.1f} rpm "
                 f"(cadence change {change:+.2f} rpm corrected)")


def _steady_hold(link: RigLink, since: int, plan: Plan, topic: str = S.CRANK_ANGLE.topic,
                 until: int | None = None) -> dict[str, np.ndarray] | Wait:
    settle = since + round(min(plan.settle_s, 0.5) * 1000)
    need = round(plan.hold_s * 1000)
    d = link.arrays(topic, settle, until)
    n = len(d.get("seq", []))
    if n < need:
        return Wait(f"holding {n / 1000:.1f}/{plan.hold_s:g} s", n / need)
    return {k: v[-need:] for k, v in d.items()}


def _wrap180(x: np.ndarray | float) -> Any:
    return (np.asarray(x) + 180.0) % 360.0 - 180.0


def stiffness_point(link: RigLink, since: int, plan: Plan, until: int | None = None
                    ) -> Point | Wait:
    settle = since + round(min(plan.settle_s, 0.5) * 1000)
    need = round(plan.hold_s * 1000)
    _t, ang, torque = aligned(link, settle, until)
    if len(ang) < need:
        return Wait(f"holding {len(ang) / 1000:.1f}/{plan.hold_s:g} s", len(ang) / need)
    ang, torque = ang[-need:], torque[-need:]
    if abs(float(np.unwrap(np.radians(ang))[-1] - np.radians(ang[0]))) > math.radians(20):
        raise CalibrationError("the crank is turning: lock the rear wheel for the stiffness "
                               "calibration")
    ref = float(ang[0])
    dev = _wrap180(ang - ref)
    if np.std(torque) > max(0.5, 0.03 * abs(np.mean(torque))) or np.std(dev) > 0.05:
        return Wait(f"torque steady within ±{np.std(torque):.1f} N·m", 0.5)
    mean_angle = (ref + float(np.mean(dev))) % 360.0
    return Point({"angle_deg": mean_angle, "torque_Nm": float(np.mean(torque))},
                 f"torque {np.mean(torque):6.2f} N·m at crank {mean_angle:8.3f}°")


def tare_point(link: RigLink, since: int, plan: Plan, until: int | None = None
               ) -> Point | Wait:
    p = _steady_hold(link, since, plan, S.PEDALS.topic, until)
    if isinstance(p, Wait):
        return p
    tare = link.status.get("tare_N") or [0.0, 0.0, 0.0, 0.0]
    names = ("normal_r_N", "tangential_r_N", "normal_l_N", "tangential_l_N")
    raw = [p[n] + o for n, o in zip(names, tare, strict=True)]
    if max(float(np.nanstd(r)) for r in raw) > 15.0:
        raise CalibrationError("the pedals are loaded or moving (force sd > 15 N): take your "
                               "feet off and redo the tare")
    off = [float(np.nanmean(r)) for r in raw]
    return Point(dict(zip(("fn_r", "ft_r", "fn_l", "ft_l"), off, strict=True)),
                 "offsets " + ", ".join(f"{v:+.2f} N" for v in off))


def tdc_point(link: RigLink, since: int, plan: Plan, until: int | None = None
              ) -> Point | Wait:
    a = _steady_hold(link, since, plan, until=until)
    if isinstance(a, Wait):
        return a
    dev = _wrap180(a["value"] - a["value"][0])
    if np.std(dev) > 0.1:
        return Wait("hold the crank still", 0.5)
    current = float(link.status.get("tdc_offset_deg") or 0.0)
    reading = float(_wrap180(a["value"][0] + np.mean(dev) + current))
    return Point({"offset_deg": reading},
                 f"encoder reads {format_value('offset_deg', reading)}° at TDC")


# --------------------------------------------------------------------------- display
# Decimals per quantity, fine enough for what a point resolves (a 0.2° deflection
# at a stiffness point, a millivolt of pot): one format everywhere it is shown.
_DECIMALS = {"pot_V": 3, "T_Eff_Nm": 2, "cadence_rpm": 1, "cadence_change_rpm": 2,
             "angle_deg": 3, "torque_Nm": 2, "offset_deg": 3, "fn_r": 2, "ft_r": 2,
             "fn_l": 2, "ft_l": 2, "K_Eff": 0, "r2": 4, "hysteresis_Nm": 2,
             "validation_error_pct_fs": 2}


# What each of a point's values is called on screen, with its unit.
HEADINGS = {"pot_V": "pot (V)", "T_Eff_Nm": "T_Eff (N·m)", "cadence_rpm": "cadence (rpm)",
            "cadence_change_rpm": "cadence change (rpm)", "angle_deg": "deflection (°)",
            "torque_Nm": "torque (N·m)", "offset_deg": "offset (°)",
            "fn_r": "right normal (N)", "ft_r": "right tangential (N)",
            "fn_l": "left normal (N)", "ft_l": "left tangential (N)"}


def format_value(key: str, value: float) -> str:
    """A point's or a fit's number as the wizard shows it (no ``-0.000``, no ``e-12``)."""
    d = _DECIMALS.get(key, 3)
    text = f"{value:+.{d}f}" if key == "cadence_change_rpm" else f"{value:.{d}f}"
    if float(text) == 0.0:
        text = f"{0.0:.{d}f}"
    return text


# How a fit's keys read to the operator: label and unit.
_LABELS = {"validation_error_pct_fs": ("held-out error", " % of full scale"),
           "r2": ("r²", ""), "K_Eff": ("K_Eff", " N·m/rad"),
           "hysteresis_Nm": ("hysteresis", " N·m"), "offset_deg": ("TDC offset", "°")}


def fit_summary(fit: dict[str, Any]) -> str:
    """The fit's headline numbers, one line, for the review before writing."""
    parts = []
    for k, v in fit.items():
        if k == "form":
            parts.append(f"form {v}")
        elif k == "offsets_N":
            parts.append("offsets " + ", ".join(f"{x:+.2f}" for x in v) + " N")
        elif k in _LABELS:
            label, unit = _LABELS[k]
            parts.append(f"{label} {format_value(k, v)}{unit}")
    return ", ".join(parts)


# --------------------------------------------------------------------------- operator
class Operator(Protocol):
    def instruct(self, step: int, total: int, text: str, point: PlanPoint) -> int | None:
        """Tell the person what to do; return the sample index the change took
        effect at, if known (the virtual operator knows it)."""
        ...

    def review_point(self, point: Point) -> str:
        """``accept``, ``redo`` or ``quit``."""
        ...

    def progress(self, text: str, fraction: float) -> None: ...

    def problem(self, message: str, rider: bool = False) -> str:
        """A step failed: ``redo``, ``skip`` or ``quit``.  ``rider``: the failure
        was the pedalling (:class:`UnsteadyPedalling`), which a redo may cure."""
        ...

    def confirm_write(self, summary: str) -> bool: ...


@dataclass
class Result:
    kind: str
    points: list[Point]
    fit: dict[str, Any]
    section: dict[str, Any]
    file: str | None = None
    content_hash: str | None = None
    plot: str | None = None
    warnings: list[str] = field(default_factory=list)


class Wizard:
    def __init__(self, link: RigLink, operator: Operator, *, I_Eff: float,
                 no_data_timeout_s: float = 3.0, clock: Callable[[], float] = time.monotonic):
        self.link, self.op, self.I_Eff = link, operator, I_Eff
        self.no_data_timeout_s = no_data_timeout_s
        self.clock = clock
        # Every sample before this has been judged: the next decision comes at or after
        # it, and the operator's next change after that.
        self.watermark = 0

    def _judge(self, kind: str, since: int, plan: Plan, until: int) -> Point | Wait:
        if kind == "pot":
            return pot_point(self.link, since, plan, self.I_Eff, until)
        if kind == "stiffness":
            return stiffness_point(self.link, since, plan, until)
        if kind == "tare":
            return tare_point(self.link, since, plan, until)
        return tdc_point(self.link, since, plan, until)

    def _check_data_comes(self, t0: float) -> None:
        """A rig that has said nothing, or only its status, for ``no_data_timeout_s``
        (since ``t0``, when the wizard began to wait) is named, not waited on."""
        now = self.clock()
        if now - max(self.link.last_rx, t0) > self.no_data_timeout_s:
            raise CalibrationError(
                f"no data from rig {self.link.rig_id!r} on Zenoh for "
                f"{self.no_data_timeout_s:g} s: is the daemon running (`ergorig daq run`), "
                "and does --connect point at it?")
        if self.link.status and now - max(self.link.last_data, t0) > self.no_data_timeout_s:
            # The daemon is there (its status comes) but no samples: waiting on would
            # never end, since the point's time limit counts samples.
            raise CalibrationError(
                f"rig {self.link.rig_id!r}: the daemon's status arrives but no samples "
                f"have for {self.no_data_timeout_s:g} s: is the CAN bus up and are the "
                "encoder and dynamometers powered? (`candump can0` on the rig's PC shows "
                "its frames; docs/lab-guide.md)")

    def _measure(self, kind: str, since: int, plan: Plan) -> Point:
        t0 = self.clock()
        self.link.forget_before(since)
        self.watermark = max(self.watermark, since)
        limit = since + round(plan.max_wait_s * 1000)
        until = since + DECIDE_STEP
        r = Wait("waiting for the daemon's status (tare and TDC in use)")
        while True:
            # Judged once every sample before ``until`` is in, and only then; the wait
            # is where a silent rig is noticed (never while there is data to judge).
            if not self.link.status or not self.link.wait_for(until - 1 + DECIDE_STEP, 0.1):
                self._check_data_comes(t0)
                self.op.progress(r.why, r.progress)
                if not self.link.status:
                    time.sleep(0.05)
                continue
            judged = self._judge(kind, since, plan, until)
            self.watermark = until
            if isinstance(judged, Point):
                # The last judgement may show a count short of complete; show it whole.
                self.op.progress(f"{plan.cycles}/{plan.cycles} whole cycles, steady"
                                 if kind == "pot" else f"held {plan.hold_s:g} s, steady", 1.0)
                return judged
            r = judged
            if until > limit:
                raise CalibrationError(
                    f"the point did not settle within {plan.max_wait_s:g} s ({r.why}); "
                    "check the rig and redo it")
            if self.link.latest_seq() < until + 2 * DECIDE_STEP:
                self.op.progress(r.why, r.progress)     # caught up: say where we are
            until += DECIDE_STEP

    def collect(self, kind: str, plan: Plan) -> list[Point]:
        points: list[Point] = []
        i = 0
        while i < len(plan.points):
            pp = plan.points[i]
            eff = self.op.instruct(i + 1, len(plan.points), instruction(kind, pp), pp)
            since = eff if eff is not None else self.link.latest_seq() + 1
            try:
                pt = self._measure(kind, since, plan)
            except CalibrationError as e:
                ans = self.op.problem(str(e), rider=isinstance(e, UnsteadyPedalling))
                if ans == "redo":
                    continue
                if ans == "skip":
                    i += 1
                    continue
                raise
            ans = self.op.review_point(pt)
            if ans == "quit":
                raise KeyboardInterrupt
            if ans == "redo":
                continue
            points.append(pt)
            i += 1
        return points

    def fit(self, kind: str, points: list[Point], previous: dict[str, Any] | None) -> Result:
        warnings: list[str] = []
        if kind == "pot":
            V = np.array([p.values["pot_V"] for p in points])
            T = np.array([p.values["T_Eff_Nm"] for p in points])
            w = np.array([p.values["cadence_rpm"] for p in points]) * 2 * math.pi / 60
            f = calfit.fit_pot(V, w, T)
            if not calfit.monotonic(f.form, f.coefficients, f.valid_range_V, float(w.mean())):
                raise CalibrationError(
                    f"the fitted curve ({f.form}) is not monotonic over "
                    f"{f.valid_range_V[0]:.2f}–{f.valid_range_V[1]:.2f} V: a point is probably "
                    "wrong; redo the points that stand out in the residual plot")
            fit = {"form": f.form, "coefficients": f.coefficients, "r2": f.r2,
                   "stderr_Nm": f.stderr_Nm, "validation_error_pct_fs": f.validation_error_pct_fs,
                   "validation_max_pct_fs": f.validation_max_pct_fs, "n_points": f.n_points,
                   "full_scale_Nm": f.full_scale_Nm, "valid_range_V": list(f.valid_range_V),
                   "residuals_Nm": f.residuals_Nm, "candidates_pct_fs": f.candidates}
            section = {"form": f.form, "coefficients": f.coefficients,
                       "valid_range_V": list(f.valid_range_V), "full_scale_Nm": f.full_scale_Nm,
                       "quality": {"r2": f.r2, "stderr": f.stderr_Nm,
                                   "validation_error_pct_fs": f.validation_error_pct_fs,
                                   "n_points": f.n_points}}
        elif kind == "stiffness":
            ang = np.array([p.values["angle_deg"] for p in points])
            T = np.array([p.values["torque_Nm"] for p in points])
            d = np.radians(_wrap180(ang - ang[int(np.argmin(np.abs(T)))]))
            s = calfit.fit_stiffness(d, T)
            fit = {"K_Eff": s.K_Eff, "r2": s.r2, "hysteresis_Nm": s.hysteresis_Nm,
                   "n_points": s.n_points, "deflection_rad": d.tolist(), "torque_Nm": T.tolist()}
            # A static hold does not dither the encoder: each point reads a whole number
            # of its steps, and a deflection of a few steps limits K however good r² is.
            step = encoder_step_deg(ang)
            span = float(np.degrees(np.ptp(d)))
            if step is not None and span > 0:
                fit["angle_step_deg"] = step
                fit["K_quantisation_pct"] = 100 * step / span
                if span / step < MIN_DEFLECTION_STEPS:
                    warnings.append(
                        f"the deflection spans only {span / step:.1f} encoder steps "
                        f"({step:.4f}° each): quantisation alone allows K ±"
                        f"{100 * step / span:.0f} %; hold larger torques or use a finer "
                        "encoder")
            section = {"K_Eff": s.K_Eff, "r2": s.r2, "hysteresis_Nm": s.hysteresis_Nm}
        elif kind == "tare":
            if not points:
                raise CalibrationError("no tare point was accepted")
            p = points[-1].values
            off = [p["fn_r"], p["ft_r"], p["fn_l"], p["ft_l"]]
            fit = {"offsets_N": off}
            if previous and previous.get("tare"):
                drift = [a - b for a, b in zip(off, previous["tare"]["offsets_N"], strict=True)]
                fit["drift_N"] = drift
                if max(abs(x) for x in drift) > 5.0:
                    warnings.append("tare drifted by more than 5 N since the last tare: "
                                    "check the dynamometers")
            section = {"offsets_N": off}
        else:
            if not points:
                raise CalibrationError("no TDC point was accepted")
            fit = {"offset_deg": points[-1].values["offset_deg"]}
            section = {"offset_deg": fit["offset_deg"]}
        return Result(kind, points, fit, section, warnings=warnings)


# --------------------------------------------------------------------------- files
MIN_DEFLECTION_STEPS = 20


def encoder_step_deg(angles_deg: np.ndarray) -> float | None:
    """The coarsest encoder step (360°/2^k, k = 8…15) of which every reading but at most
    one is a whole multiple, or None when none is coarser than the wire format's own
    (a moving or dithered reading, or a fine encoder).  The one allowed off the grid is
    a hold that caught the reading changing (a mean between two steps); with eight or
    more points a fine encoder's readings all fall on a grid twice its step by chance
    less than 1 % of the time."""
    a = np.asarray(angles_deg, float) % 360.0
    allowed = 1 if len(a) >= 8 else 0
    for k in range(8, 16):
        q = 360.0 / 2 ** k
        r = a / q
        if int(np.sum(np.abs(r - np.round(r)) >= 0.02)) <= allowed:
            return q
    return None


def read_existing(path: Path, rig_id: str, new: bool) -> dict[str, Any] | None:
    """The existing file's contents to merge into, or None to start afresh."""
    if not path.exists():
        return None
    try:
        load_calibration(path, rig_id=rig_id, require_pot=False)
    except CalibrationError as e:
        if new:
            return None
        raise CalibrationError(f"{e} — the existing calibration file cannot be updated; pass "
                               "--new to start a fresh one (the old file is kept as "
                               f"{path.name}.bad)") from None
    data = yaml.safe_load(path.read_text(encoding="utf-8"))
    return data if isinstance(data, dict) else None


def check_target(path: Path, option: str = "--calibration") -> None:
    """That the calibration file can be written where it is to go, tried for real, before
    a single point is taken (every point of a 12-point plan was once lost to a
    read-only folder at the very end)."""
    d = path.parent if str(path.parent) else Path(".")
    if path.is_dir():
        raise CalibrationError(f"{option} {path}: is a directory; give the calibration file")
    try:
        d.mkdir(parents=True, exist_ok=True)
        with tempfile.NamedTemporaryFile(dir=d, prefix=f".{path.name}.check."):
            pass
    except OSError as e:
        raise CalibrationError(f"{option} {path}: cannot write in {d}: {e.strerror}") from None


def clean_stale_writes(path: Path) -> list[Path]:
    """Remove what a killed :func:`write_file` left beside ``path``: its temporary files
    (``.NAME.PID.*.tmp``) whose writer is no longer running.  Returns what it removed."""
    gone: list[Path] = []
    for tmp in path.parent.glob(f".{path.name}.*.tmp"):
        pid = tmp.name[len(path.name) + 2:].split(".", 1)[0]
        if pid.isdigit() and _running(int(pid)):
            continue
        with contextlib.suppress(OSError):
            tmp.unlink()
            gone.append(tmp)
    return gone


def _running(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True          # someone else's process: not ours to judge
    return True


def write_file(path: Path, rig_id: str, operator: str, result: Result,
               previous: dict[str, Any] | None, sensor_ids: dict[str, str] | None = None
               ) -> str:
    """Merge the new section into the file, atomically; returns its content hash."""
    doc: dict[str, Any] = dict(previous or {})
    now = dt.datetime.now(dt.UTC).replace(microsecond=0).isoformat()
    if previous:
        # Sections written before sections were dated keep the date the file had
        # then, so that this run's date is not taken for theirs.
        for name in SECTIONS:
            sec = doc.get(name)
            if isinstance(sec, dict) and "date" not in sec and name != result.kind:
                doc[name] = {"date": previous.get("date"), **sec}
    doc.update({"schema_version": 1, "rig_id": rig_id, "date": now, "operator": operator})
    if sensor_ids:
        doc["sensor_ids"] = {**doc.get("sensor_ids", {}), **sensor_ids}
    doc[result.kind] = {"date": now, "operator": operator, **result.section}
    text = yaml.safe_dump(doc, sort_keys=False)
    path.parent.mkdir(parents=True, exist_ok=True)
    if path.exists() and previous is None:
        os.replace(path, path.with_name(path.name + ".bad"))
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.{os.getpid()}.", suffix=".tmp",
                               dir=path.parent)
    try:
        # 0640, in the group the file had: the daemon (user ergorig, in that group)
        # reads what an operator writes, and nobody else does.
        os.fchmod(fd, FILE_MODE)
        if path.exists():
            with contextlib.suppress(OSError):
                os.fchown(fd, -1, path.stat().st_gid)
        with os.fdopen(fd, "w", encoding="utf-8") as f:
            f.write(text)
            f.flush()
            os.fsync(f.fileno())
        load_calibration(tmp, rig_id=rig_id, require_pot=False)   # never write a bad file
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return load_calibration(path, rig_id=rig_id, require_pot=False).content_hash
