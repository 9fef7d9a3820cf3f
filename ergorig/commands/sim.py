"""``ergorig sim run`` — the simulator as its own process."""

from __future__ import annotations

import argparse
import threading

from ergorig.cli_util import OK, emit_json, number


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
    r.add_argument("--config", metavar="sim.yaml", help="simulator config (docs/simulator.md; "
                   "default: the paper's road-riding emulator on a virtual bus)")
    r.add_argument("--duration", type=number(float, above=0), metavar="S",
                   help="simulated seconds (default: the sim config's duration_s, else until stopped)")
    r.add_argument("--truth-out", metavar="F.npz",
                   help="save the simulator's ground truth (t, angle, torque) for validation")
    r.add_argument("--json", action="store_true", help="print one JSON object")
    r.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    import can

    from contract.errors import ConfigError
    from ergorig.session import stop_on_signals
    from ergorig.virtual_rig import load_sim_config
    from sim_hw.rig import VirtualRig
    from sim_hw.runner import SimRunner

    cfg = load_sim_config(args.config)
    bus_kw = dict(cfg.bus)
    if bus_kw.get("interface") == "udp_multicast":
        raise ConfigError(f"{args.config} [bus.interface]: udp_multicast sends off this machine; "
                          "use remote (python-can-remote on 127.0.0.1) or socketcan")
    if bus_kw.get("interface") == "virtual":
        bus_kw.setdefault("preserve_timestamps", True)
    try:
        bus = can.Bus(**bus_kw)
    except (can.CanError, OSError, ValueError) as e:
        raise ConfigError(f"{args.config or '<defaults>'} [bus]: cannot open {bus_kw}: {e}") from None
    stop = threading.Event()
    duration = args.duration if args.duration is not None else cfg.duration_s
    try:
        rig = VirtualRig(cfg, keep_truth=bool(args.truth_out))
        runner = SimRunner(rig, bus, realtime=cfg.realtime, duration_s=duration, stop=stop)
        with stop_on_signals(stop):
            runner.start()
            while not runner.done.wait(0.2):
                pass
            runner.join()
    finally:
        bus.shutdown()
    if runner.error is not None:
        raise runner.error
    out = {"frames_sent": runner.sent, "samples": rig.k, "late_ms_max": runner.late_ms_max,
           **runner.fault_report()}
    if args.truth_out:
        from typing import Any

        import numpy as np

        arrays: dict[str, Any] = rig.truth.arrays()
        np.savez_compressed(args.truth_out, **arrays)
        out["truth"] = args.truth_out
    if args.json:
        emit_json(out)
    else:
        print(f"sent {runner.sent} frames for {rig.k} samples")
    return OK
