"""The study service composed with a rig: the trial runners for ``ergorig session``.

The session itself (:mod:`study.session`) knows nothing of how a trial is
recorded.  Here the lab rig's runner runs the daemon for the trial's
duration on the configured bus (stop the daemon service first); the virtual
rig's runs the simulator as the rig and the rider.  This composition module
may import :mod:`sim_hw` (through :mod:`rig.virtual`) for that.
"""

from __future__ import annotations

import hashlib
import threading
from collections.abc import Callable
from pathlib import Path
from typing import Any

from contract import paper
from contract.errors import LinkError
from study.session import Trial, TrialRunner
from study.session import run_session as _run_session


def rig_trials(config: str | None) -> TrialRunner:
    """Trials on the lab rig: the daemon here, on the configured bus, with the rig's
    calibration; the condition's load applied by road-load control when the rig
    config enables it."""
    def run(t: Trial) -> dict[str, Any]:
        from rig.session import (
            daemon_session,
            estop_controls,
            load_rig_config,
            open_bus,
            resolve_calibration,
        )

        c = t.c
        ov: dict[str, Any] = {"recording": {"directory": str(t.sdir), "subject": t.subject,
                                            "condition": c.name, "filename": t.stem,
                                            "extra": t.metadata},
                              "drive": {"I_Eff": c.inertia_kgm2}}
        cfg = load_rig_config(config, ov)
        if cfg.control.enabled and c.T_Eff_Nm is not None:
            cfg = load_rig_config(config, {**ov, "control": {"T_Eff_setpoint_Nm": c.T_Eff_Nm}})
        cal = resolve_calibration(cfg, None, uncalibrated=False)
        bus = open_bus(cfg)
        stop = threading.Event()
        try:
            with daemon_session(cfg, bus, cal) as s, estop_controls(s.daemon):
                t.started(s.daemon, stop)
                s.daemon.run(stop=stop, duration_s=c.duration_s)
                return s.daemon.summary()
        finally:
            bus.shutdown()
    return run


def virtual_trials(config: str | None) -> TrialRunner:
    """Trials on the virtual rig: each simulated subject is its own rider."""
    def run(t: Trial) -> dict[str, Any]:
        from rig.virtual import run_virtual_rig

        c = t.c
        rider_seed = int(hashlib.sha256(t.subject.encode()).hexdigest()[:6], 16)
        sim = {"preset": "custom", "seed": rider_seed + t.seed,
               "drive": {"I_Eff": c.inertia_kgm2, "K_Eff": c.K_Eff},
               "rider": {"plan": [{"rpm": c.cadence_rpm, "duration_s": 36000}],
                         "warmup_s": c.warmup_s},
               **({"brake": {"T_Eff": c.T_Eff_Nm}} if c.T_Eff_Nm is not None else {})}
        ov: dict[str, Any] = {
            "zenoh": {"enabled": False},
            "recording": {"subject": t.subject, "condition": c.name, "filename": t.stem,
                          "extra": t.metadata},
            "drive": {"kind": "rigid", "I_Eff": c.inertia_kgm2,
                      "T_Eff": c.T_Eff_Nm if c.T_Eff_Nm is not None else paper.T_EFF_60RPM}}
        def record() -> dict[str, Any]:
            return run_virtual_rig(c.duration_s, t.sdir, config=config, realtime=t.realtime,
                                   overrides=ov, sim_overrides=sim, started=t.started)

        if t.display is None:
            return record()
        return _with_display(t.display, ov, record)
    return run


def _with_display(display: Any, ov: dict[str, Any],
                  record: Callable[[], dict[str, Any]]) -> dict[str, Any]:
    """The trial's daemon publishes on a free loopback port and the rider's display
    follows it over Zenoh, as it would follow a lab daemon."""
    import time

    from contract.signing import Verifier
    from daq.config import ZenohConfig
    from daq.datakey import client_key
    from daq.publisher import open_session
    from rig.session import free_loopback_port

    ep = f"tcp/127.0.0.1:{free_loopback_port()}"
    ov["zenoh"] = {"enabled": True, "listen": [ep]}
    box: dict[str, Any] = {}

    def go() -> None:
        try:
            box["s"] = record()
        except BaseException as e:  # re-raised below
            box["e"] = e

    th = threading.Thread(target=go, name="trial")
    th.start()
    zs = None
    while th.is_alive():            # readiness: the trial's daemon is listening
        try:
            zs = open_session(ZenohConfig(mode="client", listen=[], connect=[ep]))
            break
        except LinkError:
            time.sleep(0.05)
    try:
        if zs is not None:
            display.follow(zs, "virtual", Verifier(client_key(None, "virtual", ep)))
        display.recording()
        th.join()
    finally:
        display.unfollow()
        if zs is not None:
            zs.close()
    if "e" in box:
        raise box["e"]
    return box["s"]


def run_session(proto_path: str, subject: str, out: Path, *, virtual: bool,
                config: str | None = None, **kw: Any) -> dict[str, Any]:
    """One subject's session on the virtual rig or the lab rig (see
    :func:`study.session.run_session` for the rest)."""
    runner = virtual_trials(config) if virtual else rig_trials(config)
    return _run_session(proto_path, subject, out, runner=runner, **kw)
