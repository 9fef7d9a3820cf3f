"""Calibration files: versioned YAML, validated, hashed, with an age limit.

A file holds one rig's calibrations (any of ``pot``, ``stiffness``, ``tare``,
``tdc``), each section with who made it and when (its own ``date`` and
``operator``), so that a fresh tare never makes an old pot curve look new.
The top-level ``date`` is when the file last changed; a section without a
date of its own (files written before sections were dated) is as old as the
file says, and :meth:`LoadedCalibration.undated` names it.  Ages are checked
per section, where the section is used.  The content hash (SHA-256 of the
exact bytes) is recorded in every recording that used the file.
"""

from __future__ import annotations

import datetime as dt
import hashlib
from pathlib import Path
from typing import Annotated

import numpy as np
import yaml
from pydantic import Field, field_validator, model_validator

from contract.config import StrictModel, validate
from contract.errors import CalibrationError, ConfigError
from pipeline import potcurve

SCHEMA_VERSION = 1


# Every number in the file is finite (StrictModel) and within these bounds, checked at
# load: a coefficient beyond them would turn any potentiometer reading into nonsense,
# and an offset beyond the dynamometers' full scale (1,638 N) is no tare.
MAX_POT_COEFFICIENT = 1e4        # N·m per V^k (and per (rad/s)^k)
MAX_TARE_OFFSET_N = 1638.35


class FitQuality(StrictModel):
    r2: float | None = Field(None, ge=-1, le=1)
    stderr: float | None = Field(None, ge=0, le=1e4)
    validation_error_pct_fs: float | None = Field(None, ge=0, le=1e4)
    n_points: int | None = Field(None, ge=0, le=100_000)


SECTIONS = ("pot", "stiffness", "tare", "tdc")


class Section(StrictModel):
    """What every section carries: when it was measured, and by whom."""

    date: dt.datetime | None = None
    operator: str | None = None


class PotCalibration(Section):
    form: str
    coefficients: list[Annotated[float, Field(ge=-MAX_POT_COEFFICIENT, le=MAX_POT_COEFFICIENT)]]
    valid_range_V: tuple[float, float] = (0.0, 5.0)
    full_scale_Nm: float | None = Field(None, gt=0, le=1000)
    quality: FitQuality = FitQuality()

    @model_validator(mode="after")
    def _shape(self) -> PotCalibration:
        n = potcurve.FORMS.get(self.form)
        if n is None:
            raise ValueError(f"form {self.form!r}: expected one of {sorted(potcurve.FORMS)}")
        if len(self.coefficients) != n:
            raise ValueError(f"form {self.form!r} takes {n} coefficients, got "
                             f"{len(self.coefficients)}")
        lo, hi = self.valid_range_V
        if not 0 <= lo < hi <= 6.5:
            raise ValueError(f"valid_range_V {self.valid_range_V}: expected 0 <= lo < hi <= 6.5 V")
        return self


class StiffnessCalibration(Section):
    K_Eff: float = Field(gt=0, le=1e7)
    r2: float | None = Field(None, ge=-1, le=1)
    hysteresis_Nm: float | None = Field(None, ge=0)


_Offset = Annotated[float, Field(ge=-MAX_TARE_OFFSET_N, le=MAX_TARE_OFFSET_N)]


class TareCalibration(Section):
    offsets_N: tuple[_Offset, _Offset, _Offset, _Offset]  # right normal, right tangential, left n, left t


class TdcCalibration(Section):
    offset_deg: float = Field(ge=-180, le=180)


class CalibrationFile(StrictModel):
    schema_version: int = SCHEMA_VERSION
    rig_id: str = Field(pattern=r"^[A-Za-z0-9_-]{1,32}$")
    date: dt.datetime
    operator: str
    sensor_ids: dict[str, str] = Field(default_factory=dict)
    pot: PotCalibration | None = None
    stiffness: StiffnessCalibration | None = None
    tare: TareCalibration | None = None
    tdc: TdcCalibration | None = None
    notes: str = ""

    @field_validator("schema_version")
    @classmethod
    def _version(cls, v: int) -> int:
        if v != SCHEMA_VERSION:
            raise ValueError(f"schema_version {v}: this ergorig reads version {SCHEMA_VERSION}")
        return v


class LoadedCalibration:
    """A validated calibration file, with its hash; implements the daemon's
    ``TEffCalibration`` protocol."""

    def __init__(self, model: CalibrationFile, source_name: str, source_text: str,
                 source_path: str | None = None):
        self.model = model
        self.source_name = source_name
        self.source_path = source_path or source_name
        self.source_text = source_text
        self.content_hash = "sha256:" + hashlib.sha256(source_text.encode()).hexdigest()

    def t_eff(self, pot_v: np.ndarray, omega: np.ndarray) -> np.ndarray:
        pot = self.model.pot
        if pot is None:
            return np.full(len(pot_v), np.nan)
        out = potcurve.evaluate(pot.form, pot.coefficients, pot_v, omega)
        lo, hi = pot.valid_range_V
        # Outside the calibrated range the curve is not known: report nothing.
        return np.where((pot_v >= lo - 0.05) & (pot_v <= hi + 0.05), out, np.nan)

    def tare_offsets(self) -> tuple[float, float, float, float] | None:
        return self.model.tare.offsets_N if self.model.tare is not None else None

    def tdc_offset_deg(self) -> float | None:
        return self.model.tdc.offset_deg if self.model.tdc is not None else None

    def section_date(self, section: str | None = None) -> dt.datetime:
        """When ``section`` was measured (the file's date for an undated one, or for None)."""
        own = getattr(self.model, section).date if section and getattr(self.model, section) \
            else None
        d = own or self.model.date
        return d if d.tzinfo else d.replace(tzinfo=dt.UTC)

    def age_days(self, section: str | None = None, now: dt.datetime | None = None) -> float:
        now = now or dt.datetime.now(dt.UTC)
        return (now - self.section_date(section)).total_seconds() / 86400.0

    def present(self) -> list[str]:
        return [n for n in SECTIONS if getattr(self.model, n) is not None]

    def undated(self) -> list[str]:
        """Sections without a date of their own (their age is the file's)."""
        return [n for n in self.present() if getattr(self.model, n).date is None]

    def check_age(self, max_age_days: float, sections: tuple[str, ...] = SECTIONS,
                  uncalibrated_option: bool = False) -> None:
        """Refuse an expired (or future-dated) section among those in use."""
        alt = ", or start with --uncalibrated" if uncalibrated_option else ""
        for name in sections:
            if getattr(self.model, name) is None:
                continue
            age = self.age_days(name)
            where = f"{name}.date" if getattr(self.model, name).date else "date"
            if age > max_age_days:
                raise CalibrationError(
                    f"{self.source_path} [{where}]: the {name} calibration is {age:.0f} days "
                    f"old, older than the limit of {max_age_days:g} days (recalibrate it: "
                    f"`ergorig calibrate {name}`{alt})")
            if age < -1:
                raise CalibrationError(f"{self.source_path} [{where}]: the {name} calibration's "
                                       f"date {self.section_date(name)} is in the future")


def load_calibration(path: str | Path, rig_id: str | None = None,
                     max_age_days: float | None = None, require_pot: bool = True,
                     sections: tuple[str, ...] = SECTIONS, uncalibrated_option: bool = False
                     ) -> LoadedCalibration:
    """Load and check a calibration file; every problem is a CalibrationError.

    With ``max_age_days``, each of ``sections`` present in the file (those the
    caller uses) must be younger than that.  ``uncalibrated_option``: the
    caller has ``--uncalibrated``, and the messages offer it."""
    alt = ", or start with --uncalibrated" if uncalibrated_option else ""
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise CalibrationError(f"{p}: calibration file not found (run `ergorig calibrate pot`"
                               f"{alt})") from None
    except (OSError, UnicodeDecodeError) as e:
        raise CalibrationError(f"{p}: cannot read: {e}") from None
    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError as e:
        raise CalibrationError(f"{p}: corrupt calibration file (not YAML): {e}") from None
    except RecursionError:
        raise CalibrationError(f"{p}: corrupt calibration file (nested thousands of levels "
                               "deep)") from None
    if not isinstance(data, dict):
        raise CalibrationError(f"{p}: corrupt calibration file: expected a mapping")
    try:
        model = validate(CalibrationFile, data, str(p))
    except ConfigError as e:
        raise CalibrationError(str(e)) from None
    cal = LoadedCalibration(model, p.name, text, str(p))
    if rig_id is not None and model.rig_id != rig_id:
        raise CalibrationError(f"{p} [rig_id]: calibration is for rig {model.rig_id!r}, "
                               f"this rig is {rig_id!r}")
    if require_pot and model.pot is None:
        raise CalibrationError(f"{p} [pot]: no potentiometer calibration in this file")
    if max_age_days is not None:
        cal.check_age(max_age_days, sections, uncalibrated_option)
    return cal
