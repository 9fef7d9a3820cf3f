"""``ergorig daq run`` — a lab session on a real adapter."""

from __future__ import annotations

import argparse
import logging
import threading
from typing import Any

from ergorig.cli_util import emit_json, endpoint, identifier, number, output_dir

log = logging.getLogger("ergorig.daq")


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("daq", help="the acquisition daemon",
                       description="The 1 kHz acquisition daemon.")
    dsub = p.add_subparsers(dest="daq_command", metavar="ACTION", required=True)
    r = dsub.add_parser("run", help="acquire from the configured bus until SIGINT/SIGTERM",
                        description="Acquire from the bus in the rig config (socketcan can0 on a "
                                    "lab PC), publish on Zenoh and record to MCAP.  Refuses a "
                                    "missing, invalid or expired calibration unless "
                                    "--uncalibrated.")
    r.add_argument("--config", required=True, metavar="rig.yaml", help="rig config (bus, "
                   "calibration, zenoh, recording; deploy/config/lab-socketcan.yaml)")
    r.add_argument("--calibration", metavar="F", help="overrides [calibration.file]")
    r.add_argument("--uncalibrated", action="store_true",
                   help="record without T_Eff; the recording is marked uncalibrated")
    r.add_argument("--zenoh-listen", action="append", metavar="EP", type=endpoint,
                   help="Zenoh listen endpoint, e.g. tcp/127.0.0.1:7447 (overrides "
                        "[zenoh.listen]); repeatable")
    r.add_argument("--duration", type=number(float, above=0), metavar="S",
                   help="stop after S seconds (default: run until SIGINT/SIGTERM)")
    r.add_argument("--subject", default=None, type=identifier("--subject"), metavar="ID",
                   help="subject id recorded in the file name and metadata (letters, digits, "
                        "'-', '_', '.', '+'; at most 64)")
    r.add_argument("--condition", default=None, type=identifier("--condition"), metavar="ID",
                   help="condition id, as --subject")
    r.add_argument("--out", metavar="DIR", help="overrides [recording.directory]")
    r.add_argument("--monitor", action="store_true", help="run the model monitor beside the "
                   "daemon, in its own process: each cycle against the nominal model, an event "
                   "and a diagnosis when the rig leaves it (docs/monitor.md; overrides "
                   "[monitor.enabled])")
    r.add_argument("--json", action="store_true", help="print the final summary as JSON")
    r.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from ergorig.commands.virtual_rig import print_summary
    from rig.session import (
        daemon_session,
        estop_controls,
        exit_code_for,
        finalised,
        load_rig_config,
        open_bus,
        resolve_calibration,
        stop_on_signals,
    )

    rec: dict[str, str] = {}
    if args.subject is not None:
        rec["subject"] = args.subject
    if args.condition is not None:
        rec["condition"] = args.condition
    if args.out:
        rec["directory"] = str(output_dir(args.out, "--out"))
    ov: dict[str, Any] = {"recording": rec} if rec else {}
    if args.monitor:
        ov["monitor"] = {"enabled": True}
    cfg = load_rig_config(args.config, ov or None)
    cal = resolve_calibration(cfg, args.calibration, args.uncalibrated)
    bus = open_bus(cfg)
    stop = threading.Event()
    try:
        with daemon_session(cfg, bus, cal, args.zenoh_listen) as s, \
                stop_on_signals(stop) as signals, estop_controls(s.daemon):
            watch = threading.Thread(target=warn_if_silent, args=(s.daemon, stop, cfg),
                                     name="no-frames-watch", daemon=True)
            watch.start()
            s.daemon.run(stop=stop, duration_s=args.duration)
            stop.set()
            watch.join()
            summary = s.daemon.summary()
        finalised(summary, s)
    finally:
        bus.shutdown()
    summary.update(rig_id=cfg.rig_id, source=f"bus {cfg.bus.interface}:{cfg.bus.channel}",
                   elapsed_s=None, simulated_s=None,
                   recorded_s=summary["samples"] / cfg.sample_rate_hz,
                   zenoh_listen=(args.zenoh_listen or cfg.zenoh.listen) if cfg.zenoh.enabled
                   else None)
    if summary["frames"] == 0:
        summary.setdefault("warnings", []).append(no_frames_warning(cfg))
    code = exit_code_for(signals, summary)
    summary["exit_code"] = code
    if args.json:
        emit_json(summary)
    else:
        print_summary(summary)
    return code


SILENT_AFTER_S = 3.0     # no frame at all by then: the operator is told while it runs


def no_frames_warning(cfg: Any) -> str:
    b = cfg.bus
    return (f"no CAN frames arrived on {b.interface}:{b.channel}: is the adapter up "
            f"(`ip -details link show {b.channel}`), are the nodes powered, and is the "
            "bitrate right? The recording holds no samples")


def warn_if_silent(daemon: Any, stop: threading.Event, cfg: Any) -> None:
    """Log once if no frame has arrived ``SILENT_AFTER_S`` after the start."""
    if not stop.wait(SILENT_AFTER_S) and daemon.n.frames == 0:
        log.warning(no_frames_warning(cfg))
