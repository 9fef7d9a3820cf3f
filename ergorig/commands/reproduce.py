"""``ergorig reproduce`` — the paper's four conditions and its frequency sweep."""

from __future__ import annotations

import argparse

from ergorig.cli_util import (
    CHECKS_FAILED,
    OK,
    Heartbeat,
    console,
    emit_json,
    number,
    output_dir,
    stderr_log,
    table,
)


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "reproduce", help="re-run the paper's experiments on the virtual rig and check them",
        description="Simulate Table 1's four conditions and a 20–100 rpm sweep for both drive "
                    "configurations (compliant truth, K ≈ 3000 N·m/rad), analyse them, and check "
                    "the paper's findings.  Exit 1 if a check fails.")
    p.add_argument("--report", metavar="DIR", help="write figures (Figs. 3–5) and recordings")
    p.add_argument("--workers", type=number(int, at_least=1), metavar="N",
                   help="parallel simulations (default: one per core, at most one per case)")
    p.add_argument("--seed", type=number(int, at_least=0), default=1,
                   help="seed of the simulated riders (the same seed gives the same results)")
    g = p.add_mutually_exclusive_group()
    g.add_argument("--sim-config", metavar="F", help="the simulated lab's rider and sensors "
                   "(a simulator config; default: sim_hw/profiles/paper-lab.yaml, as untidy "
                   "as the paper's lab)")
    g.add_argument("--tidy", action="store_true", help="the simulator's tidy defaults instead "
                   "(the checks of the paper's data statistics then fail)")
    p.add_argument("--configured", action="store_true", help="skip the lab's procedure (the "
                   "wizard's pot calibration and stiffness step on each drive, about a minute): "
                   "tell the analysis the configured K_Eff and set the brake directly (the "
                   "'T_Eff as set' check then fails: nothing allows for wind friction)")
    p.add_argument("--no-sweeps", action="store_true", help="Table 1's four conditions only: "
                   "no frequency sweeps, so no Bode fits or transition frequencies, and with "
                   "--report no figures or table (their checks are not made, and the output "
                   "says so)")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from harness import reproduce
    from rig.virtual import PAPER_LAB

    report = output_dir(args.report, "--report") if args.report else None
    profile = None if args.tidy else (args.sim_config or PAPER_LAB)
    with Heartbeat(stderr_log(args.json, prefix="")) as beat:
        doing = ["starting the worker processes"]
        beat.say(f"reproduce: seed {args.seed}, {doing[0]}")

        def progress(i: int, n: int, what: str) -> None:
            beat.say(f"[{i}/{n}] {what}", doing[0])

        def phase(what: str) -> None:
            doing[0] = what
            beat.say(f"… {what}", what)

        res = reproduce.run(report, args.workers, progress, args.seed, profile=profile,
                            calibrate=not args.configured, sweeps=not args.no_sweeps,
                            phase=phase)
    if args.json:
        emit_json(res)
    else:
        show(res)
    return OK if res["passed"] else CHECKS_FAILED


def show(res: dict) -> None:
    c = console()
    # One column per case, one row per measure: fits 80 columns, units in the cells.
    cases = res["cases"]
    t = table("", *(k["name"] for k in cases), title="Table 1 conditions",
              caption="; ".join(f"{k['name']}: {k['title']}" for k in cases))
    rows = [("rigid residual rms", lambda k: f"{k['rigid_rms_deg']:.3f}°"),
            ("compliant residual rms", lambda k: f"{k['compliant_rms_deg']:.4f}°"),
            ("rigid model's phase", lambda k: "inverted" if k["phase_inverted"] else "same"),
            ("K_Eff fitted (N·m/rad)", lambda k: f"{k['compliant_K_Eff']:.0f}"),
            ("residual in 4 harmonics", lambda k: f"{k['residual_power_4h_pct']:.1f} %"),
            ("torque sd", lambda k: f"{k['torque_sd_Nm']:.2f} N·m"),
            ("smoothing's rms change", lambda k: f"{k['smoothing_rms_deg']:.4f}°")]
    for label, cell in rows:
        t.add_row(label, *(cell(k) for k in cases))
    c.print(t)
    b = table("drive", "I_Eff measured / planner (kg·m²)",
              "K_Eff measured / configured (N·m/rad)", "C_Eff measured (N·m·s/rad)",
              "ω_z (rpm)", title="Frequency response (Bode) fits")
    for s, v in res["bode"].items():
        f, nm = v["fitted"], v["nominal"]
        b.add_row(s, f"{f['I_Eff']:.2f} / {nm['I_Eff']:.2f}",
                  f"{f['K_Eff']:.0f} / {nm['K_Eff']:.0f}", f"{f['C_Eff']:.2f}",
                  f"{v['transition_rpm']:.1f}")
    if res["bode"]:
        c.print(b)
    d = res["road_minus_ergo_rms_deg"]
    c.print(f"road vs ergometer residual rms difference: {d['60rpm']:.2f}° at 60 rpm "
            f"(paper 0.63°), {d['75rpm']:.2f}° at 75 rpm (paper 0.80°)")
    for ch in res["checks"]:
        mark = "[green]PASS[/]" if ch["passed"] else "[red]FAIL[/]"
        c.print(f"{mark} {ch['check']}: {ch['detail']}")
    for what in res.get("not_checked", []):
        c.print(f"[yellow]NOT CHECKED[/] {what}", highlight=False)
    for name, p in (res.get("report") or {}).items():
        c.print(f"figure {name}: {p}", soft_wrap=True, highlight=False)
