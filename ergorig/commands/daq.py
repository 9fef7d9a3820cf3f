"""``ergorig daq run`` — a lab session on a real adapter."""

from __future__ import annotations

import argparse
import threading

from ergorig.cli_util import OK, emit_json, number


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("daq", help="the acquisition daemon",
                       description="The 1 kHz acquisition daemon.")
    dsub = p.add_subparsers(dest="daq_command", metavar="ACTION", required=True)
    r = dsub.add_parser("run", help="acquire from the configured bus until SIGINT/SIGTERM",
                        description="Acquire from the bus in the rig config (socketcan can0 on a "
                                    "lab PC), publish on Zenoh and record to MCAP.  Refuses a "
                                    "missing, invalid or expired calibration unless "
                                    "--uncalibrated.")
    r.add_argument("--config", required=True, metavar="rig.yaml")
    r.add_argument("--calibration", metavar="F", help="overrides [calibration.file]")
    r.add_argument("--uncalibrated", action="store_true",
                   help="record without T_Eff; the recording is marked uncalibrated")
    r.add_argument("--zenoh-listen", action="append", metavar="EP")
    r.add_argument("--duration", type=number(float, above=0), metavar="S",
                   help="stop after S seconds")
    r.add_argument("--subject", default=None)
    r.add_argument("--condition", default=None)
    r.add_argument("--out", metavar="DIR", help="overrides [recording.directory]")
    r.add_argument("--json", action="store_true", help="print the final summary as JSON")
    r.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from ergorig.commands.virtual_rig import print_summary
    from ergorig.session import (
        daemon_session,
        estop_controls,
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
        rec["directory"] = args.out
    cfg = load_rig_config(args.config, {"recording": rec} if rec else None)
    cal = resolve_calibration(cfg, args.calibration, args.uncalibrated)
    bus = open_bus(cfg)
    stop = threading.Event()
    try:
        with daemon_session(cfg, bus, cal, args.zenoh_listen) as s, stop_on_signals(stop), \
                estop_controls(s.daemon):
            s.daemon.run(stop=stop, duration_s=args.duration)
            summary = s.daemon.summary()
    finally:
        bus.shutdown()
    summary.update(rig_id=cfg.rig_id, elapsed_s=float("nan"),
                   simulated_s=summary["samples"] / cfg.sample_rate_hz,
                   zenoh_listen=(args.zenoh_listen or cfg.zenoh.listen) if cfg.zenoh.enabled
                   else None)
    if args.json:
        emit_json(summary)
    else:
        print_summary(summary)
    return OK
