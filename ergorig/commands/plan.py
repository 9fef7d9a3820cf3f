"""``ergorig plan`` — dynamic equivalence between road riding and the lab."""

from __future__ import annotations

import argparse

from ergorig.cli_util import OK, console, emit_json, in_range, renamed


def register(sub: argparse._SubParsersAction) -> None:
    from contract.limits import RANGES as R

    def rng(name: str) -> str:
        lo, hi, unit = R[name]
        return f"{lo:g}–{hi:g} {unit}"

    p = sub.add_parser("plan", help="plan an emulation: road ↔ ergometer equivalence",
                       description="Dynamic equivalence between road riding and the lab "
                                   "(paper eqs. 3–7, Table 2) and the Martin et al. (1998) "
                                   "road-load model: what a road situation asks of the "
                                   "ergometer, this rig's settings for it, and the road "
                                   "situation a lab setup emulates.")
    ps = p.add_subparsers(dest="plan_command", metavar="WHAT", required=True)
    r = ps.add_parser("road", help="I_Eff, T_Eff, work rate, speed, K_Eff and ω_z of a road situation",
                      description="A road situation's effective inertia and resistance at the "
                                  "crank (eq. 5/6, or eq. 4 with the Martin road load), its "
                                  "drivetrain stiffness and transition cadence ω_z.")
    r.add_argument("--gear", required=True, help="chainring/cog teeth, e.g. 52/17")
    r.add_argument("--cadence", type=in_range(R["cadence"]), required=True, metavar="RPM",
                   help=f"pedalling cadence, rpm ({rng('cadence')})")
    r.add_argument("--model", choices=["eq5", "eq4", "martin"], default="eq5",
                   help="eq5: the paper's simplified form (nominal rider); eq4: explicit masses "
                        "with the Martin road load; martin: the same, named for clarity")
    r.add_argument("--rider-mass", type=in_range(R["rider_mass"]), default=77.8, metavar="KG",
                   help=f"rider mass, kg ({rng('rider_mass')}; eq4/martin)")
    r.add_argument("--bike-mass", type=in_range(R["bike_mass"]), default=12.3, metavar="KG",
                   help=f"bicycle mass, kg ({rng('bike_mass')}; eq4/martin)")
    r.add_argument("--wheel-radius", type=in_range(R["wheel_radius"]), metavar="M",
                   help=f"wheel radius, m ({rng('wheel_radius')}; default 0.343, the paper's "
                        "tyre; eq4/martin)")
    r.add_argument("--grade", type=in_range(R["grade"]), default=0.0, metavar="G",
                   help=f"road grade as rise/run, e.g. 0.02 for 2 %% ({rng('grade')}; "
                        "eq4/martin)")
    r.add_argument("--wind", type=in_range(R["wind_mps"]), default=0.0, metavar="MPS",
                   help=f"headwind, m/s; negative is a tailwind ({rng('wind_mps')}; "
                        "eq4/martin)")
    r.add_argument("--json", action="store_true", help="print one JSON object")
    r.set_defaults(func=run_road)
    g = ps.add_parser("ergometer", help="this rig's settings for a road situation: flywheel stage, chain, "
                           "brake potentiometer setpoint",
                      description="This rig's flywheel stage, chain and brake potentiometer "
                                  "setpoint (through the calibration's inverse) that emulate "
                                  "a road situation.  An expired pot calibration is refused, "
                                  "as the daemon refuses it.")
    g.add_argument("--config", metavar="F", help="rig config (its ergometer: section lists "
                   "the stages and chains; default: the paper's rig)")
    renamed(g, "--rig", "--config (the rig config file; --rig is a rig's id)")
    g.add_argument("--calibration", metavar="F", help="calibration file for the pot setpoint "
                   "(default: the rig config's calibration.file)")
    g.add_argument("--gear", required=True, help="road gear to emulate, chainring/cog teeth, "
                                                 "e.g. 52/17")
    g.add_argument("--cadence", type=in_range(R["cadence"]), required=True, metavar="RPM",
                   help=f"road cadence to emulate, rpm ({rng('cadence')})")
    g.add_argument("--model", choices=["eq5", "eq4", "martin"], default="eq5",
                   help="road model, as for `plan road`")
    g.add_argument("--json", action="store_true", help="print one JSON object")
    g.set_defaults(func=run_ergometer)
    e = ps.add_parser("equivalent", help="the road situation a lab setup emulates",
                      description="The road gear that gives a lab setup's inertia (eq. 5), the "
                                  "resistance that gear has in still air, and the headwind "
                                  "that would make up the lab's resistance (the paper's "
                                  "discussion example: 5.2 kg·m², 90 rpm, 200 W).")
    e.add_argument("--inertia", type=in_range(R["inertia"]), required=True, metavar="KGM2",
                   help=f"the lab setup's I_Eff, kg·m² ({rng('inertia')})")
    e.add_argument("--cadence", type=in_range(R["cadence"]), required=True, metavar="RPM",
                   help=f"cadence, rpm ({rng('cadence')})")
    e.add_argument("--power", type=in_range(R["power"]), required=True, metavar="W",
                   help=f"work rate, W ({rng('power')})")
    e.add_argument("--json", action="store_true", help="print one JSON object")
    e.set_defaults(func=run_equivalent)
    t = ps.add_parser("table2", help="the paper's Table 2: I_Eff of laboratory situations",
                      description="The paper's Table 2, computed: I_Eff of laboratory pedalling "
                                  "situations at 42/28 and 52/13.")
    t.add_argument("--json", action="store_true", help="print one JSON object")
    t.set_defaults(func=run_table2)
    m = ps.add_parser("martin-example", help="the Martin et al. worked example, term by term",
                      description="The Martin et al. (1998) road-load model's worked example, "
                                  "term by term, with units.")
    m.add_argument("--json", action="store_true", help="print one JSON object")
    m.set_defaults(func=run_martin)


def _table(title: str, rows: list[tuple[str, str]]) -> None:
    from rich.table import Table

    t = Table(title=title, show_header=False)
    for k, v in rows:
        t.add_row(k, v)
    console().print(t)


def run_road(a: argparse.Namespace) -> int:
    from emulator_control.planner import check_rider_can, plan_road

    p = check_rider_can(plan_road(a.gear, a.cadence, model=a.model, rider_mass=a.rider_mass,
                                  bike_mass=a.bike_mass, wheel_radius=a.wheel_radius,
                                  grade=a.grade, wind_mps=a.wind))
    if a.json:
        emit_json(p.to_dict())
        return OK
    rows = [("I_Eff", f"{p.I_Eff:.2f} kg·m²"), ("T_Eff", f"{p.T_Eff:.2f} N·m"),
            ("work rate", f"{p.work_rate_W:.1f} W"), ("speed", f"{p.speed_mps:.2f} m/s"),
            ("road K_Eff", f"{p.K_Eff_road:.0f} N·m/rad"),
            ("transition ω_z", f"{p.transition_rpm:.1f} rpm"), ("rigid model", p.note)]
    for k, v in (p.terms_W or {}).items():
        if k != "total":
            rows.append((f"  {k}", f"{v:.2f} {martin_unit(k)}"))
    _table(f"road riding, {p.gear} at {p.cadence_rpm:g} rpm ({p.model})", rows)
    return OK


def run_equivalent(a: argparse.Namespace) -> int:
    from emulator_control.planner import plan_equivalent

    o = plan_equivalent(a.inertia, a.cadence, a.power)
    if a.json:
        emit_json(o)
        return OK
    _table(f"{a.inertia} kg·m² at {a.cadence:g} rpm and {a.power:g} W", [
        ("road gear", f"{o['gear']} (g_r = {o['gear_ratio']:.3f})"),
        ("lab T_Eff", f"{o['T_Eff_lab']:.2f} N·m"),
        ("road T_Eff in still air", f"{o['T_Eff_road']:.2f} N·m"),
        ("headwind needed", f"{o['headwind_mps']:.1f} m/s"),
        ("road speed", f"{o['speed_mps']:.2f} m/s")])
    return OK


def run_table2(a: argparse.Namespace) -> int:
    from pipeline.equivalence import table2

    rows = table2()
    if a.json:
        emit_json({"table2": rows})
        return OK
    _table("Table 2: I_Eff (kg·m²), min at 42/28, max at 52/13",
           [(str(r["situation"]), f"{r['I_Eff_min']:.1f} – {r['I_Eff_max']:.1f}") for r in rows])
    return OK


def run_martin(a: argparse.Namespace) -> int:
    from emulator_control.planner import martin_example

    t = martin_example()
    if a.json:
        emit_json(t)
        return OK
    _table("Martin et al. (1998) worked example",
           [(k, f"{v:.3f} {martin_unit(k)}") for k, v in t.items()])
    return OK


def martin_unit(term: str) -> str:
    """The unit of a Martin et al. worked-example term (powers, and the air speed)."""
    return "m/s" if term == "air_speed" else "W"


def run_ergometer(args: argparse.Namespace) -> int:
    from calibration.files import load_calibration
    from contract.config import load_config
    from emulator_control.planner import plan_ergometer
    from rig.config import RigConfig

    cfg = load_config(RigConfig, args.config, env_prefix="ERGORIG_")
    cal_path = args.calibration or cfg.calibration.file
    curve = None
    if cal_path:
        # As the daemon would: an expired pot curve gives no setpoint.
        cal = load_calibration(cal_path, rig_id=cfg.rig_id,
                               max_age_days=cfg.calibration.max_age_days, sections=("pot",))
        pot = cal.model.pot
        assert pot is not None
        curve = (pot.form, list(pot.coefficients), tuple(pot.valid_range_V))
    out = plan_ergometer(cfg.ergometer, args.gear, args.cadence, model=args.model,
                         pot_curve=curve)  # type: ignore[arg-type]
    if args.json:
        emit_json(out)
        return OK
    from rich.table import Table

    t = Table(title=f"rig {cfg.rig_id}: emulate {args.gear} at {args.cadence:g} rpm "
                    f"({args.model})", show_header=False)
    t.add_row("flywheel stage", f"{out['stage']} → I_Eff {out['I_Eff_achieved']:.1f} kg·m² "
              f"(desired {out['I_Eff_desired']:.1f}, {out['I_Eff_error_pct']:+.1f} %)")
    t.add_row("chain", f"{out['chain']} → K_Eff {out['K_Eff_achieved']:.0f} N·m/rad "
              f"(road {out['K_Eff_target']:.0f})")
    t.add_row("T_Eff", f"{out['T_Eff']:.2f} N·m ({out['work_rate_W']:.0f} W)")
    pv = out["pot_setpoint_V"]
    t.add_row("pot setpoint", f"{pv:.3f} V ({out['pot_note']})" if pv is not None
              else out["pot_note"])
    t.add_row("ω_z", f"{out['transition_rpm']:.1f} rpm")
    console().print(t)
    return OK
