"""The results of a batch: one row per recording, kept as it arrives.

A results folder holds:

- ``results.parquet``: the table (pyarrow), which pandas, Polars and DuckDB read
  as they are; ``results.csv`` beside it, the same rows;
- ``rows.jsonl``: the journal, one line per finished recording, appended and
  flushed as each arrives.  It is what a rerun reads: a Ctrl-C, or even a
  SIGKILL, loses no finished recording;
- ``json/``: each done recording's full result (what ``ergorig analyze`` or
  ``discover --json`` prints), named by its content hash.

The table is rewritten from the journal atomically (a temporary file, then a
rename), at most once a second while the batch runs and once at its end, so a
reader never sees half a file.  A recording is known by its content hash (its
bytes, and an interchange CSV's sidecar), so a file that moved is still done;
a rerun skips it when the same work (kind and options) is done on it, or it
was refused (the same bytes would be again), and tries a failed one again.
"""

from __future__ import annotations

import json
import math
import os
import time
from collections.abc import Iterable
from pathlib import Path
from typing import Any

from contract.errors import InputDataError

# The columns, in order, with their Arrow types: fixed, so that every table of
# every batch reads with the same schema (empty where a kind has no such figure).
COLUMNS: dict[str, str] = {
    "source": "string", "content_hash": "string", "kind": "string", "options": "string",
    "status": "string", "error": "string", "elapsed_s": "float64", "finished_at": "string",
    "worker": "string", "version": "string", "json_path": "string",
    # analyze (and a study's trial)
    "cadence_rpm": "float64", "rigid_rms_deg": "float64", "compliant_rms_deg": "float64",
    "I_Eff": "float64", "T_Eff": "float64", "K_Eff": "float64", "C_Eff": "float64",
    "transition_rpm": "float64",
    # discover
    "rms_before_deg": "float64", "rms_after_deg": "float64", "noise_floor_deg": "float64",
    "residual_explained": "bool_", "effects": "string", "effect_params": "string",
    # a study's trial
    "subject": "string", "condition": "string", "trial": "int64",
    "warnings": "int64",
}
STATUSES = ("done", "failed", "refused")
WRITE_EVERY_S = 1.0


def options_text(options: dict[str, Any]) -> str:
    """The options a row was made with, as its ``options`` cell holds them."""
    return json.dumps(options, sort_keys=True)


def work_key(digest: str, kind: str, options: dict[str, Any]) -> str:
    """What a row is the result of: the recording's content, the kind, the options."""
    return f"{digest}:{kind}:{options_text(options)}"


def row_key(row: dict[str, Any]) -> str:
    return f"{row['content_hash']}:{row['kind']}:{row['options']}"


class Results:
    """A results folder: load what is there, add rows as they arrive, write the
    table.  Rows are kept by :func:`work_key`: one row per recording and work."""

    def __init__(self, folder: Path):
        self.folder = Path(folder).resolve()
        self.journal = self.folder / "rows.jsonl"
        self.parquet = self.folder / "results.parquet"
        self.csv = self.folder / "results.csv"
        self.json_dir = self.folder / "json"
        self.rows: dict[str, dict[str, Any]] = {}
        self._written = 0.0
        self._dirty = False
        self.folder.mkdir(parents=True, exist_ok=True)
        self.json_dir.mkdir(exist_ok=True)
        self._load()
        self._dirty = bool(self.rows)   # the journal may hold rows the table has not

    def _load(self) -> None:
        if not self.journal.exists():
            return
        lines = self.journal.read_text(encoding="utf-8").splitlines()
        for n, line in enumerate(lines, 1):
            if not line.strip():
                continue
            try:
                row = json.loads(line)
                self.rows[row_key(row)] = row
            except (json.JSONDecodeError, KeyError, TypeError):
                # The last line of a journal cut off by a kill: that recording is
                # simply done again.  Anywhere else it is a damaged file.
                if n < len(lines):
                    raise InputDataError(f"{self.journal}: line {n} is not a row (a "
                                         "damaged journal: move it away to start "
                                         "over)") from None

    def settled(self, key: str) -> bool:
        """Done, or refused: the same bytes would be refused again (a corrected
        sidecar changes the hash, so it is new work).  A failed row is tried again."""
        r = self.rows.get(key)
        return r is not None and r["status"] in ("done", "refused")

    def add(self, row: dict[str, Any], result: dict[str, Any] | None) -> dict[str, Any]:
        """Keep ``row`` (its full ``result`` as JSON, when done): journal first,
        flushed to disk, then the table when a second has passed."""
        row = {k: _finite(row.get(k)) for k in COLUMNS}
        if result is not None:
            p = self.json_dir / f"{row['content_hash'][:16]}-{row['kind']}.json"
            _atomic_bytes(p, _json_bytes(result))
            row["json_path"] = str(p)
        with open(self.journal, "a", encoding="utf-8") as fh:
            fh.write(json.dumps(row, allow_nan=False, default=_plain) + "\n")
            fh.flush()
            os.fsync(fh.fileno())
        self.rows[row_key(row)] = row
        self._dirty = True
        if time.monotonic() - self._written >= WRITE_EVERY_S:
            self.write()
        return row

    def write(self) -> None:
        """The table, Parquet and CSV, each replaced atomically."""
        import pyarrow as pa
        import pyarrow.csv as pacsv
        import pyarrow.parquet as pq

        rows = sorted(self.rows.values(), key=lambda r: (r["source"], r["kind"]))
        schema = pa.schema([(k, getattr(pa, t)()) for k, t in COLUMNS.items()])
        table = pa.Table.from_pylist(rows, schema=schema)
        for path, put in ((self.parquet, lambda p: pq.write_table(table, p)),
                          (self.csv, lambda p: pacsv.write_csv(table, p))):
            tmp = path.with_name(f".{path.name}.tmp")
            put(str(tmp))
            os.replace(tmp, path)
        self._written = time.monotonic()
        self._dirty = False

    def flush(self) -> None:
        if self._dirty or not self.parquet.exists():
            self.write()

    def counts(self, keys: Iterable[str] | None = None) -> dict[str, int]:
        rows = self.rows.values() if keys is None else [self.rows[k] for k in keys
                                                        if k in self.rows]
        return {s: sum(r["status"] == s for r in rows) for s in STATUSES}


def _finite(v: Any) -> Any:
    """A table value: NaN and infinities are empty cells (as the CLI's JSON has them)."""
    if hasattr(v, "item"):
        v = v.item()
    return None if isinstance(v, float) and not math.isfinite(v) else v


def _plain(o: Any) -> Any:
    if hasattr(o, "item"):
        return o.item()
    raise TypeError(f"{type(o).__name__} is not a table value")


def _json_bytes(obj: Any) -> bytes:
    import orjson

    return orjson.dumps(obj, option=orjson.OPT_SERIALIZE_NUMPY | orjson.OPT_INDENT_2
                        | orjson.OPT_NON_STR_KEYS)


def _atomic_bytes(path: Path, data: bytes) -> None:
    tmp = path.with_name(f".{path.name}.tmp")
    tmp.write_bytes(data)
    os.replace(tmp, path)


def read_result(row: dict[str, Any]) -> dict[str, Any]:
    """A done row's full result, from its JSON."""
    return json.loads(Path(row["json_path"]).read_text(encoding="utf-8"))
