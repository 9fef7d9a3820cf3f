"""Compose a running daemon: config + calibration + bus + Zenoh + recorder.

Used by ``ergorig daq run`` (a real adapter) and ``ergorig virtual-rig``
(the simulator).  Everything opened here is closed here, in reverse order,
whatever happens; the recording is finalised on SIGINT and SIGTERM.
"""

from __future__ import annotations

import contextlib
import datetime as dt
import hashlib
import json
import logging
import os
import signal
import socket
import sys
import threading
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import can
import yaml

from calibration.files import LoadedCalibration, load_calibration
from contract.config import load_config
from contract.drive import NominalDrive
from contract.errors import CalibrationError, ConfigError, LinkError
from contract.signing import Signer
from contract.version import VERSION
from daq.codec import DBC_PATH, load_codec
from daq.config import ENV_PREFIX
from daq.daemon import Daemon
from daq.datakey import daemon_key, forget_runtime_key
from daq.publisher import Publisher, open_session
from daq.recorder import Recorder
from rig.config import RigConfig

log = logging.getLogger(__name__)


def free_loopback_port() -> int:
    """A TCP port free on 127.0.0.1 now (for loopback endpoints of our own)."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def load_rig_config(path: str | None, overrides: dict[str, Any] | None = None) -> RigConfig:
    return load_config(RigConfig, path, env_prefix=ENV_PREFIX, overrides=overrides)


DAEMON_SECTIONS = ("pot", "tare", "tdc")    # what the daemon applies; each must be in date


def resolve_calibration(cfg: RigConfig, path: str | None, uncalibrated: bool
                        ) -> LoadedCalibration | None:
    """The daemon refuses a missing, invalid or expired calibration unless told."""
    p = path or cfg.calibration.file
    if uncalibrated:
        if p:
            log.warning("--uncalibrated: ignoring %s; the recording is marked uncalibrated", p)
        return None
    if not p:
        raise CalibrationError("no calibration file configured ([calibration.file] in the rig "
                               "config, or --calibration); start with --uncalibrated to record "
                               "without T_Eff")
    return load_calibration(p, rig_id=cfg.rig_id, max_age_days=cfg.calibration.max_age_days,
                            sections=DAEMON_SECTIONS, uncalibrated_option=True)


def open_bus(cfg: RigConfig, **extra: Any) -> can.BusABC:
    b = cfg.bus
    kwargs: dict[str, Any] = {"interface": b.interface, "channel": b.channel, **b.options, **extra}
    if b.interface in ("socketcan", "pcan", "kvaser", "slcan", "gs_usb"):
        kwargs.setdefault("bitrate", b.bitrate)
    if b.interface == "remote" and not any(h in b.channel for h in ("127.0.0.1", "localhost",
                                                                    "[::1]")):
        log.warning("remote CAN server %s is not on loopback", b.channel)
    try:
        return can.Bus(**kwargs)
    except (can.CanError, OSError, ValueError, ImportError) as e:
        raise LinkError(f"cannot open CAN bus {b.interface}:{b.channel}: {e} (is the adapter "
                        "plugged in and up? docs/lab-guide.md shows the bring-up)") from None


def recording_path(directory: str | Path, rig_id: str, subject: str = "", condition: str = ""
                   ) -> Path:
    stamp = dt.datetime.now().strftime("%Y%m%d-%H%M%S")
    parts = [rig_id] + [x for x in (subject, condition) if x] + [stamp]
    base = Path(directory) / ("_".join(parts))
    p = base.with_suffix(".mcap")
    i = 2
    while p.exists():
        p = Path(f"{base}-{i}.mcap")
        i += 1
    return p


def nominal_drive(cfg: RigConfig, cal: LoadedCalibration | None) -> NominalDrive:
    """The recording's nominal drive: the rig config's, with the stiffness the
    calibration wizard measured (``K_Eff_source: measured``) when the calibration
    file has one; a K_Eff the config gives itself is ``configured``."""
    d = cfg.drive
    st = cal.model.stiffness if cal is not None else None
    if st is not None:
        return d.model_copy(update={"kind": "compliant", "K_Eff": st.K_Eff,
                                    "K_Eff_source": "measured"})
    if d.K_Eff is not None and d.K_Eff_source is None:
        return d.model_copy(update={"K_Eff_source": "configured"})
    return d


def metadata(cfg: RigConfig, cal: LoadedCalibration | None) -> dict[str, str]:
    dbc = DBC_PATH.read_bytes()
    r = cfg.recording
    return {
        "rig_id": cfg.rig_id,
        "subject": r.subject,
        "condition": r.condition,
        "config": yaml.safe_dump(cfg.model_dump(mode="json"), sort_keys=False),
        "calibration_hash": cal.content_hash if cal else "",
        "calibration": cal.source_text if cal else "",
        "uncalibrated": "false" if cal else "true",
        "sample_rate_hz": str(cfg.sample_rate_hz),
        "crank_length_m": str(cfg.crank_length_m),
        "nominal_model": json.dumps(nominal_drive(cfg, cal).model_dump(exclude_none=True)),
        "dbc_sha256": hashlib.sha256(dbc).hexdigest(),
        "ergorig_version": VERSION,
        "started": dt.datetime.now(dt.UTC).isoformat(),
        **r.extra,
    }


@dataclass
class Session:
    daemon: Daemon
    recorder: Recorder | None
    publisher: Publisher | None


@contextlib.contextmanager
def daemon_session(cfg: RigConfig, bus: can.BusABC, cal: LoadedCalibration | None,
                   zenoh_listen: list[str] | None = None) -> Iterator[Session]:
    """Open Zenoh and the recorder around a :class:`Daemon`; close them all after."""
    stack = contextlib.ExitStack()
    with stack:
        pub = None
        if cfg.zenoh.enabled:
            # The key first: a client that finds the endpoint listening finds the key too.
            eps = zenoh_listen if zenoh_listen is not None else cfg.zenoh.listen
            key = daemon_key(cfg.zenoh.data_key_file, cfg.rig_id, eps)
            if not cfg.zenoh.data_key_file:      # a session's own key, gone with it
                stack.callback(forget_runtime_key, key, cfg.rig_id, list(eps))
            zs = open_session(cfg.zenoh, zenoh_listen, rig_id=cfg.rig_id)
            stack.callback(zs.close)
            pub = Publisher(zs, cfg.rig_id, Signer(key))
            stack.callback(pub.close)
        rec = None
        if cfg.recording.enabled:
            r = cfg.recording
            attachments = {"ergorig.dbc": ("text/plain", DBC_PATH.read_bytes())}
            if cal is not None:
                attachments[cal.source_name] = ("application/yaml", cal.source_text.encode())
            path = (Path(r.directory) / f"{r.filename}.mcap" if r.filename
                    else recording_path(r.directory, cfg.rig_id, r.subject, r.condition))
            rec = Recorder(path,
                           metadata(cfg, cal), attachments, chunk_size=r.chunk_size,
                           flush_interval_s=r.flush_interval_s, compression=r.compression,
                           hand_over=bus is not None)
            stack.callback(rec.close)
        control = None
        if cfg.control.enabled:
            from emulator_control.control import RoadLoadController

            if cal is None or cal.model.pot is None:
                raise ConfigError("control.enabled: the road-load loop runs on calibrated "
                                  "T_Eff; give a calibration with a pot curve")
            control = RoadLoadController(cfg.control)
        servo = None
        if cfg.emulation.enabled:
            from emulator_control.inertia import ModelFollowing

            servo = ModelFollowing(cfg.emulation, 1.0 / cfg.sample_rate_hz)
        view = None
        if cfg.live_view.enabled:
            from daq.liveview import LiveView

            lv = cfg.live_view
            view = LiveView(lv.host, lv.port, lv.rate_hz, cfg.rig_id, cfg.sample_rate_hz)
            stack.callback(view.close)
            log.info("live view: ws://%s:%d (Foxglove; layout deploy/foxglove/ergorig-live.json)",
                     lv.host, view.port)
        monitor = None
        if cfg.monitor.enabled:
            from pipeline.monitor import drive_params

            monitor = (drive_params(nominal_drive(cfg, cal)), cfg.monitor.settings(),
                       cfg.monitor.finish_s)
        d = Daemon(cfg, bus, calibration=cal, publisher=pub, recorder=rec, codec=load_codec(),
                   control=control, brake_limits=cfg.control, servo=servo, view=view,
                   monitor=monitor)
        if d.monitor is not None:
            stack.callback(d.monitor.close)     # reaped however the session ends
        if control is not None and cfg.estop.enabled:
            from daq.estop import EstopListener

            try:
                listener = EstopListener(cfg.estop.host, cfg.estop.port, cfg.rig_id,
                                         d.safety_release)
            except OSError as e:
                # The authenticated path still works; say so loudly, where it is read.
                log.error("e-stop datagram: cannot listen on udp %s:%d (%s); the e-stop is "
                          "the control request, SIGUSR1 and the terminal's key only",
                          cfg.estop.host, cfg.estop.port, e.strerror)
                d.event("estop_datagram_unavailable", host=cfg.estop.host, port=cfg.estop.port,
                        reason=e.strerror or str(e))
            else:
                stack.callback(listener.close)
                log.warning("road-load control is on: the e-stop datagram listens on udp %s:%d",
                            cfg.estop.host, listener.port)
        if cfg.control_api.enabled:
            from daq.control_api import control_session

            stack.enter_context(control_session(cfg.control_api, cfg.rig_id, d))
        yield Session(d, rec, pub)


@contextlib.contextmanager
def stop_on_signals(stop: threading.Event) -> Iterator[list[int]]:
    """SIGINT/SIGTERM set ``stop`` (the loop then finalises the recording).

    Yields a list that holds the signal that stopped the run, if one did: the
    command exits 130 after Ctrl-C (SIGINT, interrupted by the operator) and 0
    after SIGTERM (how a service is stopped), with the recording finalised in
    both cases (docs/cli.md)."""
    got: list[int] = []
    if threading.current_thread() is not threading.main_thread():
        yield got
        return
    old = {s: signal.getsignal(s) for s in (signal.SIGINT, signal.SIGTERM)}

    def handler(signum: int, frame: Any) -> None:
        if got:
            log.warning("signal %d: already stopping; the recording is being finalised",
                        signum)
        else:
            log.warning("signal %d: stopping and finalising the recording", signum)
        got.append(signum)
        stop.set()

    for s in old:
        signal.signal(s, handler)
    try:
        yield got
    finally:
        for s, h in old.items():
            # Stopped by a signal: the run is finishing, and another one must not cut
            # its last steps short (a KeyboardInterrupt mid-way, or exit -2 at shutdown).
            signal.signal(s, signal.SIG_IGN if got and s == signal.SIGINT else h)


def finalised(summary: dict[str, Any], session: Session) -> dict[str, Any]:
    """``summary`` (taken inside the session) with the recording's fate once the session
    has closed it: a recording that failed as it was finalised says so too."""
    rec = session.recorder
    if rec is not None and rec.failed:
        summary.setdefault("counters", {}).setdefault("recording", {})["error"] = rec.failed
    return summary


def exit_code_for(signals: list[int], summary: dict[str, Any] | None = None) -> int:
    """A session's exit code (docs/cli.md): 3 when its recording failed (a full
    disk: acquisition went on, the file did not), else 130 when Ctrl-C (SIGINT)
    stopped it, else 0."""
    rec = ((summary or {}).get("counters") or {}).get("recording") or {}
    if rec.get("error"):
        return 3
    return 130 if signal.SIGINT in signals else 0


@contextlib.contextmanager
def estop_controls(daemon: Daemon) -> Iterator[None]:
    """The e-stop: SIGUSR1, or the ``e`` key (then Enter) on the terminal running the
    daemon, releases the brake at once (latched; ``ergorig control resume`` to go on)."""
    if daemon.control is None:
        yield
        return

    def estop(why: str) -> None:
        daemon.safety_release(f"e-stop ({why})")

    restore = None
    if threading.current_thread() is threading.main_thread():
        old = signal.getsignal(signal.SIGUSR1)
        signal.signal(signal.SIGUSR1, lambda *_: estop("SIGUSR1"))
        restore = old
        log.warning("road-load control is on: `kill -USR1 %d` is the e-stop", os.getpid())
    if sys.stdin is not None and sys.stdin.isatty():
        def keys() -> None:
            for line in sys.stdin:
                if line.strip().lower() in ("e", "estop", "e-stop"):
                    estop("key")

        threading.Thread(target=keys, name="estop-key", daemon=True).start()
        log.warning("road-load control is on: type e and Enter here for the e-stop")
    try:
        yield
    finally:
        if restore is not None:
            signal.signal(signal.SIGUSR1, restore)
