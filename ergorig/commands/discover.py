"""``ergorig discover REC`` — find what the nominal model left out."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

from ergorig.cli_util import OK, emit_json, output_dir


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "discover", help="locate a model mismatch, name the missing physics, fit it",
        description="Simulate the nominal model (from the sidecar or the MCAP metadata) driven "
                    "by the recorded torque, locate the mismatch in crank angle, test a library "
                    "of physical effects (drivetrain_compliance, freewheel_decoupling, "
                    "speed_dependent_resistance, inertia_error, sensor_delay, "
                    "torque_sensor_gain, sensor_lowpass, periodic_load) on held-out cycles, "
                    "and report what earns its place, with the confusable alternatives and "
                    "the experiment that separates them.  With --active --rig virtual: record "
                    "a baseline, and run that experiment and decide on it.  Exit 0 on a "
                    "result, 2 on bad input.  See docs/discovery.md.")
    p.add_argument("recording", nargs="?", metavar="REC", help=".mcap or .csv (+ .yaml sidecar)")
    p.add_argument("--sidecar", metavar="F", help="sidecar YAML of an interchange CSV "
                   "(default: REC with .yaml)")
    p.add_argument("--report", metavar="DIR", help="plots: mismatch, harmonics, trajectories")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.add_argument("--demo", action="store_true",
                   help="make a concealed-effect recording on the virtual rig and run on it")
    p.add_argument("--demo-effect", default="drivetrain_compliance", metavar="NAME",
                   help="with --demo: an effect, several joined by '+', 'none', or "
                        "'outside:' and one of encoder_eccentricity, crank_locked_load, "
                        "clock_drift, force_crosstalk (out-of-library faults)")
    p.add_argument("--seed", type=int, default=7, help="with --demo")
    p.add_argument("--active", action="store_true",
                   help="record a baseline on a rig, discover, and where explanations stay "
                        "confusable run the experiment that separates them and decide on it")
    p.add_argument("--rig", metavar="ID", help="with --active: the rig ('virtual')")
    p.add_argument("--sim-config", metavar="F", help="with --active --rig virtual: the "
                   "simulator config, the hidden truth (default: the simulator's defaults)")
    p.add_argument("--config", metavar="F", help="with --active: the rig config, whose drive "
                   "is the nominal model (default: the built-in defaults)")
    p.add_argument("--seconds", type=float, default=75.0, metavar="S",
                   help="with --active: each riding recording's length (default: 75)")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from rich.console import Console

    from contract.errors import ConfigError
    from ergorig import discover as comp

    err = Console(stderr=True)

    def progress(msg: str) -> None:
        if not args.json or sys.stderr.isatty():
            err.print(f"… {msg}", highlight=False)

    out_dir = output_dir(args.report, "--report") if args.report else None
    if args.active:
        return _active(args, out_dir, progress)
    for flag in ("rig", "sim_config", "config"):
        if getattr(args, flag):
            raise ConfigError(f"discover: --{flag.replace('_', '-')} goes with --active")
    truth = None
    if args.demo:
        d, sc, path = comp.run_demo(args.demo_effect, args.seed, out_dir, progress)
        truth = {"concealed": sc.name, "truth": sc.truth, "recording": str(path)}
    elif args.recording:
        d = comp.run_file(args.recording, args.sidecar, progress)
    else:
        raise ConfigError("discover: give a recording, or --demo")
    out = d.to_dict()
    for w in out["warnings"]:
        err.print(f"warning: {w}", highlight=False)
    if truth:
        out["demo"] = truth
    if out_dir:
        from ergorig.discovery_figures import report

        out["report"] = report(d, out_dir)
    if args.json:
        emit_json(out)
        return OK
    show(out)
    return OK


def _active(args: argparse.Namespace, out_dir: Path | None, progress: Any) -> int:
    from contract.errors import ConfigError
    from ergorig import discover as comp

    if args.recording or args.demo:
        raise ConfigError("discover --active records its own baseline: give no REC or --demo")
    if args.rig != "virtual":
        raise ConfigError(
            f"discover --active --rig {args.rig or '(none)'}: this version runs the loop on "
            "--rig virtual only; on a lab rig, run the experiment that `alternatives` names "
            "(docs/discovery.md) and discover each recording")
    if not 20.0 <= args.seconds <= 600.0:
        raise ConfigError(f"--seconds {args.seconds:g}: expected 20 to 600")
    out = comp.run_active(args.sim_config, args.config, args.seconds, out_dir, progress)
    base = out.pop("baseline_discovery")
    if out_dir:
        from ergorig.discovery_figures import report

        out["report"] = report(base, out_dir)
    if args.json:
        emit_json(out)
        return OK
    from rich.console import Console

    c = Console()
    c.print(out["summary"], highlight=False)
    for x in out["experiments"]:
        c.print(f"experiment: {x['experiment']} → {x['decided'] or 'undecided'} "
                f"(z = {x['z']:.1f}); recording {x['recording']}", soft_wrap=True,
                highlight=False)
    for v in (out.get("report") or {}).values():
        c.print(f"figure: {v}", soft_wrap=True, highlight=False)
    c.print(f"{out['elapsed_s']:.1f} s")
    return OK


def show(o: dict) -> None:
    from rich.console import Console
    from rich.table import Table

    c = Console()
    if "demo" in o:
        c.print(f"[bold]demo[/]: concealed {o['demo']['concealed']} {o['demo']['truth']}")
    c.print(o["summary"])
    # Effect names are never cut ("drivetrain_complia…"): the other columns wrap.
    t = Table()
    t.add_column("effect", no_wrap=True,
                 min_width=max((len(e["name"]) for e in o["effects"]), default=6))
    for head in ("parameters", "held-out rms after (°)", "evidence z"):
        t.add_column(head)
    for e in o["effects"]:
        ps = ", ".join(f"{k}={v:.4g}" + (f"±{o_se:.2g}" if (o_se := e['stderr'].get(k)) else "")
                       for k, v in e["params"].items())
        t.add_row(e["name"], ps, f"{e['rms_after_deg']:.4f}", f"{e['z']:.1f}")
    if o["effects"]:
        c.print(t)
    c.print(f"held-out rms {o['rms_before_deg']:.4f}° → {o['rms_after_deg']:.4f}°, noise floor "
            f"{o['noise_floor_deg']:.4f}°; explained: {o['residual_explained']}; "
            f"{o['elapsed_s']:.1f} s")
    for v in (o.get("report") or {}).values():
        c.print(f"figure: {v}", soft_wrap=True, highlight=False)
