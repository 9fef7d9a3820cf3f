"""A study's protocol: conditions, subjects, order and the quality check.

Part of the study service (``study``): typed configuration that rejects
unknown keys, with the check each trial must pass on the spot.
"""

from __future__ import annotations

import hashlib
import random
from pathlib import Path
from typing import Any, Literal

from pydantic import Field, model_validator

from contract import paper
from contract.config import StrictModel, read_yaml, validate
from contract.errors import ConfigError
from contract.limits import CADENCE_MAX_RPM, CADENCE_MIN_RPM


class Condition(StrictModel):
    name: str = Field(pattern=r"^[A-Za-z0-9_-]{1,40}$")
    title: str = ""
    setup: str = Field("", description="what the operator changes by hand (flywheel, chain)")
    inertia_kgm2: float = Field(gt=0, le=500, description="the configuration's I_Eff")
    K_Eff: float | None = Field(paper.K_EFF_CHAIN, gt=0,
                                description="drivetrain stiffness (virtual rig)")
    T_Eff_Nm: float | None = Field(None, ge=0, le=100, description="brake setting (applied "
                                   "by road-load control on a real rig)")
    cadence_rpm: float = Field(ge=CADENCE_MIN_RPM, le=CADENCE_MAX_RPM)
    duration_s: float = Field(30.0, gt=1, le=3600)
    warmup_s: float = Field(8.0, ge=0, le=600)


class Subjects(StrictModel):
    ids: list[str] | None = None
    scheme: str | None = Field(None, description="e.g. 'S{n:02d}'")
    count: int | None = Field(None, ge=1, le=1000)

    @model_validator(mode="after")
    def _one(self) -> Subjects:
        if (self.ids is None) == (self.scheme is None):
            raise ValueError("give either ids or scheme (with count)")
        if self.scheme is not None and self.count is None:
            raise ValueError("scheme needs count")
        return self

    def all(self) -> list[str]:
        if self.ids is not None:
            return list(self.ids)
        assert self.scheme is not None and self.count is not None
        return [self.scheme.format(n=i + 1) for i in range(self.count)]


class Order(StrictModel):
    mode: Literal["fixed", "randomised"] = "fixed"
    seed: int = 0


class Quality(StrictModel):
    max_lost_samples: int = Field(0, ge=0)
    cadence_tolerance_rpm: float = Field(3.0, gt=0, le=30)
    min_mean_torque_Nm: float = Field(0.5, ge=-10, le=100, description="below this the rider "
                                      "was freewheeling, not riding")


class Protocol(StrictModel):
    study: str = Field(pattern=r"^[A-Za-z0-9_-]{1,40}$")
    description: str = ""
    subjects: Subjects
    order: Order = Order()
    quality: Quality = Quality()
    conditions: list[Condition] = Field(min_length=1)

    @model_validator(mode="after")
    def _unique(self) -> Protocol:
        names = [c.name for c in self.conditions]
        if len(set(names)) != len(names):
            raise ValueError(f"conditions: names must be unique, got {names}")
        return self


def load_protocol(path: str | Path) -> tuple[Protocol, str]:
    """The validated protocol and the SHA-256 of its exact bytes."""
    p = Path(path)
    try:
        raw = p.read_bytes()
    except OSError as e:
        raise ConfigError(f"{p}: cannot read the protocol: {e.strerror}") from None
    return validate(Protocol, read_yaml(p), str(p)), "sha256:" + hashlib.sha256(raw).hexdigest()


def order_for(proto: Protocol, subject: str) -> list[Condition]:
    cs = list(proto.conditions)
    if proto.order.mode == "randomised":
        rnd = random.Random(f"{proto.order.seed}:{subject}")
        rnd.shuffle(cs)
    return cs


def trial_stem(study: str, subject: str, condition: str, trial: int) -> str:
    return f"{study}_{subject}_{condition}_t{trial:02d}"


def quality(proto: Protocol, c: Condition, summary: dict[str, Any]) -> list[str]:
    """Why a trial fails its quality check (empty: it passes)."""
    q = proto.quality
    why = []
    lost = int(summary["drops"])
    if lost > q.max_lost_samples:
        why.append(f"{lost} samples lost (allowed {q.max_lost_samples})")
    cad = summary.get("mean_cadence_rpm")
    if cad is None or abs(cad - c.cadence_rpm) > q.cadence_tolerance_rpm:
        why.append(f"cadence {cad if cad is None else round(cad, 1)} rpm, target "
                   f"{c.cadence_rpm:g} ± {q.cadence_tolerance_rpm:g}")
    tq = summary.get("mean_torque_Nm")
    if tq is None or tq < q.min_mean_torque_Nm:
        why.append(f"mean torque {tq} N·m below {q.min_mean_torque_Nm:g}: freewheeling")
    return why
