"""``ergorig export REC.mcap --csv OUT.csv`` — the interchange CSV + sidecar,
and raw frames as candump/ASC logs replayable through python-can."""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
import yaml

from contract import streams as S
from ergorig.cli_util import OK, emit, output_file


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("export", help="MCAP → interchange CSV + YAML sidecar, or CAN logs",
                       description="Write t_s,crank_angle_deg,crank_torque_Nm and its sidecar "
                                   "(docs/interchange.md); --candump/--asc write the raw frames "
                                   "as logs that python-can's player replays.")
    p.add_argument("recording", metavar="REC.mcap", help="an ergorig recording")
    p.add_argument("--csv", metavar="OUT.csv", help="interchange CSV; its sidecar is written "
                   "beside it as OUT.yaml")
    p.add_argument("--candump", metavar="OUT.log", help="raw frames as a candump log")
    p.add_argument("--asc", metavar="OUT.asc", help="raw frames as a Vector ASC log")
    p.add_argument("--force", action="store_true", help="replace output files that exist "
                   "(never the input)")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.set_defaults(func=run)


def write_interchange(rec: object, out: Path) -> Path:
    """CSV + sidecar of a :class:`pipeline.recording.Recording`; gaps are not exported."""
    from pipeline.recording import Recording

    assert isinstance(rec, Recording)
    ok = np.isfinite(rec.angle) & np.isfinite(rec.torque)
    if not ok.all():
        # The interchange format has no gaps: keep the longest complete stretch.
        edges = np.flatnonzero(np.diff(np.concatenate([[0], ok.astype(int), [0]])))
        runs = edges.reshape(-1, 2)
        a, b = runs[np.argmax(runs[:, 1] - runs[:, 0])]
    else:
        a, b = 0, len(ok)
    t = rec.t[a:b] - rec.t[a]
    ang = np.degrees(rec.angle[a:b]) % 360.0
    out.parent.mkdir(parents=True, exist_ok=True)
    with open(out, "w", encoding="utf-8") as fh:
        fh.write("t_s,crank_angle_deg,crank_torque_Nm\n")
        np.savetxt(fh, np.column_stack([t, ang, rec.torque[a:b]]), delimiter=",",
                   fmt=["%.6f", "%.6f", "%.5f"])
    side = {"sample_rate_hz": rec.sample_rate_hz,
            "model": rec.nominal.model_dump(exclude_none=True),
            "source": Path(rec.source).name}
    for k in ("subject", "condition"):
        if rec.metadata.get(k):
            side[k] = rec.metadata[k]
    out.with_suffix(".yaml").write_text(yaml.safe_dump(side, sort_keys=False), encoding="utf-8")
    return out


def write_can_log(mcap_path: Path, out: Path) -> int:
    """Raw frames from ``/can/frames`` into a candump ``.log`` or Vector ``.asc``."""
    import can

    from pipeline.mcap_file import messages

    n = 0
    with can.Logger(str(out)) as logger:
        # As written, the order the daemon received them in: batches whose log times
        # tie or cross at a slice's edge would be interleaved by log-time order.
        for _, _, d in messages(mcap_path, [S.CAN_FRAMES.ch], log_time_order=False):
            if isinstance(d["data"], np.ndarray):        # CDR: columns
                datas = [bytes(row[:k]) for row, k in zip(d["data"], d["dlc"].tolist(),
                                                          strict=True)]
                cols = [d[k].tolist() for k in ("timestamp", "id", "extended", "error")]
            else:                           # JSON, before 2026-12-17: data as hex
                if not isinstance(d["id"], list):     # one frame per message
                    d = {k: [v] for k, v in d.items()}
                datas = [bytes.fromhex(x) for x in d["data"]]
                cols = [d[k] for k in ("timestamp", "id", "extended", "error")]
            for ts, fid, ext, err, data in zip(*cols, datas, strict=True):
                logger(can.Message(timestamp=ts, arbitration_id=fid, is_extended_id=ext,
                                   is_error_frame=err, data=data, channel="can0"))
                n += 1
    return n


def run(args: argparse.Namespace) -> int:
    from contract.errors import ConfigError, InputDataError
    from pipeline.recording import read_mcap

    if not (args.csv or args.candump or args.asc):
        raise ConfigError("export: give at least one of --csv, --candump, --asc")
    src = Path(args.recording)
    if not src.is_file():
        raise InputDataError(f"{src}: no such recording")
    # Every output is checked before anything is read or written.
    outs = {"--candump": (args.candump, (".log",)), "--asc": (args.asc, (".asc",)),
            "--csv": (args.csv, (".csv",))}
    for opt, (path, suffixes) in outs.items():
        if path:
            output_file(path, opt, force=args.force, inputs=[src], suffixes=suffixes)
    if args.csv:
        output_file(Path(args.csv).with_suffix(".yaml"), "--csv (its sidecar)", force=args.force,
                    inputs=[src])
    out: dict[str, object] = {"recording": str(src)}
    if args.csv:
        rec = read_mcap(src)
        p = write_interchange(rec, Path(args.csv))
        out["csv"] = str(p)
        out["sidecar"] = str(p.with_suffix(".yaml"))
    for flag, path in (("candump", args.candump), ("asc", args.asc)):
        if path:
            out[f"{flag}_frames"] = write_can_log(src, Path(path))
            out[flag] = path
    emit(out, args.json)
    return OK
