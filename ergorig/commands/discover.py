"""``ergorig discover REC`` — find what the nominal model left out."""

from __future__ import annotations

import argparse
import sys

from ergorig.cli_util import OK, emit_json, output_dir


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "discover", help="locate a model mismatch, name the missing physics, fit it",
        description="Simulate the nominal model (from the sidecar or the MCAP metadata) driven "
                    "by the recorded torque, locate the mismatch in crank angle, test a library "
                    "of physical effects (drivetrain_compliance, freewheel_decoupling, "
                    "speed_dependent_resistance, inertia_error, sensor_delay, "
                    "torque_sensor_gain) on held-out cycles, and report what earns its place, "
                    "with the confusable alternatives and the experiment that separates "
                    "them.  See docs/discovery.md.")
    p.add_argument("recording", nargs="?", metavar="REC", help=".mcap or .csv (+ .yaml sidecar)")
    p.add_argument("--sidecar", metavar="F", help="sidecar YAML of an interchange CSV "
                   "(default: REC with .yaml)")
    p.add_argument("--report", metavar="DIR", help="plots: mismatch, harmonics, trajectories")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.add_argument("--demo", action="store_true",
                   help="make a concealed-effect recording on the virtual rig and run on it")
    p.add_argument("--demo-effect", default="drivetrain_compliance", metavar="NAME",
                   help="with --demo: an effect, two joined by '+', 'none' or 'outside'")
    p.add_argument("--seed", type=int, default=7, help="with --demo")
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
