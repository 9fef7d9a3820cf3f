"""A batch on Dask: every recording one task, the results kept as they arrive.

:func:`run_batch` finds the recordings (files, or folders searched for
``.mcap`` and ``.csv``), hashes them, skips those whose same work is done
already or was refused (:mod:`batch.table`), and sends the rest to a Dask cluster: a
``LocalCluster`` of worker processes on this machine (the default), or the
scheduler at an address (``tcp://host:8786``).  No scheduler of our own: Dask
places the tasks, and when a worker is lost it gives that worker's tasks to
another (a task whose workers keep dying is given up after Dask's
``distributed.scheduler.allowed-failures``, and its row says so).

Only a few tasks more than there are workers are in flight at a time: a
recording shipped as bytes is read when its task is sent, not all at once,
and a Ctrl-C leaves little queued behind the running ones.  Each row is
journalled the moment it arrives; the table is rewritten at the end, even
when the batch is stopped.
"""

from __future__ import annotations

import hashlib
import logging
import os
import signal
import threading
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

from batch.table import Results, options_text, work_key
from batch.tasks import KINDS, Job, run_job
from contract.errors import ConfigError, InputDataError, LinkError

SUFFIXES = (".mcap", ".csv")
TRANSFERS = ("auto", "path", "bytes")


@dataclass
class Progress:
    """What the batch has done so far, as its progress callback sees it."""

    total: int = 0
    skipped: int = 0
    done: int = 0
    failed: int = 0
    refused: int = 0
    started: float = field(default_factory=time.monotonic)
    last: dict[str, Any] | None = None

    @property
    def finished(self) -> int:
        return self.done + self.failed + self.refused

    @property
    def remaining(self) -> int:
        return self.total - self.skipped - self.finished


def find_recordings(paths: list[str]) -> list[Path]:
    """The recordings ``paths`` name: files as given, folders searched (hidden
    files and folders left out).  Each once, in a stable order."""
    found: dict[Path, None] = {}
    for s in paths:
        p = Path(s)
        if p.is_dir():
            for f in sorted(p.rglob("*")):
                rel = f.relative_to(p).parts
                if (f.is_file() and f.suffix.lower() in SUFFIXES
                        and not any(x.startswith(".") for x in rel)):
                    found[f.resolve()] = None
        elif p.is_file():
            if p.suffix.lower() not in SUFFIXES:
                raise InputDataError(f"{p}: expected a .mcap recording, an interchange .csv, "
                                     "or a folder of them")
            found[p.resolve()] = None
        else:
            raise InputDataError(f"{p}: no such file or folder")
    if not found:
        raise InputDataError(f"no .mcap or .csv recordings in {' '.join(paths)}")
    return list(found)


def sidecar_of(path: Path) -> Path | None:
    sc = path.with_suffix(".yaml")
    return sc if path.suffix.lower() == ".csv" and sc.exists() else None


def content_hash(path: Path) -> str:
    """SHA-256 of the recording, and of an interchange CSV's sidecar (which
    changes what is analysed)."""
    h = hashlib.sha256()
    for p in (path, sidecar_of(path)):
        if p is None:
            continue
        with open(p, "rb") as fh:
            while chunk := fh.read(1 << 20):
                h.update(chunk)
        h.update(b"\0")
    return h.hexdigest()


def _reachable(address: str) -> None:
    """Refuse a scheduler that nothing listens at before a Client is made: a
    Client that fails to connect leaves its IO-loop thread running."""
    import socket

    from distributed.comm.addressing import parse_address, parse_host_port

    try:
        scheme, loc = parse_address(address)
        host, port = parse_host_port(loc, 8786)
    except ValueError as e:
        raise ConfigError(f"--scheduler {address!r}: not a scheduler's address ({e})") from None
    if scheme not in ("tcp", "tls"):
        return
    try:
        socket.create_connection((host, int(port)), timeout=10).close()
    except OSError as e:
        raise LinkError(f"--scheduler {address}: could not reach a Dask scheduler there "
                        f"({e.strerror or e})") from None


@contextmanager
def dask_client(scheduler: str | None, workers: int | None, dashboard: bool = False
                ) -> Iterator[Any]:
    """A ``distributed.Client``: on a ``LocalCluster`` of ``workers`` processes
    (one thread each; default one per core) on 127.0.0.1, or on the scheduler at
    ``scheduler``.  Stopped and its processes reaped on exit."""
    import dask
    from distributed import Client, LocalCluster

    # Dask's own INFO lines (scheduler, nannies, connections) only with -v.
    root = logging.getLogger().getEffectiveLevel()
    quiet = logging.ERROR if root >= logging.WARNING else root
    logging.getLogger("distributed").setLevel(quiet)
    if scheduler and scheduler != "local":
        _reachable(scheduler)
        try:
            client = Client(scheduler, timeout="10s")
        except (OSError, TimeoutError, ValueError) as e:
            raise LinkError(f"--scheduler {scheduler}: could not reach a Dask scheduler "
                            f"there ({type(e).__name__}: {e})") from None
        with client:
            yield client
        return
    # Dask's nannies start workers with MALLOC_TRIM_THRESHOLD_ set, which also fixes
    # glibc's mmap threshold at 128 KiB: every mid-sized numpy array is then mapped
    # and unmapped afresh, and a discovery runs slower (docs/batch.md has the figures).
    # Unset for our workers (None unsets, in Dask's config); BLAS stays at one thread.
    with dask.config.set({"distributed.nanny.pre-spawn-environ.MALLOC_TRIM_THRESHOLD_": None}), \
            LocalCluster(n_workers=workers or os.cpu_count() or 1, threads_per_worker=1,
                      processes=True, host="127.0.0.1", scheduler_port=0,
                      # A port of its own always: its HTTP server runs even without
                      # the dashboard, and 8787 may be another cluster's.
                      dashboard_address="127.0.0.1:0",
                      scheduler_kwargs={"dashboard": dashboard},
                      silence_logs=quiet) as cluster, Client(cluster) as client:
        yield client


def run_batch(paths: list[str], kind: str, out: Path, *, options: dict[str, Any] | None = None,
              scheduler: str | None = None, workers: int | None = None,
              transfer: str = "auto", force: bool = False, dashboard: bool = False,
              progress: Callable[[Progress], None] | None = None,
              told: Callable[[str], None] | None = None) -> dict[str, Any]:
    """Run ``kind`` on every recording under ``paths`` that is not done already
    (all of them with ``force``); the rows in ``out`` (:class:`batch.table.Results`).
    ``transfer``: ``path`` (the workers read the client's files), ``bytes`` (the
    recordings are sent to them), ``auto`` (path on a local cluster, bytes on a
    remote scheduler, which works whether or not the file system is shared).
    ``told`` hears one-off facts (the dashboard's address)."""
    from distributed import as_completed

    if kind not in KINDS:
        raise ConfigError(f"batch: kind {kind!r}, expected one of {', '.join(KINDS)}")
    if transfer not in TRANSFERS:
        raise ConfigError(f"--transfer {transfer!r}: expected one of {', '.join(TRANSFERS)}")
    options = dict(options or {})
    remote = bool(scheduler) and scheduler != "local"
    ship = transfer == "bytes" or (transfer == "auto" and remote)
    results = Results(out)
    files = find_recordings(paths)
    say = told or (lambda s: None)
    st = Progress(total=len(files))
    jobs: list[Job] = []
    keys: list[str] = []
    of_file: dict[str, str] = {}
    seen: set[str] = set()
    for f in files:
        digest = content_hash(f)
        key = work_key(digest, kind, options)
        of_file[str(f)] = key
        if key in seen:                 # the same bytes twice: one task, one row
            st.total -= 1
            continue
        seen.add(key)
        keys.append(key)
        if results.settled(key) and not force:
            st.skipped += 1
            continue
        sc = sidecar_of(f)
        jobs.append(Job(str(f), digest, kind, options, sidecar=str(sc) if sc else None))
    if progress:
        progress(st)
    t0 = time.perf_counter()
    interrupted = False
    stop = threading.Event()
    restore = _ctrl_c_sets(stop)
    try:
        if jobs:
            with dask_client(scheduler, workers, dashboard) as client:
                if dashboard:
                    say(f"Dask dashboard: {client.dashboard_link}")
                n_workers = max(1, len(client.scheduler_info(n_workers=-1).get("workers", {})))
                in_flight = 2 * n_workers + 1
                pending = iter(jobs)
                by_future: dict[Any, Job] = {}

                def send(job: Job) -> Any:
                    if ship:
                        payload = {Path(job.source).name: Path(job.source).read_bytes()}
                        if job.sidecar:
                            payload[Path(job.sidecar).name] = Path(job.sidecar).read_bytes()
                        job = Job(job.source, job.digest, job.kind, job.options, payload,
                                  job.sidecar)
                    fut = client.submit(run_job, job, pure=False,
                                        key=f"{job.kind}-{job.digest[:16]}-{time.time_ns()}")
                    by_future[fut] = job
                    return fut

                queue = as_completed([send(j) for _, j in zip(range(in_flight), pending,
                                                             strict=False)])
                while not queue.is_empty():
                    if stop.is_set():
                        raise KeyboardInterrupt
                    ready = queue.next_batch(block=False)
                    if not ready:
                        stop.wait(0.1)      # a Ctrl-C is seen here within 0.1 s
                    for fut in ready:
                        job = by_future.pop(fut)
                        row, result = _collect(fut, job)
                        kept = results.add(row, result)
                        st.done += kept["status"] == "done"
                        st.failed += kept["status"] == "failed"
                        st.refused += kept["status"] == "refused"
                        st.last = kept
                        if progress:
                            progress(st)
                        nxt = next(pending, None)
                        if nxt is not None:
                            queue.add(send(nxt))
            if stop.is_set():
                raise KeyboardInterrupt
    except KeyboardInterrupt:
        interrupted = True
        raise
    finally:
        restore()
        results.flush()
        summary = {
            "results": str(results.folder), "parquet": str(results.parquet),
            "csv": str(results.csv), "kind": kind, "options": options,
            "scheduler": scheduler or "local", "transfer": "bytes" if ship else "path",
            "recordings": st.total, "skipped": st.skipped, "done": st.done,
            "failed": st.failed, "refused": st.refused, "interrupted": interrupted,
            "elapsed_s": time.perf_counter() - t0,
            "table": results.counts(keys),
        }
    summary["rows"] = [results.rows[k] for k in keys if k in results.rows]
    # Each file named, with its row (a copy of another file shares that one's).
    summary["by_source"] = {f: results.rows[k] for f, k in of_file.items() if k in results.rows}
    return summary


def _ctrl_c_sets(stop: threading.Event) -> Callable[[], None]:
    """While a batch runs, Ctrl-C (SIGINT) sets ``stop`` rather than raising
    wherever the main thread happens to be: Python's own handler may raise it
    inside a Dask future's ``__del__``, where it is printed and dropped, and the
    batch would go on to the end.  The loop raises ``KeyboardInterrupt`` itself
    at the next turn; a second Ctrl-C raises at once.  Returns the undo; off the
    main thread (no signals there) nothing changes."""
    if threading.current_thread() is not threading.main_thread():
        return lambda: None
    before = signal.getsignal(signal.SIGINT)

    def on_sigint(signum: int, frame: Any) -> None:
        if stop.is_set():
            raise KeyboardInterrupt
        stop.set()

    def undo() -> None:
        signal.signal(signal.SIGINT, signal.default_int_handler if before is None else before)

    signal.signal(signal.SIGINT, on_sigint)
    return undo


def _collect(fut: Any, job: Job) -> tuple[dict[str, Any], dict[str, Any] | None]:
    """The row of a finished future; a task Dask gave up on (its workers kept
    dying, or it could not be sent) is a failed row, never a lost one."""
    base = {"source": job.source, "content_hash": job.digest, "kind": job.kind,
            "options": options_text(job.options),
            "finished_at": datetime.now(UTC).isoformat(timespec="seconds")}
    try:
        out = fut.result()
    except Exception as e:
        from distributed.scheduler import KilledWorker

        why = (f"the worker running it was lost, and so were those it was given to after "
               f"({e})" if isinstance(e, KilledWorker) else f"{type(e).__name__}: {e}")
        return base | {"status": "failed", "error": why, "elapsed_s": None}, None
    return base | out["row"], out["result"]

