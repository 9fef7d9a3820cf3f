"""Active discovery on a lab rig: the recordings come from the running daemon's live
stream, and the operator makes each change.

Each recording starts when the operator says the change is made (the rider at the
cadence asked for, a flywheel stage added, a known mass hung on the locked crank),
leaves ``SETTLE_S`` for the rider to settle, and keeps the first unbroken run of
samples long enough (no gap in the daemon's sequence numbers, no flagged sample):
a recording the stream cut short is waited for again, never bridged (one at two
cadences is ridden again from the first, :meth:`LabActiveRig._take`).  Each is
written as an interchange CSV with its sidecar (docs/file-formats.md), so
``ergorig discover REC.csv`` reads it again later.

The daemon keeps running as a service throughout: nothing here opens the bus.  A
known inertia is added through the servo's emulated inertia when the rig has one
and the loop has operator credentials (the authenticated control API's
``inertia`` request, set back afterwards); otherwise the operator adds a flywheel
stage.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from pathlib import Path
from typing import Any, Protocol

import numpy as np
import yaml

from calibration.wizard import DECIDE_STEP, PlanPoint, RigLink, aligned
from contract.errors import LinkError
from contract.signing import Verifier
from daq.config import ZenohConfig
from daq.datakey import client_key
from daq.publisher import open_session

SETTLE_S = 5.0          # after each change the operator confirms, before recording
NO_DATA_S = 10.0        # no sample from the daemon this long (wall time): stop and say so
POLL_S = 0.1
G = 9.80665


class Operator(Protocol):
    """The person at the rig.  ``change`` says what the instruction asks, for an
    operator that acts itself (the virtual operator of the tests):
    ``{"cadence_rpm": x}``, ``{"hold_Nm": t}``, ``{"added_kgm2": dI}``, ``{"release": True}``
    or ``{}``."""

    def ready(self, instruction: str, change: dict[str, Any]) -> int | None:
        """Ask for ``instruction`` and wait until it is done; the sample it took effect
        at, when the operator knows it (a virtual one does)."""
        ...

    def tell(self, instruction: str, change: dict[str, Any]) -> int | None:
        """Say ``instruction`` during a recording, without waiting (as :meth:`ready`)."""
        ...


class ConsoleOperator:
    """Instructions on the terminal; Enter when done."""

    def __init__(self, ask: Callable[[str], str], say: Callable[[str], None]):
        self.ask, self.say = ask, say

    def ready(self, instruction: str, change: dict[str, Any]) -> int | None:
        self.ask(f"{instruction}. Press Enter when done")
        return None

    def tell(self, instruction: str, change: dict[str, Any]) -> int | None:
        self.say(f"NOW: {instruction}")
        return None


class VirtualOperator:
    """The person at a virtual lab rig (``rig.virtual.calibration_rig``): does to the
    simulated rig what each instruction asks, through the rig's ``act`` (a cadence, a
    held torque) and ``rig.release()``, and keeps the instructions in ``said``."""

    def __init__(self, act: Callable[[PlanPoint], Any] | None, rig: Any):
        self.act, self.rig = act, rig
        self.said: list[str] = []

    def ready(self, instruction: str, change: dict[str, Any]) -> int | None:
        self.said.append(instruction)
        if "cadence_rpm" in change:
            assert self.act is not None
            return self.act(PlanPoint(cadence_rpm=change["cadence_rpm"]))
        if "hold_Nm" in change:
            assert self.act is not None
            return self.act(PlanPoint(torque_Nm=change["hold_Nm"]))
        if change.get("release"):
            if self.act is not None:            # back to riding, at a scheduled sample
                return self.act(PlanPoint())
            self.rig.release()
        elif change:
            raise LinkError(f"the virtual rig cannot do {change}")
        return None

    tell = ready


class LabActiveRig:
    """A lab rig reached through its daemon's Zenoh endpoint ``connect``."""

    def __init__(self, rig_id: str, connect: str, sample_rate_hz: float,
                 crank_length_m: float, nominal: dict[str, Any], operator: Operator,
                 progress: Callable[[str], None] | None = None,
                 baseline_cadences: tuple[float, ...] = (), max_seconds: float = 600.0,
                 control: Callable[[str, dict[str, Any]], dict[str, Any]] | None = None,
                 data_key_file: str | None = None):
        """``data_key_file``: the rig's data key (its rig config's
        ``zenoh.data_key_file``; None: the key its daemon left for this user and
        endpoint), which every message of the stream must be signed with."""
        self.name = rig_id
        self.fs = sample_rate_hz
        self.crank_length_m = crank_length_m
        self.nominal = nominal
        self.op = operator
        self.say = progress or (lambda s: None)
        self.baseline_cadences = baseline_cadences
        self.control = control
        self.watermark = 0                # every sample before it has been judged
        self._changed_at: int | None = None
        self.session = open_session(ZenohConfig(mode="client", listen=[], connect=[connect]))
        try:
            self.link = RigLink(self.session, rig_id,
                                max_samples=int((max_seconds + 2 * SETTLE_S) * sample_rate_hz),
                                verifier=Verifier(client_key(data_key_file, rig_id, connect)))
        except BaseException:
            self.session.close()
            raise

    def close(self) -> None:
        self.link.close()
        self.session.close()

    def __enter__(self) -> LabActiveRig:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # -- the loop's interface --------------------------------------------------------
    def record(self, out: Path, condition: str, seconds: float,
               exp: dict[str, Any] | None) -> Path:
        kind = None if exp is None else exp["experiment"]
        e = exp or {}
        nominal = dict(self.nominal)
        cadences: tuple[float, ...] = ()
        undo: Callable[[], None] | None = None
        if kind is None:
            cadences = self.baseline_cadences
            if not cadences:
                self._changed(self.op.ready("the rider pedals steadily at their usual cadence",
                                            {}))
        elif kind == "known_added_inertia":
            dI = float(e["added_kgm2"])
            nominal["I_Eff"] = float(nominal["I_Eff"]) + dI
            undo = self._add_inertia(dI)
        elif kind == "known_static_torque":
            held = float(e["torque_Nm"])
            kg = held / (G * self.crank_length_m)
            self._changed(self.op.ready(
                f"rider off; lock the rear wheel, put the right crank horizontal and forward, "
                f"and hang {kg:.2f} kg from its pedal spindle ({held:g} N·m); keep the cranks "
                "still", {"hold_Nm": held}))
            seconds = float(e["seconds"])
            undo = self._asking("take the mass off, unlock the wheel; the rider back on",
                                {"release": True})
        elif kind in ("higher_cadence", "cadence_plateau"):
            cadences = (float(e["cadence_rpm"]),)
        elif kind == "wider_cadence":
            cadences = tuple(float(c) for c in e["cadences_rpm"])
        else:
            raise LinkError(f"no lab procedure for the experiment {kind!r}")
        if cadences:
            self._changed(self.op.ready(f"the rider pedals steadily at {cadences[0]:g} rpm",
                                        {"cadence_rpm": cadences[0]}))
        try:
            t, angle, torque = self._take(seconds, cadences)
        finally:
            if undo is not None:
                undo()
        return self._write(out, condition, t, angle, torque, nominal)

    def _add_inertia(self, dI: float) -> Callable[[], None]:
        """``dI`` more inertia at the load: through the servo's emulated inertia when the
        rig has one and the loop may control it, else by the operator; what undoes it."""
        emu = self._status().get("emulation") or {}
        if self.control is not None and emu.get("enabled"):
            was = float(emu["I_Eff_target"])
            self._control("inertia", {"I_Eff_target": was + dI})
            self.op.tell(f"the servo now emulates {was + dI:.4g} kg·m² ({dI:+.3g}); the "
                         "rider keeps pedalling", {})

            def set_back() -> None:
                self._control("inertia", {"I_Eff_target": was})
            return set_back
        self.op.ready(f"add {dI:.3g} kg·m² of inertia at the load (a flywheel stage); the "
                      "rider keeps pedalling", {"added_kgm2": dI})
        return self._asking(f"take the added {dI:.3g} kg·m² off again", {"added_kgm2": -dI})

    def _asking(self, instruction: str, change: dict[str, Any]) -> Callable[[], None]:
        def ask() -> None:
            self.op.ready(instruction, change)
        return ask

    def _status(self) -> dict[str, Any]:
        """The daemon's latest status (published once a second), waited for."""
        t0 = time.monotonic()
        while not self.link.status:
            if time.monotonic() - t0 > NO_DATA_S:
                raise LinkError(f"no status from rig {self.name!r} for {NO_DATA_S:g} s: is "
                                "the daemon running, and is --connect its endpoint?")
            time.sleep(POLL_S)
        return self.link.status

    def _control(self, command: str, body: dict[str, Any]) -> dict[str, Any]:
        assert self.control is not None
        r = self.control(command, body)
        if not r.get("accepted"):
            raise LinkError(f"rig {self.name!r} refused {command} {body}: {r.get('reason')}")
        return r

    # -- recording from the live stream ---------------------------------------------
    def _changed(self, at: int | None) -> None:
        """The sample the operator's last change took effect at, if known."""
        self._changed_at = at

    def _take(self, seconds: float, cadences: tuple[float, ...]
              ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``seconds`` of clean samples from the stream, after the settling time; with
        two cadences, the second is asked for half way.  A run the stream breaks after
        that has lost its first half: the operator is asked for the first cadence
        again and the recording starts over (never one cadence in place of two).

        Decided on data time, as the wizard decides a point: the run is judged on the
        samples before ``since + m·DECIDE_STEP`` in turn, each once they are all in, and
        :attr:`watermark` says how far (a virtual rig keeps in step with it)."""
        n = round(seconds * self.fs)
        since = self._settled()
        upto = since
        told_at: int | None = None      # the run's length when the second cadence was asked
        last_rx, last_seq, said = time.monotonic(), -1, 0.0
        while True:
            if not self.link.wait_for(upto - 1 + DECIDE_STEP, POLL_S):
                seq = self.link.latest_seq()
                now = time.monotonic()
                if seq != last_seq:
                    last_rx, last_seq = now, seq
                elif now - last_rx > NO_DATA_S:
                    raise LinkError(f"no data from rig {self.name!r} for {NO_DATA_S:g} s while "
                                    f"recording ({upto - since} of {n} samples): is the daemon "
                                    "running, and is --connect its endpoint?")
                continue
            upto += DECIDE_STEP
            self.watermark = upto
            t, ang, tq = _clean_run(*aligned(self.link, since, upto))
            if len(t) >= n:
                return t[:n], ang[:n], tq[:n]
            if told_at is not None and len(t) < told_at:
                self.say(f"the stream broke after the change to {cadences[1]:g} rpm: "
                         f"recording again from {cadences[0]:g} rpm")
                self._changed(self.op.ready(
                    f"the rider pedals steadily at {cadences[0]:g} rpm again",
                    {"cadence_rpm": cadences[0]}))
                since, told_at = self._settled(), None
                upto = since
                continue
            if len(cadences) >= 2 and told_at is None and len(t) >= n // 2:
                self.op.tell(f"the rider pedals steadily at {cadences[1]:g} rpm",
                             {"cadence_rpm": cadences[1]})
                told_at = len(t)
            now = time.monotonic()
            if now - said >= 5.0:
                self.say(f"recording: {len(t) / self.fs:.0f} of {seconds:.0f} s")
                said = now

    def _settled(self) -> int:
        """The first sample a recording starting now keeps: SETTLE_S after the operator's
        change (when the operator knows its sample), else after the latest sample (the
        link forgets the ones before)."""
        start = self._changed_at if self._changed_at is not None else self.link.latest_seq() + 1
        self._changed_at = None
        since = start + round(SETTLE_S * self.fs)
        self.link.forget_before(since)
        self.watermark = max(self.watermark, since)
        return since

    def _write(self, out: Path, condition: str, t: np.ndarray, angle_deg: np.ndarray,
               torque: np.ndarray, nominal: dict[str, Any]) -> Path:
        out.mkdir(parents=True, exist_ok=True)
        path = out / f"{self.name}_{condition}.csv"
        t = t - t[0]
        np.savetxt(path, np.column_stack([t, angle_deg, torque]), delimiter=",",
                   header="t_s,crank_angle_deg,crank_torque_Nm", comments="",
                   fmt=("%.6f", "%.6f", "%.6f"))
        side = {"sample_rate_hz": self.fs, "model": nominal, "condition": condition,
                "source": f"ergorig discover --active on rig {self.name} (live stream)"}
        path.with_suffix(".yaml").write_text(yaml.safe_dump(side, sort_keys=False),
                                             encoding="utf-8")
        return path


def _clean_run(t: np.ndarray, ang: np.ndarray, tq: np.ndarray
               ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The samples from the first one after the last non-finite sample (a flagged or
    missing value restarts the run)."""
    bad = np.flatnonzero(~(np.isfinite(t) & np.isfinite(ang) & np.isfinite(tq)))
    k = int(bad[-1]) + 1 if len(bad) else 0
    return t[k:], ang[k:], tq[k:]
