"""``ergorig sim run`` — the simulator as its own process."""

from __future__ import annotations

import argparse
import threading

from ergorig.cli_util import OK, emit_json, number, renamed


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("sim", help="the virtual rig as its own process",
                       description="The virtual rig (simulated rider, drive and sensors) as its "
                                   "own process, sending the CAN frames the real hardware "
                                   "would on a configured bus.")
    ssub = p.add_subparsers(dest="sim_command", metavar="ACTION", required=True)
    r = ssub.add_parser("run", help="emit the rig's CAN frames on the configured bus",
                        description="Run the virtual rig and send its frames on the bus in the "
                                    "simulator config (e.g. interface remote, channel "
                                    "ws://127.0.0.1:54701/ with `ergorig bus-server`).")
    r.add_argument("--sim-config", metavar="F", help="simulator config (docs/simulator.md; "
                   "default: the paper's road-riding emulator on a virtual bus)")
    renamed(r, "--config", "--sim-config (the simulator's config; --config is a rig config)")
    r.add_argument("--duration", type=number(float, above=0), metavar="S",
                   help="simulated seconds (default: the sim config's duration_s, else until stopped)")
    r.add_argument("--truth-out", metavar="F.npz",
                   help="save the simulator's ground truth (t, angle, torque) for validation")
    r.add_argument("--json", action="store_true", help="print one JSON object")
    r.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from rig.session import stop_on_signals
    from rig.virtual import run_simulator

    stop = threading.Event()
    with stop_on_signals(stop):
        out, truth = run_simulator(args.sim_config, args.duration, bool(args.truth_out), stop)
    if truth is not None:
        import numpy as np

        np.savez_compressed(args.truth_out, **truth)
        out["truth"] = args.truth_out
    if args.json:
        emit_json(out)
    else:
        print(f"sent {out['frames_sent']} frames for {out['samples']} samples")
    return OK
