"""``ergorig bench`` — the daemon's cost against the obvious way, on this machine."""

from __future__ import annotations

import argparse

from ergorig.cli_util import CHECKS_FAILED, OK, console, emit_json, number, stderr_log

PHASES = ("ours", "ours_monitor", "ours_record_only", "naive", "floor", "can_logger", "replay",
          "sim", "science")


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "bench", help="measure CPU, latency, throughput against the naive daemon",
        description="Run the live 1 kHz virtual rig through our daemon, through the naive "
                    "per-frame daemon, through the floor (receive each frame, put each "
                    "sample, nothing else) and through python-can's logger on the same "
                    "seeded traffic; replay a candump log; time the simulator, analyze and discover.  "
                    "Prints a table (or --json with the documented keys).  Exit 0 if every "
                    "target is met, 1 if one is missed, 2 on bad arguments.  See "
                    "docs/performance.md.")
    p.add_argument("--seconds", type=number(float, above=0), default=10.0, metavar="S",
                   help="measured seconds per live phase, over all rounds (10)")
    p.add_argument("--warmup", type=number(float, at_least=0), default=2.0, metavar="S",
                   help="per live phase and round (2)")
    p.add_argument("--rounds", type=number(int, at_least=1), default=3, metavar="N",
                   help="interleave the live phases in N rounds of S/N seconds each and "
                        "report the median round (3)")
    p.add_argument("--seed", type=number(int, at_least=0), default=1, help="the virtual rig's seed (1)")
    p.add_argument("--only", action="append", choices=PHASES, metavar="PHASE",
                   help=f"run only these phases (repeatable): {', '.join(PHASES)}")
    p.add_argument("--json", action="store_true",
                   help="print every figure as JSON (progress stays on stderr)")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from harness import bench

    log = stderr_log(args.json)
    res = bench.run(args.seconds, args.warmup, args.seed, log,
                    tuple(args.only) if args.only else None, rounds=args.rounds)
    if args.json:
        emit_json(res)
    else:
        show(res)
    missed = [k for k, v in res["targets"].items() if v["met"] is False]
    return CHECKS_FAILED if missed else OK


ROWS = (
    ("live_cpu_fraction", "{:.3f}", "daemon CPU (cores) during live 1 kHz session"),
    ("recv_us_per_frame", "{:.1f}", "virtual-bus recv cost, µs per frame"),
    ("replay_realtime_factor", "{:.0f}×", "candump replay: decode → derive → record"),
    ("latency_p50_ms", "{:.2f}", "frame arrival → Zenoh subscriber, p50 (ms)"),
    ("latency_p99_ms", "{:.2f}", "frame arrival → Zenoh subscriber, p99 (ms)"),
    ("lost_samples", "{}", "samples lost in the live session"),
    ("sim_realtime_factor", "{:.0f}×", "simulator as fast as possible"),
    ("analyze_s", "{:.1f}", "analyze a 60 s recording (s)"),
    ("discover_s", "{:.1f}", "discover on a 60 s recording (s)"),
    ("monitor_daemon_cpu_fraction", "{:.3f}", "daemon CPU with --monitor (its process)"),
    ("monitor_over_ours_daemon_cpu", "{:.2f}×", "daemon CPU with --monitor ÷ without"),
    ("monitor_latency_p99_ms", "{:.2f}", "p99 latency with --monitor (ms)"),
    ("monitor_worker_cpu_fraction", "{:.3f}", "the monitor's worker process (cores)"),
    ("naive_cpu_fraction", "{:.3f}", "naive per-frame daemon CPU (cores)"),
    ("naive_over_ours_cpu", "{:.1f}×", "naive ÷ ours"),
    ("floor_cpu_fraction", "{:.3f}", "floor: recv per frame + one put per sample, nothing else"),
    ("naive_over_floor_cpu", "{:.1f}×", "naive ÷ floor: the most naive ÷ ours can be here"),
    ("ours_above_floor_cpu_fraction", "{:.3f}", "ours − floor: decode, derive, record, batches"),
    ("naive_over_ours_above_floor", "{:.1f}×", "(naive − floor) ÷ (ours − floor)"),
    ("can_logger_cpu_fraction", "{:.3f}", "python-can Notifier + Logger CPU (cores)"),
    ("ours_record_only_cpu_fraction", "{:.3f}", "our daemon, recording only (cores)"),
    ("can_logger_over_ours_cpu", "{:.2f}×", "python-can logger ÷ ours (recording only)"),
    ("bus_load_1mbit", "{:.1%}", "bus load at 1 Mbit/s (nominal stuffing-free)"),
    ("bus_load_1mbit_worst_stuffing", "{:.1%}", "bus load, worst-case bit stuffing"),
)


def show(res: dict) -> None:
    from rich.table import Table

    c = console()
    t = Table(title="ergorig bench")
    t.add_column("key", overflow="fold")          # a long key wraps, never cut
    for head in ("value", "target", "", "what"):
        t.add_column(head)
    for key, fmt, what in ROWS:
        if res.get(key) is None:
            continue
        tg = res["targets"].get(key)
        mark = "" if tg is None else ("[green]met[/]" if tg["met"] else "[red]MISSED[/]")
        runs = res.get(f"{key}_runs")
        if runs:
            what = f"{what} (median of {len(runs)} runs)"
        t.add_row(key, fmt.format(res[key]), tg["target"] if tg else "", mark, what)
    c.print(t)
    if "socketcan_projection_cpu_fraction" in res:
        lo, hi = res["socketcan_projection_cpu_fraction"]
        c.print(f"projected on SocketCAN (70–110 µs per recv): {lo:.2f}–{hi:.2f} cores; "
                f"transport here: {res.get('transport')}")
    m = res["machine"]
    c.print(f"machine: {m['cpu']}, {m['cores']} cores, Python {m['python']}, "
            f"python-can {m['python_can']}")
