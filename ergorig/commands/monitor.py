"""``ergorig monitor REC`` — when did a recording stop behaving like its model?"""

from __future__ import annotations

import argparse

from ergorig.cli_util import OK, console, emit_json, number, stderr_log


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "monitor", help="judge each crank cycle of a recording against its nominal model",
        description="Run the model monitor over a finished MCAP recording as it would have "
                    "run live: each crank cycle's mismatch between the measured crank angle "
                    "and the nominal drive simulated on the measured torque and the "
                    "recorded T_Eff, against the shape and noise floor of the first cycles "
                    "(the reference), and an event where the rig left its model and where "
                    "it came back.  Exit 0 with the result (events or none), 2 on bad "
                    "input.  See docs/monitor.md.")
    p.add_argument("recording", metavar="REC", help="an .mcap recording of ours")
    p.add_argument("--reference-cycles", type=number(int, at_least=5, at_most=10_000),
                   default=20, metavar="N", help="cycles that set the reference, 5–10000 "
                   "(default 20)")
    p.add_argument("--window-cycles", type=number(int, at_least=1, at_most=20), default=4,
                   metavar="N", help="cycles simulated together, 1–20 (default 4)")
    p.add_argument("--consecutive", type=number(int, at_least=1, at_most=100), default=3,
                   metavar="N", help="cycles above the floor in a row that raise an event, "
                   "1–100 (default 3)")
    p.add_argument("--cycles", action="store_true", help="with --json: every cycle's "
                   "figures too")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from pipeline.monitor import MonitorSettings, replay
    from pipeline.recording import read_mcap, read_t_eff

    log = stderr_log(args.json)
    settings = MonitorSettings(window_cycles=args.window_cycles,
                               reference_cycles=args.reference_cycles,
                               consecutive=args.consecutive)
    log(f"reading {args.recording}")
    rec = read_mcap(args.recording)
    out = replay(rec, read_t_eff(args.recording, len(rec.t)), settings)
    if args.json:
        emit_json(out if args.cycles else {k: v for k, v in out.items() if k != "cycles"})
        return OK
    c = console()
    nd = out["nominal"]
    c.print(f"[bold]{out['source']}[/]: nominal {nd['kind']} drive, I_Eff {nd['I_Eff']:g} "
            f"kg·m²" + (f", K_Eff {nd['K_Eff']:g} N·m/rad" if nd.get("K_Eff") else "")
            + f"; resistance from the {out['resistance']}", soft_wrap=True, highlight=False)
    for e in out["events"]:
        c.print(f"t = {e['t']:.1f} s: {e['description']}", soft_wrap=True, highlight=False)
    c.print(out["summary"], soft_wrap=True, highlight=False)
    return OK
