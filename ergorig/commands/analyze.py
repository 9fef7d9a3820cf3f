"""``ergorig analyze REC`` — the paper's analysis of one recording."""

from __future__ import annotations

import argparse
from pathlib import Path

from contract.limits import RANGES
from ergorig.cli_util import OK, console, emit_json, in_range, number, output_dir, stderr_log


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "analyze", help="fit the rigid and compliant models to a recording",
        description="Select the ten consecutive cycles closest to the target cadence, average "
                    "and Fourier-smooth them, fit the noncompliant and compliant models by "
                    "simulation with torque/initial-condition optimisation, and refine I, K, C "
                    "against the frequency response.  Input: our MCAP, or the interchange CSV "
                    "with its YAML sidecar (docs/interchange.md).")
    p.add_argument("recording", metavar="REC", help=".mcap or .csv")
    p.add_argument("--sidecar", metavar="F", help="sidecar YAML (default: REC with .yaml)")
    add_analysis_options(p)
    p.add_argument("--report", metavar="DIR", help="write Fig. 3/4- and Fig. 5-style PNGs here "
                   "(a directory; checked before the analysis runs)")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.set_defaults(func=run)


def add_analysis_options(p: argparse.ArgumentParser) -> None:
    """The analysis's own options, shared with ``ergorig batch analyze``."""
    p.add_argument("--target-cadence", type=in_range(RANGES["cadence"]),
                   metavar="RPM", help="cadence whose 10 cycles are analysed, "
                   f"{RANGES['cadence'][0]:g}–{RANGES['cadence'][1]:g} rpm "
                   "(default: the median); a target far from every cycle is warned about")
    p.add_argument("--torque-budget", type=number(float, at_least=0, at_most=20, unit="N·m"),
                   default=1.0, metavar="NM", help="rms torque change the optimiser may make, "
                   "0–20 N·m (default 1 N·m, as the paper)")


def run(args: argparse.Namespace) -> int:
    from pipeline.analyze import analyze
    from pipeline.recording import read, read_model_events

    log = stderr_log(args.json)
    d = output_dir(args.report, "--report") if args.report else None
    log(f"reading {args.recording}")
    rec = read(args.recording, args.sidecar)
    log("selecting and averaging cycles, fitting the rigid and compliant models")
    a = analyze(rec, args.target_cadence, args.torque_budget)
    out = a.to_dict()
    out["model_events"] = read_model_events(args.recording)
    for w in out["warnings"]:
        log(f"warning: {w}")
    if d is not None:
        from reports import analysis as figures

        log(f"drawing figures in {d}")
        stem = Path(args.recording).stem
        out["report"] = {
            "trajectories": str(figures.trajectories(a, d / f"{stem}-trajectories.png", stem)),
            "bode": str(figures.bode([(stem, a)], d / f"{stem}-bode.png")),
        }
    if args.json:
        emit_json(out)
        return OK
    print_analysis(out)
    print_model_events(out["model_events"])
    return OK


def print_model_events(events: list[dict]) -> None:
    """The model monitor's events in a recording made with ``--monitor``, one a line."""
    c = console()
    for e in events:
        c.print(f"model monitor, t = {e['t']:.1f} s: {e['description']}", soft_wrap=True,
                highlight=False)


def print_analysis(o: dict) -> None:
    from rich.table import Table

    c = console()
    sel = o["selected_cycles"]
    sm = o["smoothing"]
    c.print(f"[bold]{o['source']}[/]: {o['cadence_rpm']:.2f} rpm, cycles {sel['first_k']}–"
            f"{sel['last_k']} of {sel['available']} ({sel['t_start_s']:.1f}–{sel['t_end_s']:.1f} s)")
    c.print(f"smoothing: torque {sm['torque_harmonics']} harmonics keep "
            f"{100 * sm['torque_power']:.1f} % of AC power; residual {sm['residual_harmonics']} keep "
            f"{100 * sm['residual_power']:.1f} % (rms change {sm['smoothing_rms_deg']:.3f}°); over "
            f"the cycles averaged {100 * sm['residual_power_cycles']:.1f} % (the paper's 72–88 %)")
    # Units in every cell, so that a narrow terminal can wrap but never drop them.
    t = Table("model", "residual rms", "torque change rms", "parameters")
    r, k = o["models"]["rigid"], o["models"]["compliant"]
    given = f"I_Eff {r['params']['I_Eff']:.1f} kg·m² (given)"
    t.add_row("noncompliant", f"{r['rms_deg']:.3f}°" + (" (phase inverted)"
                                                       if r["phase_inverted"] else ""),
              f"{r['torque_change_rms_Nm']:.2f} N·m",
              f"{given}\nT_Eff {r['params']['T_Eff']:.2f} N·m")
    se = k["stderr"]

    def pm(name: str, fmt: str, unit: str) -> str:
        v, e = k["params"][name], se.get(name)
        return f"{name} {v:{fmt}}" + (f" ± {e:{fmt}}" if e is not None else "") + f" {unit}"

    t.add_row("compliant", f"{k['rms_deg']:.3f}°", f"{k['torque_change_rms_Nm']:.2f} N·m",
              "\n".join([given, pm("K_Eff", ".0f", "N·m/rad"), pm("C_Eff", ".2f", "N·m·s/rad"),
                         f"ω_z ≈ {k['transition_rpm']:.1f} rpm"]))
    c.print(t)
    if "report" in o:
        for v in o["report"].values():
            c.print(f"figure: {v}", soft_wrap=True, highlight=False)
