"""Reading recordings for analysis: our MCAP, or the interchange CSV + sidecar.

The interchange format is what other labs can produce:

* ``REC.csv`` with the header ``t_s,crank_angle_deg,crank_torque_Nm`` at a
  constant sample rate; the angle wrapped to [0, 360) with 0 at TDC, or
  unwrapped; the torque bilateral.
* ``REC.yaml`` (same stem) with ``sample_rate_hz`` and the lab's nominal
  ``model`` (see :class:`NominalDrive`).

Every malformed input raises :class:`InputDataError` naming the file and
the line or field.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import orjson
from pydantic import Field

from contract import cdr
from contract import streams as S
from contract.config import StrictModel, read_yaml, validate
from contract.drive import PAPER_ROAD, NominalDrive
from contract.errors import ConfigError, InputDataError
from contract.limits import MAX_CADENCE_RPM, MAX_CRANK_TORQUE_NM
from contract.streams import FLAG_SATURATED
from pipeline.mcap_file import mcap_problem, metadata, raw_messages

CSV_COLUMNS = ("t_s", "crank_angle_deg", "crank_torque_Nm")


class Sidecar(StrictModel):
    sample_rate_hz: float = Field(gt=0, le=100_000)
    model: NominalDrive
    source: str | None = None
    subject: str | None = None
    condition: str | None = None


@dataclass
class Recording:
    """A crank-angle and crank-torque record on a uniform sample clock.

    ``angle`` is unwrapped, in rad, 0 at TDC; ``torque`` in N·m; both NaN
    where a sample is missing.
    """

    t: np.ndarray
    angle: np.ndarray
    torque: np.ndarray
    sample_rate_hz: float
    nominal: NominalDrive
    source: str
    metadata: dict[str, Any] = field(default_factory=dict)
    excluded: dict[str, int] = field(default_factory=dict)   # impossible samples set to NaN

    @property
    def duration_s(self) -> float:
        return float(self.t[-1] - self.t[0]) if len(self.t) else 0.0

    @property
    def warnings(self) -> list[str]:
        """What was left out of the data, and why (never silently)."""
        out = []
        if self.excluded.get("torque"):
            out.append(f"{self.excluded['torque']} torque sample(s) beyond ±"
                       f"{MAX_CRANK_TORQUE_NM:.0f} N·m (what the dynamometers can report) "
                       "excluded")
        if self.excluded.get("angle"):
            out.append(f"{self.excluded['angle']} crank-angle sample(s) that jumped further "
                       f"than {MAX_CADENCE_RPM:.0f} rpm allows and back excluded")
        return out


#: How far a recording's mean crank torque may be from its nominal T_Eff before it is
#: taken for a unit error: at a steady cadence the two balance (eq. 1), and a speed
#: term, a gain error or a cadence change moves the mean by tens of per cent, not 5×.
TORQUE_SCALE_LIMIT = 5.0
#: Units a torque column is mistaken in, as the factor the numbers come out at.
_LIKELY_UNITS = {1e-3: "kN·m", 1e3: "N·mm", 0.1: "daN·m", 1 / 9.80665: "kgf·m",
                 1 / 0.17: "N of pedal force (not crank torque)"}


def check_torque_scale(rec: Recording) -> None:
    """Refuse a recording whose mean crank torque is more than 5× off its nominal T_Eff:
    a column in the wrong unit (kN·m gave K_Eff 13 N·m/rad and ω_z 1.7 rpm, exit 0).
    The message names the likely unit.  Nothing is checked against a T_Eff under 1 N·m."""
    T = float(rec.nominal.T_Eff)
    tq = rec.torque[np.isfinite(rec.torque)]
    if T < 1.0 or len(tq) == 0:
        return
    mean = float(np.mean(tq))
    ratio = mean / T
    if 1 / TORQUE_SCALE_LIMIT <= ratio <= TORQUE_SCALE_LIMIT:
        return
    unit = ""
    if ratio > 0:
        factor, name = min(_LIKELY_UNITS.items(), key=lambda kv: abs(math.log(ratio / kv[0])))
        if abs(math.log(ratio / factor)) < math.log(1.25):
            unit = f"; it looks like {name} (× {factor:g} of N·m)"
    raise InputDataError(
        f"{rec.source}: the mean crank torque is {mean:.4g} N·m, {ratio:.3g}× the nominal "
        f"T_Eff of {T:g} N·m, where a steady ride balances the two{unit}. The torque must "
        "be the bilateral crank torque in N·m (docs/interchange.md); check the column's "
        "unit, or the sidecar's T_Eff")


def angle_spikes(angle_deg: np.ndarray, fs: float) -> np.ndarray:
    """Samples whose angle moved further from both neighbours than ``MAX_CADENCE_RPM``
    allows (a glitch; a crank cannot do that): a boolean mask.  Wrapped or
    unwrapped angles alike; NaN neighbours are skipped over."""
    out = np.zeros(len(angle_deg), dtype=bool)
    ok = np.flatnonzero(np.isfinite(angle_deg))
    if len(ok) < 3:
        return out
    a = angle_deg[ok]
    step = (np.diff(a) + 180.0) % 360.0 - 180.0
    limit = MAX_CADENCE_RPM * 6.0 / fs * np.diff(ok)    # deg per sample interval × gap
    big = np.abs(step) > np.maximum(limit, 1e-9)
    spike = big[:-1] & big[1:] & (np.abs(step[:-1] + step[1:]) <= np.maximum(
        limit[:-1] + limit[1:], 1e-9))
    out[ok[1:-1][spike]] = True
    return out


def _exclude_impossible(rec: Recording) -> Recording:
    """Impossible samples of a recording set to NaN and counted (``rec.excluded``)."""
    tq = np.abs(rec.torque) > MAX_CRANK_TORQUE_NM
    ang = angle_spikes(np.degrees(rec.angle), rec.sample_rate_hz)
    if tq.any():
        rec.torque = np.where(tq, np.nan, rec.torque)
        rec.excluded["torque"] = int(tq.sum())
    if ang.any():
        rec.angle = np.where(ang, np.nan, rec.angle)
        rec.excluded["angle"] = int(ang.sum())
    return rec


def unwrap_deg(angle_deg: np.ndarray) -> np.ndarray:
    """Unwrap a [0, 360) angle (or pass through an unwrapped one) to rad; NaN kept."""
    out = np.full(len(angle_deg), np.nan)
    ok = np.isfinite(angle_deg)
    a = np.radians(angle_deg[ok])
    if len(a) == 0:
        return out
    if np.nanmax(angle_deg) - np.nanmin(angle_deg) <= 360.0 + 1e-9 and len(a) > 1 and \
            np.any(np.diff(a) < -math.pi):
        a = np.unwrap(a)
    out[ok] = a
    return out


def read(path: str | Path, sidecar: str | Path | None = None) -> Recording:
    """Read ``path`` by its extension (``.mcap`` or ``.csv``)."""
    p = Path(path)
    if not p.exists():
        raise InputDataError(f"{p}: file not found")
    if p.suffix.lower() == ".mcap":
        return read_mcap(p)
    if p.suffix.lower() == ".csv":
        return read_csv(p, sidecar)
    raise InputDataError(f"{p}: expected a .mcap recording or an interchange .csv")


def read_sidecar(path: Path) -> Sidecar:
    try:
        return validate(Sidecar, read_yaml(path), str(path))
    except ConfigError as e:
        raise InputDataError(str(e)) from None


def read_csv(path: str | Path, sidecar: str | Path | None = None) -> Recording:
    p = Path(path)
    sc_path = Path(sidecar) if sidecar else p.with_suffix(".yaml")
    if not sc_path.exists():
        raise InputDataError(f"{sc_path}: sidecar not found (expected next to {p.name}, "
                             "or give --sidecar)")
    sc = read_sidecar(sc_path)
    try:
        with open(p, encoding="utf-8") as fh:
            header = fh.readline().strip()
            cols = [c.strip() for c in header.split(",")]
            missing = [c for c in CSV_COLUMNS if c not in cols]
            if missing:
                raise InputDataError(f"{p}:1: missing column(s) {', '.join(missing)}; the header "
                                     f"must hold {','.join(CSV_COLUMNS)}")
            order = [cols.index(c) for c in CSV_COLUMNS]
            rows = []
            for lineno, line in enumerate(fh, start=2):
                if not line.strip():
                    continue
                parts = line.split(",")
                if len(parts) != len(cols):
                    raise InputDataError(f"{p}:{lineno}: expected {len(cols)} fields, "
                                         f"found {len(parts)}")
                try:
                    vals = [float(parts[i]) for i in order]
                except ValueError:
                    raise InputDataError(f"{p}:{lineno}: not a number in "
                                         f"{line.strip()!r}") from None
                for name, v in zip(CSV_COLUMNS, vals, strict=True):
                    if not math.isfinite(v):
                        raise InputDataError(f"{p}:{lineno} [{name}]: {v} is not a finite number")
                if abs(vals[2]) > MAX_CRANK_TORQUE_NM:
                    raise InputDataError(
                        f"{p}:{lineno} [crank_torque_Nm]: {vals[2]:g} N·m is beyond what a "
                        f"crank dynamometer can measure (±{MAX_CRANK_TORQUE_NM:.0f} N·m); "
                        "fix or remove the line")
                rows.append(vals)
    except UnicodeDecodeError:
        raise InputDataError(f"{p}: not a text CSV file") from None
    if len(rows) < 10:
        raise InputDataError(f"{p}: only {len(rows)} data rows")
    a = np.array(rows)
    t, ang, tq = a[:, 0], a[:, 1], a[:, 2]
    dt = np.diff(t)
    bad = np.flatnonzero(dt <= 0)
    if len(bad):
        raise InputDataError(f"{p}:{bad[0] + 3} [t_s]: time is not increasing "
                             f"({t[bad[0]]} then {t[bad[0] + 1]})")
    fs = sc.sample_rate_hz
    med = float(np.median(dt))
    if abs(med * fs - 1) > 0.01:
        raise InputDataError(f"{p} [t_s]: sample interval {med:.6g} s does not match "
                             f"{sc_path} [sample_rate_hz] = {fs:g} Hz")
    gaps = np.flatnonzero(dt > 1.5 / fs)
    if len(gaps):
        raise InputDataError(f"{p}:{gaps[0] + 3} [t_s]: gap of {dt[gaps[0]]:.6g} s "
                             f"(> 1.5 sample intervals); export gaps as separate files")
    return _exclude_impossible(Recording(
        t=t - t[0], angle=unwrap_deg(ang), torque=tq, sample_rate_hz=fs, nominal=sc.model,
        source=str(p), metadata={k: v for k, v in sc.model_dump().items() if k != "model"}))


def read_mcap(path: str | Path) -> Recording:
    """Read torque and angle from one of our MCAP recordings (finalised or not): from
    ``/crank/sample``, or from a recording made before it, from ``/crank/torque`` and
    ``/crank/angle`` (:data:`contract.streams.LEGACY_CHANNELS`)."""
    p = Path(path)
    legacy = S.LEGACY_CHANNELS
    # channel → (field, series): one series per quantity, its (seq, value) pairs.
    series: dict[str, tuple[list[int], list[float | None]]] = {"torque": ([], []),
                                                               "angle": ([], [])}
    fields_of = {S.CRANK_SAMPLE.ch: (("torque", "torque"), ("angle", "angle")),
                 legacy["torque"]: (("torque", "value"),), legacy["angle"]: (("angle", "value"),)}
    saturated: list[int] = []
    cdr_rows: list[bytes] = []
    cdr_schema: Any = None
    for schema, channel, message in raw_messages(p, fields_of):
        if channel.message_encoding == "cdr":
            cdr_rows.append(message.data)      # decoded at once, below
            cdr_schema = schema
            continue
        try:
            d = orjson.loads(message.data)
            seq = d["seq"]
            for name, key in fields_of[channel.topic]:
                s, v = series[name]
                s.append(seq)
                v.append(d[key])
        except (ValueError, KeyError, TypeError) as e:
            raise InputDataError(f"{p}: {mcap_problem(p, e)}") from None
        if d.get("flags", 0) & FLAG_SATURATED and channel.topic != legacy["angle"]:
            saturated.append(seq)     # a force at full scale: not a reading
    if cdr_rows:
        try:
            rows = cdr.parse_msgdef(cdr_schema.name, cdr_schema.data).unpack_many(cdr_rows)
        except (ValueError, KeyError) as e:
            raise InputDataError(f"{p}: {mcap_problem(p, e)}") from None
        seqs = rows["seq"].tolist()
        for name in ("torque", "angle"):
            series[name][0].extend(seqs)
            series[name][1].extend(rows[name].tolist())
        saturated.extend(rows["seq"][(rows["flags"] & FLAG_SATURATED) != 0].tolist())
    meta = metadata(p)
    ts, tv = series["torque"]
    as_, av = series["angle"]
    if not ts:
        raise InputDataError(f"{p}: no {S.CRANK_SAMPLE.ch} (or older {legacy['torque']}) "
                             "messages")
    n = max(max(ts), max(as_) if as_ else 0) + 1
    torque = np.full(n, np.nan)
    ang = np.full(n, np.nan)
    torque[np.array(ts)] = np.array([np.nan if x is None else x for x in tv])
    if as_:
        ang[np.array(as_)] = np.array([np.nan if x is None else x for x in av])
    if saturated:
        torque[np.array(saturated)] = np.nan
    fs = float(meta.get("sample_rate_hz", 1000.0))
    try:
        drive = orjson.loads(meta["nominal_model"]) if "nominal_model" in meta else {}
        nominal = NominalDrive(**drive) if drive else PAPER_ROAD
    except (ValueError, TypeError) as e:
        raise InputDataError(f"{p} [metadata.nominal_model]: {e}") from None
    return _exclude_impossible(Recording(
        t=np.arange(n) / fs, angle=unwrap_deg(ang), torque=torque, sample_rate_hz=fs,
        nominal=nominal, source=str(p), metadata=meta))


def read_t_eff(path: str | Path, n: int) -> np.ndarray | None:
    """The potentiometer's T_Eff (``/load/t_eff``) held from each reading to the next,
    one value per sample of a recording of ``n`` samples (NaN before the first); None
    when the recording has none (an older one, or a CSV)."""
    from pipeline.mcap_file import messages

    seqs: list[np.ndarray] = []
    vals: list[np.ndarray] = []
    for _topic, _t, d in messages(path, [S.LOAD_T_EFF.ch]):
        seqs.append(np.atleast_1d(np.asarray(d["seq"], dtype=np.int64)))
        vals.append(np.atleast_1d(np.asarray(d["value"], dtype=float)))
    if not seqs:
        return None
    return hold_last(np.concatenate(seqs), np.concatenate(vals), np.arange(n))


def read_model_events(path: str | Path) -> list[dict[str, Any]]:
    """What the model monitor said during the recording (``/model/events``: each
    event and diagnosis, with its description), in order; empty for a recording made
    without ``--monitor``, or a file that is not an MCAP."""
    from pipeline.mcap_file import messages

    if Path(path).suffix.lower() != ".mcap":
        return []
    return [d for _topic, _t, d in messages(path, [S.MODEL_EVENTS.ch])]


def hold_last(seq: np.ndarray, values: np.ndarray, at: np.ndarray,
              before: float = math.nan) -> np.ndarray:
    """A sparse series (readings ``values`` taken at samples ``seq``, in any order)
    held from each reading to the next, at samples ``at``; ``before`` ahead of the
    first reading."""
    order = np.argsort(seq, kind="stable")
    seq, values = np.asarray(seq)[order].astype(np.int64), np.asarray(values, float)[order]
    i = np.searchsorted(seq, at, side="right") - 1
    return np.where(i >= 0, values[np.clip(i, 0, None)], before)
