"""``ergorig discover REC`` — find what the nominal model left out."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

from contract.limits import RANGES
from ergorig.cli_util import OK, Heartbeat, console, emit_json, endpoint, number, output_dir, stderr_log
from ergorig.commands.control import add_credentials, credentials


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "discover", help="locate a model mismatch, name the missing physics, fit it",
        description="Simulate the nominal model (from the sidecar or the MCAP metadata) driven "
                    "by the recorded torque, locate the mismatch in crank angle, test a library "
                    "of physical effects (drivetrain_compliance, freewheel_decoupling, "
                    "speed_dependent_resistance, inertia_error, sensor_delay, "
                    "torque_sensor_gain, sensor_lowpass, periodic_load, drivetrain_backlash, "
                    "and any an installed package registers in the ergorig.effects entry "
                    "points) on held-out cycles, and report what earns its place, with the "
                    "confusable alternatives, the experiment that separates them, and what "
                    "the recording could not have shown.  With --active: record a baseline "
                    "on the virtual rig (--rig virtual) or on a lab rig through its running "
                    "daemon (--rig ID --config RIG.yaml, the operator prompted for each "
                    "change), run that experiment and decide on it.  Exit 0 on a result, 2 "
                    "on bad input, 3 when the rig cannot be reached.  See docs/discovery.md.")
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
    p.add_argument("--seed", type=number(int, at_least=0), default=7, help="with --demo")
    p.add_argument("--active", action="store_true",
                   help="record a baseline on a rig, discover, and where explanations stay "
                        "confusable run the experiment that separates them and decide on it")
    p.add_argument("--rig", metavar="ID", help="with --active: the rig: 'virtual', or a lab "
                   "rig's id (then --config is its rig config, and the operator is asked to "
                   "make each change)")
    p.add_argument("--connect", metavar="EP", type=endpoint, help="with --active on a lab rig: the daemon's "
                   "Zenoh endpoint (default: the rig config's first zenoh.listen)")
    p.add_argument("--control", metavar="EP", help="with --active on a lab rig: the daemon's "
                   "control endpoint (control_api.listen): a known inertia is then set through "
                   "the servo, with the operator identity below")
    add_credentials(p)
    p.add_argument("--cadence", metavar="RPM[,RPM]", help="with --active on a lab rig: the "
                   "baseline's cadence, or two (half the recording each), "
                   f"{RANGES['cadence'][0]:g}–{RANGES['cadence'][1]:g} rpm; default: the "
                   "rider's own")
    p.add_argument("--sim-config", metavar="F", help="with --active --rig virtual: the "
                   "simulator config, the hidden truth (default: the simulator's defaults)")
    p.add_argument("--config", metavar="F", help="with --active: the rig config, whose drive "
                   "is the nominal model (default: the built-in defaults)")
    p.add_argument("--seconds", type=float, default=75.0, metavar="S",
                   help="with --active: each riding recording's length (default: 75)")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:

    err = console(stderr=True)
    out_dir = output_dir(args.report, "--report") if args.report else None
    with Heartbeat(stderr_log(args.json)) as beat:
        return _run(args, out_dir, beat.say, err)


def _run(args: argparse.Namespace, out_dir: Path | None, progress: Any, err: Any) -> int:
    from contract.errors import ConfigError
    from discovery_service import runs as comp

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
    if args.recording:
        from pipeline.recording import read_model_events

        out["model_events"] = read_model_events(args.recording)
    if not args.json:                   # under --json they are in the JSON
        for w in out["warnings"]:
            err.print(f"warning: {w}", highlight=False, soft_wrap=True)
    if truth:
        out["demo"] = truth
    if out_dir:
        from reports.discovery import report

        out["report"] = report(d, out_dir)
    if args.json:
        emit_json(out)
        return OK
    show(out)
    if out.get("model_events"):
        from ergorig.commands.analyze import print_model_events

        print_model_events(out["model_events"])
    return OK


def _cadences(text: str | None) -> tuple[float, ...]:
    from contract.errors import ConfigError
    from contract.limits import RANGES

    if not text:
        return ()
    try:
        vals = tuple(float(x) for x in text.split(","))
    except ValueError:
        vals = ()
    lo, hi, _ = RANGES["cadence"]
    if not 1 <= len(vals) <= 2 or not all(lo <= v <= hi for v in vals):
        raise ConfigError(f"--cadence {text!r}: expected one or two cadences, {lo:g} to "
                          f"{hi:g} rpm, joined by ','")
    return vals


def _stderr_ask(prompt: str) -> str:
    """The operator's prompt on stderr (stdout is the JSON), the answer from stdin."""
    from contract.errors import ConfigError

    sys.stderr.write(prompt + " ")
    sys.stderr.flush()
    line = sys.stdin.readline()
    if not line:
        raise ConfigError("discover --active: the operator's input (stdin) closed before the "
                          "loop finished; what was recorded is kept")
    return line


def _active_lab(args: argparse.Namespace, out_dir: Path | None, progress: Any
                ) -> dict[str, Any]:
    """The loop on a lab rig: its daemon keeps running; the operator makes each change."""
    import tempfile

    from contract.config import load_config
    from contract.errors import ConfigError
    from discovery_service.active import active_loop, believed_drive
    from discovery_service.lab import ConsoleOperator, LabActiveRig
    from rig.config import RigConfig

    if args.sim_config:
        raise ConfigError("discover --active: --sim-config is the virtual rig's hidden truth; "
                          "a lab rig has its own")
    if not args.config:
        raise ConfigError(f"discover --active --rig {args.rig}: give --config, the rig's "
                          "config (its drive is the nominal model, its zenoh.listen the "
                          "daemon's endpoint)")
    cfg = load_config(RigConfig, args.config, env_prefix="ERGORIG_")
    if cfg.rig_id != args.rig:
        raise ConfigError(f"{args.config} [rig_id]: {cfg.rig_id!r}, not the --rig "
                          f"{args.rig!r} asked for")
    connect = args.connect or (cfg.zenoh.listen[0] if cfg.zenoh.listen else None)
    if not connect:
        raise ConfigError(f"{args.config} [zenoh.listen]: empty; give --connect, the "
                          "daemon's endpoint")
    nominal = believed_drive(cfg)

    def tell(m: str) -> None:
        sys.stderr.write(m + "\n")

    op = ConsoleOperator(_stderr_ask, tell)
    control = None
    if args.control:
        from daq.control_api import request

        password, tls = credentials(args)

        def control(command: str, body: dict[str, Any]) -> dict[str, Any]:
            return request(args.control, cfg.rig_id, command, body, args.user, password,
                           tls=tls)

    with LabActiveRig(cfg.rig_id, connect, cfg.sample_rate_hz, cfg.crank_length_m, nominal,
                      op, progress, _cadences(args.cadence), max_seconds=args.seconds,
                      control=control, data_key_file=cfg.zenoh.data_key_file) as rig:
        # Always said, on the operator's terminal: where the recordings are if it stops.
        d = out_dir or Path(tempfile.mkdtemp(prefix="ergorig-active-"))
        tell(f"recordings go to {d}")
        return active_loop(rig, nominal, args.seconds, d, progress)


def _active(args: argparse.Namespace, out_dir: Path | None, progress: Any) -> int:
    from contract.errors import ConfigError
    from discovery_service.virtual import run_active

    if args.recording or args.demo:
        raise ConfigError("discover --active records its own baseline: give no REC or --demo")
    if not args.rig:
        raise ConfigError("discover --active: give --rig virtual, or a lab rig's id with "
                          "--config (its rig config)")
    if not 20.0 <= args.seconds <= 600.0:
        raise ConfigError(f"--seconds {args.seconds:g}: expected 20 to 600")
    if args.rig == "virtual":
        for flag in ("connect", "cadence", "control"):
            if getattr(args, flag):
                raise ConfigError(f"discover --active: --{flag} is for a lab rig; the virtual "
                                  "rig's rider follows --sim-config")
        out = run_active(args.sim_config, args.config, args.seconds, out_dir, progress)
    else:
        out = _active_lab(args, out_dir, progress)
    base = out.pop("baseline_discovery")
    if out_dir:
        from reports.discovery import report

        out["report"] = report(base, out_dir)
    if args.json:
        emit_json(out)
        return OK
    c = console()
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
    from rich.table import Table

    c = console()
    if "demo" in o:
        c.print(f"[bold]demo[/]: concealed {o['demo']['concealed']} {o['demo']['truth']}")
    c.print(o["summary"])
    # Effect names are never cut ("drivetrain_complia…"): the other columns wrap.
    t = Table()
    t.add_column("effect", no_wrap=True,
                 min_width=max((len(e["name"]) for e in o["effects"]), default=6))
    for head in ("parameters", "held-out rms after (°)", "evidence z"):
        t.add_column(head, min_width=max(len(w) for w in head.split()))
    from pipeline.discovery.describe import PARAM_UNITS

    for e in o["effects"]:
        # One parameter a line, with its uncertainty and unit: wrapped, never cut.
        # A parameter a profile leaves open gives that range, not its held stderr.
        ps = "\n".join(f"{k} {v:.4g}" + (f" ({r[0]:.4g}–{r[1]:.4g})"
                                          if (r := e.get("profile_range", {}).get(k))
                                          else f" ± {o_se:.2g}"
                                          if (o_se := e['stderr'].get(k)) else "")
                        + (f" {u}" if (u := PARAM_UNITS.get(k, "")) else "")
                        for k, v in e["params"].items())
        name = e["name"] if e.get("identified", True) else e["name"] + "\n(not identified)"
        t.add_row(name, ps, f"{e['rms_after_deg']:.4f}", f"{e['z']:.1f}")
    if o["effects"]:
        c.print(t)
    c.print(f"held-out rms {o['rms_before_deg']:.4f}° → {o['rms_after_deg']:.4f}°, noise floor "
            f"{o['noise_floor_deg']:.4f}°; explained: {o['residual_explained']}; "
            f"{o['elapsed_s']:.1f} s")
    for v in (o.get("report") or {}).values():
        c.print(f"figure: {v}", soft_wrap=True, highlight=False)
