"""``ergorig monitor REC`` / ``ergorig monitor --rig ID`` — when did a recording, or
a running rig, stop behaving like its model?"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Callable
from typing import TYPE_CHECKING

from ergorig.cli_util import OK, console, emit_json, endpoint, number, stderr_log

if TYPE_CHECKING:
    from pipeline.monitor import MonitorSettings


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "monitor", help="judge each crank cycle of a recording or a running rig against "
                        "its nominal model",
        description="The model monitor: each crank cycle's mismatch between the measured "
                    "crank angle and the nominal drive simulated on the measured torque and "
                    "T_Eff, against the shape and noise floor of the first cycles (the "
                    "reference), and an event where the rig left its model and where it came "
                    "back.  REC: over a finished MCAP recording, as it would have run live.  "
                    "--rig ID: live, on the rig's running daemon over Zenoh, one line per "
                    "event, until --duration or Ctrl-C.  Exit 0 with the result (events or "
                    "none), 2 on bad input, 3 when the rig cannot be reached, 130 on Ctrl-C.  "
                    "See docs/monitor.md.")
    p.add_argument("recording", nargs="?", metavar="REC", help="an .mcap recording of ours")
    p.add_argument("--rig", metavar="ID", action="append", help="live: the running rig with "
                   "this id; repeat it for several rigs behind one Zenoh router (--connect "
                   "the router's endpoint)")
    p.add_argument("--config", metavar="F", help="with --rig: the rig config (its endpoint, "
                   "data key, nominal drive and calibration file)")
    p.add_argument("--connect", metavar="EP", type=endpoint, help="with --rig: the daemon's "
                   "Zenoh endpoint (default: the rig config's first listen endpoint)")
    p.add_argument("--duration", type=number(float, at_least=1, at_most=86400, unit="s"),
                   metavar="S", help="with --rig: stop after this many seconds of the rig's "
                   "samples (default: until Ctrl-C)")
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
    from contract.errors import ConfigError
    from pipeline.monitor import MonitorSettings, replay
    from pipeline.recording import read_mcap, read_t_eff

    if (args.recording is None) == (args.rig is None):
        raise ConfigError("monitor: give a recording (REC) or a running rig (--rig ID), "
                          "one of the two")
    log = stderr_log(args.json)
    settings = MonitorSettings(window_cycles=args.window_cycles,
                               reference_cycles=args.reference_cycles,
                               consecutive=args.consecutive)
    if args.rig is not None:
        return _live(args, settings, log)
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
    for e in sorted(out["events"] + out["diagnoses"], key=lambda e: e["t"]):
        c.print(f"t = {e['t']:.1f} s: {e['description']}", soft_wrap=True, highlight=False)
    c.print(out["summary"], soft_wrap=True, highlight=False)
    return OK


def _live(args: argparse.Namespace, settings: MonitorSettings, log: Callable[[str], None]
          ) -> int:
    """One line per event and diagnosis as it happens (with --json, one JSON object per
    line, each naming its rig), and a summary line per rig when it stops."""
    from contract.errors import ConfigError
    from pipeline.monitor import ModelDiagnosis, ModelEvent
    from rig.monitor import live_monitors, watch_all

    rigs: list[str] = args.rig
    if len(set(rigs)) != len(rigs):
        raise ConfigError(f"monitor: --rig {' '.join(rigs)}: a rig named twice")
    c = console()
    events: dict[str, list[dict]] = {r: [] for r in rigs}
    cycles = dict.fromkeys(rigs, 0)
    reference = dict.fromkeys(rigs, 0)

    def on(rig: str, x: object) -> None:
        if isinstance(x, ModelDiagnosis):
            d = {"rig": rig, "kind": "diagnosis", **x.to_dict(), "description": x.describe()}
        elif isinstance(x, ModelEvent):
            d = {"rig": rig, **x.to_dict(), "description": x.describe()}
            events[rig].append(d)
        else:
            cycles[rig] += 1
            reference[rig] += getattr(x, "change_deg", 0.0) is None
            return
        if args.json:
            print(json.dumps(d), flush=True)
        else:
            who = f"rig {rig!r}, " if len(rigs) > 1 else ""
            c.print(f"{who}t = {d['t']:.1f} s: {d['description']}", soft_wrap=True,
                    highlight=False)
            sys.stdout.flush()

    with live_monitors(rigs, config=args.config, connect=args.connect,
                       settings=settings) as mons:
        for m in mons:
            nd = m.nominal
            log(f"monitoring rig {m.link.rig_id!r}: nominal {nd.kind} drive, I_Eff "
                f"{nd.I_Eff:g} kg·m²" + (f", K_Eff {nd.K_Eff:g} N·m/rad" if nd.K_Eff else "")
                + f"; the first {settings.reference_cycles} cycles are the reference")
        try:
            watch_all(mons, duration_s=args.duration, on=on)
        finally:
            for r in rigs:
                left = sum(e["kind"] == "mismatch" for e in events[r])
                judged = cycles[r] - reference[r]
                said = (f"rig {r!r}: {judged} cycles judged after {reference[r]} of "
                        f"reference; it left its model {left} time(s)" if judged else
                        f"rig {r!r}: {cycles[r]} cycles, all of them still the reference")
                if args.json:
                    print(json.dumps({"rig": r, "summary": said, "cycles_judged": judged,
                                      "reference_cycles": reference[r],
                                      "events": len(events[r])}), flush=True)
                else:
                    c.print(said, soft_wrap=True, highlight=False)
    return OK
