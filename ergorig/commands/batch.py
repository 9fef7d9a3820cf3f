"""``ergorig batch analyze|discover PATHS... --out RESULTS`` — an archive on Dask."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from ergorig.cli_util import (
    CHECKS_FAILED,
    OK,
    Heartbeat,
    console,
    emit_json,
    number,
    output_dir,
    stderr_log,
)
from ergorig.commands.analyze import add_analysis_options


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "batch", help="analyse or discover over many recordings on a Dask cluster",
        description="Run `analyze` or `discover` on every recording named (MCAP files, "
                    "interchange CSVs with their sidecars, or folders of them), one Dask task "
                    "each, on a local cluster (the default) or a Dask scheduler's address.  "
                    "The results are a table, RESULTS/results.parquet and results.csv, one row "
                    "per recording, written as they arrive; a rerun skips every recording "
                    "whose same work is done, and a failing recording is a row, never the end "
                    "of the batch.  Exit 0 when every recording is done, 1 when some failed or "
                    "were refused (the table says why), 2 on bad arguments or no recordings, "
                    "3 when the scheduler cannot be reached.  See docs/batch.md.")
    ps = p.add_subparsers(dest="batch_command", metavar="WHAT", required=True)
    a = ps.add_parser("analyze", help="the paper's analysis of each recording",
                      description="`ergorig analyze` on each recording (its options below).")
    add_analysis_options(a)
    d = ps.add_parser("discover", help="discovery of each recording's missing physics",
                      description="`ergorig discover` on each recording, each in one worker "
                                  "process (the cluster is the parallelism).")
    for q in (a, d):
        q.add_argument("paths", nargs="+", metavar="PATH", help=".mcap, .csv (+ .yaml "
                       "sidecar), or a folder searched for them")
        q.add_argument("--out", required=True, metavar="RESULTS", help="the results folder "
                       "(created; a rerun into it resumes)")
        q.add_argument("--scheduler", default="local", metavar="ADDR", help="'local' (a "
                       "LocalCluster on this machine) or a Dask scheduler, tcp://HOST:8786")
        q.add_argument("--workers", type=number(int, at_least=1, at_most=256), metavar="N",
                       help="with --scheduler local: worker processes (default: one per core)")
        q.add_argument("--transfer", choices=("auto", "path", "bytes"), default="auto",
                       help="how a worker gets a recording: 'path' (it reads the file: a "
                       "shared file system), 'bytes' (sent with the task); 'auto': path on a "
                       "local cluster, bytes on a remote scheduler")
        q.add_argument("--force", action="store_true", help="redo recordings already done")
        q.add_argument("--dashboard", action="store_true", help="print the address of "
                       "Dask's dashboard (a local cluster's needs bokeh)")
        q.add_argument("--json", action="store_true", help="print a summary as one JSON "
                       "object")
        q.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from batch import run_batch
    from contract.errors import ConfigError

    out = output_dir(args.out, "--out")
    remote = args.scheduler != "local"
    if remote and not args.scheduler.startswith(("tcp://", "tls://", "ws://", "wss://",
                                                 "inproc://")):
        raise ConfigError(f"--scheduler {args.scheduler!r}: expected 'local' or a scheduler's "
                          "address, tcp://HOST:8786")
    if remote and args.workers:
        raise ConfigError("--workers sizes a local cluster; a remote scheduler has its own "
                          "workers")
    if args.dashboard and not remote:
        import importlib.util

        if importlib.util.find_spec("bokeh") is None:
            raise ConfigError("--dashboard: a local cluster's dashboard needs bokeh "
                              "(pip install 'bokeh>=3.1')")
    options: dict[str, Any] = {}
    if args.batch_command == "analyze":
        options = {"target_cadence": args.target_cadence, "torque_budget": args.torque_budget}
    err = console(stderr=True)
    show = _Bar(err) if err.is_terminal else _Lines(quiet=args.json)
    try:
        with show:
            summary = run_batch(args.paths, args.batch_command, out, options=options,
                                scheduler=args.scheduler, workers=args.workers,
                                transfer=args.transfer, force=args.force,
                                dashboard=args.dashboard, progress=show.update,
                                told=lambda s: err.print(s, highlight=False, soft_wrap=True))
    except KeyboardInterrupt:
        err.print(f"stopped: what was finished is in {out}", highlight=False, soft_wrap=True)
        raise
    # The named recordings' rows, this run's and those done before: any not done is exit 1.
    ok = summary["table"]["failed"] == 0 and summary["table"]["refused"] == 0
    if args.json:
        emit_json({k: v for k, v in summary.items() if k not in ("rows", "by_source")})
        return OK if ok else CHECKS_FAILED
    c = console()
    for r in summary["rows"]:
        if r["status"] != "done":
            said = r["error"] if r["source"] in (r["error"] or "") else \
                f"{r['source']}: {r['error']}"
            c.print(f"{r['status']}: {said}", highlight=False, soft_wrap=True)
    c.print(f"{summary['recordings']} recordings: {summary['done']} done, {summary['failed']} "
            f"failed, {summary['refused']} refused, {summary['skipped']} done before "
            f"(skipped); {summary['elapsed_s']:.1f} s", highlight=False)
    c.print(f"table: {summary['parquet']} (and {Path(summary['csv']).name})", highlight=False,
            soft_wrap=True)
    return OK if ok else CHECKS_FAILED


class _Bar:
    """A live bar on a terminal: done, failed and remaining, and the time left."""

    def __init__(self, err: Any):
        from rich.progress import (
            BarColumn,
            MofNCompleteColumn,
            Progress,
            TextColumn,
            TimeElapsedColumn,
            TimeRemainingColumn,
        )

        self.p = Progress(TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(),
                          TextColumn("{task.fields[counts]}"), TimeElapsedColumn(),
                          TextColumn("left"), TimeRemainingColumn(), console=err,
                          transient=False)
        self.task: Any = None

    def __enter__(self) -> _Bar:
        self.p.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.p.stop()

    def update(self, st: Any) -> None:
        todo = st.total - st.skipped
        counts = (f"done {st.done} · refused {st.refused} · failed {st.failed} · "
                  f"left {st.remaining}"
                  + (f" · {st.skipped} done before" if st.skipped else ""))
        if self.task is None:
            self.task = self.p.add_task("recordings", total=todo, counts=counts)
        self.p.update(self.task, completed=st.finished, counts=counts)


class _Lines:
    """Off a terminal: one line per recording on stderr, and while tasks run a
    line every few seconds saying so (none under --json: :func:`stderr_log`)."""

    def __init__(self, quiet: bool):
        self.beat = Heartbeat(stderr_log(quiet, prefix=""))

    def __enter__(self) -> _Lines:
        self.beat.__enter__()
        return self

    def __exit__(self, *exc: object) -> None:
        self.beat.__exit__(*exc)

    def update(self, st: Any) -> None:
        todo = st.total - st.skipped
        doing = f"running, {st.finished} of {todo} finished"
        if st.last is None:
            self.beat.say(f"{st.total} recordings, {st.skipped} done before; {todo} to do",
                          doing if todo else "")
            return
        r = st.last
        self.beat.say(f"[{st.finished}/{todo}] {Path(r['source']).name}: {r['status']}"
                      + (f" ({r['elapsed_s']:.1f} s)" if r["elapsed_s"] else "")
                      + f"; {st.remaining} left", doing if st.remaining else "")
