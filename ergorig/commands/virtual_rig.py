"""``ergorig virtual-rig`` — the main job on the embedded default."""

from __future__ import annotations

import argparse
import sys
from typing import Any

from ergorig.cli_util import OK, console, emit_json, endpoint, number, output_dir


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "virtual-rig", help="simulated rider on the virtual rig → daemon → Zenoh + MCAP",
        description="Run the virtual rig (the paper's road-riding emulator by default) and the "
                    "acquisition daemon in one process: frames on a private python-can virtual "
                    "channel, samples published on Zenoh (loopback), everything recorded to "
                    "MCAP.  Prints a summary at the end.")
    p.add_argument("--duration", type=number(float, above=0), default=20.0, metavar="S",
                   help="seconds (20)")
    p.add_argument("--out", default="recordings", metavar="DIR", help="recording directory")
    p.add_argument("--config", metavar="F", help="rig config YAML (daemon side)")
    p.add_argument("--sim-config", metavar="F", help="simulator config YAML (docs/simulator.md)")
    p.add_argument("--calibration", metavar="F", help="calibration file for the daemon "
                   "(default: the simulator's true curve)")
    p.add_argument("--preset", choices=["road", "monark"], help="Table 1 drive configuration")
    p.add_argument("--rig-id", metavar="ID", help="rig id used in keys and file names "
                   "(default: the config's rig_id, 'virtual')")
    p.add_argument("--zenoh-listen", action="append", metavar="EP", type=endpoint,
                   help="Zenoh listen endpoint (default tcp/127.0.0.1:7447); repeatable")
    p.add_argument("--fast", action="store_true",
                   help="as fast as possible with simulated timestamps (not paced)")
    p.add_argument("--monitor", action="store_true", help="run the model monitor beside the "
                   "daemon, in its own process (docs/monitor.md)")
    p.add_argument("--json", action="store_true", help="print the summary as JSON")
    p.add_argument("--no-progress", action="store_true",
                   help="no progress lines on stderr (one a second by default)")
    p.set_defaults(func=run)


def _progress_printer(enabled: bool) -> Any:
    if not enabled:
        return None
    err = console(stderr=True)
    last = [-1.0]
    finished = [False]

    def show(t: float, total: float, daemon: Any) -> None:
        # Once a second, and the end once: no line before there is something to show.
        if finished[0] or (t - last[0] < 1.0 and t < total) or not daemon.tally.torque_n:
            return
        last[0] = t
        finished[0] = t >= total
        st = daemon.tally
        cad = f"{daemon.tally.cadences[-1]:5.1f}" if daemon.tally.cadences else "  -  "
        tq = st.torque_sum / st.torque_n
        err.print(f"[{t:5.1f}/{total:.0f} s] samples {st.samples:7d}  cadence {cad} rpm  "
                      f"mean torque {tq:5.1f} N·m  drops {daemon.asm.counts.dropped_samples}",
                      highlight=False)

    return show


def run(args: argparse.Namespace) -> int:
    from rig.virtual import run_virtual_rig

    output_dir(args.out, "--out")           # before anything runs
    sim_ov = {"preset": args.preset} if args.preset else None
    summary = run_virtual_rig(
        args.duration, args.out, config=args.config, sim_config=args.sim_config,
        rig_id=args.rig_id, zenoh_listen=args.zenoh_listen, realtime=not args.fast,
        sim_overrides=sim_ov, calibration=args.calibration,
        overrides={"monitor": {"enabled": True}} if args.monitor else None,
        progress=_progress_printer((not args.no_progress and not args.json and sys.stderr.isatty())
                                   or (not args.no_progress and not args.json)))
    if args.json:
        emit_json(summary)
    else:
        print_summary(summary)
    return int(summary.get("exit_code", OK))


def print_summary(s: dict[str, Any]) -> None:
    from rich.table import Table

    if s.get("source", "virtual rig") == "virtual rig":
        title = (f"virtual rig {s['rig_id']}: {s['simulated_s']:.1f} s simulated "
                 f"in {s['elapsed_s']:.1f} s")
    else:
        title = f"rig {s['rig_id']} on {s['source']}: {s['recorded_s']:.1f} s recorded"
    t = Table(title=title, show_header=False)
    rr = s["residual_range_deg"]
    rows = [
        ("samples", f"{s['samples']}"),
        ("frames", f"{s['frames']}"),
        ("drops", f"{s['drops']} (dropped {s['dropped_samples']}, "
                  f"incomplete {s['incomplete_samples']})"),
        ("cycles", f"{s['cycles']}"),
        ("mean cadence", f"{s['mean_cadence_rpm']:.2f} rpm" if s["mean_cadence_rpm"] else "-"),
        ("mean torque", f"{s['mean_torque_Nm']:.2f} N·m" if s["mean_torque_Nm"] else "-"),
        ("residual range", f"{rr[0]:+.3f} … {rr[1]:+.3f} deg" if rr else "-"),
        ("zenoh", ", ".join(s["zenoh_listen"]) if s["zenoh_listen"] else "off"),
        ("MCAP", s["mcap"] or "off"),
    ]
    if s.get("monitor") is not None:
        m = s["monitor"]
        rows.append(("model monitor", f"{m['cycles']} cycles, {m['events']} event(s) of "
                     "leaving the model" + (f", {m['dropped_samples']} samples not judged"
                                            if m["dropped_samples"] else "")))
    for k, v in rows:
        t.add_row(k, v)
    c = console()
    c.print(t)
    for w in s.get("warnings", []):
        c.print(f"[yellow]warning:[/] {w}", highlight=False)
