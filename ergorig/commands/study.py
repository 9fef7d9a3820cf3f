"""``ergorig study analyze STUDY_DIR`` — the paper's analysis across a study's trials."""

from __future__ import annotations

import argparse
from pathlib import Path

from ergorig.cli_util import CHECKS_FAILED, OK, Heartbeat, console, emit_json, number, output_dir, stderr_log


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("study", help="study-level analysis",
                       description="Analyse a whole study directory: every trial, every "
                                   "subject, the paper's comparisons across conditions.")
    ps = p.add_subparsers(dest="study_command", metavar="WHAT", required=True)
    a = ps.add_parser("analyze", help="every trial, each subject's representative cycle, "
                                      "the average across subjects, the paper's comparisons",
                      description="Analyse every recording under STUDY_DIR in parallel, "
                                  "through the batch service (Dask: a local cluster, or "
                                  "--scheduler tcp://host:8786), average each condition "
                                  "across subjects with the spread, compare conditions at the "
                                  "same cadence, and write an "
                                  "HTML report with figures and the tables as CSV.  Exit 1 if "
                                  "one of the paper's findings is not reproduced.")
    a.add_argument("study_dir", metavar="STUDY_DIR", help="a study directory (session run's "
                   "<out>/<study>)")
    a.add_argument("--report", metavar="DIR", help="HTML report, figures and CSV tables here "
                   "(none unless given)")
    a.add_argument("--results", metavar="DIR", help="the trials' results table (Parquet and "
                   "CSV, as `ergorig batch` writes it; a rerun analyses only new trials) "
                   "(default: REPORT/results with --report, else none kept)")
    a.add_argument("--workers", type=number(int, at_least=1), metavar="N",
                   help="local Dask worker processes (default: one per core)")
    a.add_argument("--scheduler", metavar="ADDR", help="a Dask distributed scheduler")
    a.add_argument("--json", action="store_true", help="print one JSON object")
    a.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from study.analysis import analyze_study
    from study.report import write_report

    report = output_dir(args.report, "--report") if args.report else None
    results = (output_dir(args.results, "--results") if args.results
               else output_dir(report / "results", "--report") if report else None)
    with Heartbeat(stderr_log(args.json, prefix="")) as beat:
        beat.say(f"analysing the trials under {args.study_dir}", "analysing the trials")

        def progress(i: int, n: int, what: str) -> None:
            beat.say(f"[{i}/{n}] {Path(what).name}", f"analysing the trials, {i} of {n} done")

        out = analyze_study(Path(args.study_dir), workers=args.workers,
                            scheduler=args.scheduler, progress=progress, results=results)
    if report is not None:
        out["report"] = write_report(out, report)
    if args.json:
        slim = {k: v for k, v in out.items() if k != "conditions"}
        slim["conditions"] = {c: {k: v for k, v in d.items()
                                  if not k.startswith("residual_") or k == "residual_rms_deg"}
                              for c, d in out["conditions"].items()}
        emit_json(slim)
    else:
        c = console()
        for name, v in out["conditions"].items():
            c.print(f"{name}: {v['n']} subjects, {v['cadence_rpm']:.1f} rpm, noncompliant "
                    f"{v['rigid_rms_deg'][0]:.3f}°, compliant {v['compliant_rms_deg'][0]:.3f}°")
        for f in out["findings"]:
            c.print(("[green]PASS[/] " if f["passed"] else "[red]FAIL[/] ") + f"{f['finding']}: "
                    f"{f['detail']}")
        for f in out["failed"]:
            c.print(f"not used: {f['file']}: {f['reason']}")
        if "report" in out:
            c.print(f"report: {out['report']['html']}", soft_wrap=True, highlight=False)
        if "results" in out:
            c.print(f"trials' table: {out['results']}", soft_wrap=True, highlight=False)
    return OK if all(f["passed"] for f in out["findings"]) else CHECKS_FAILED
