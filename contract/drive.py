"""The nominal drive model: what a rig's config declares, what every recording
carries in its metadata, what the interchange sidecar holds, and what analysis
and discovery start from.  One schema for all of them.
"""

from __future__ import annotations

from typing import Literal

from pydantic import Field

from contract import paper
from contract.config import StrictModel


class NominalDrive(StrictModel):
    """The lab's nominal model of a rig (rigid, or compliant with ``K_Eff``).

    ``K_Eff_source`` says where a stiffness came from: ``measured`` (the
    calibration wizard's stiffness step), ``configured`` (the rig config or a
    sidecar), or None when there is none."""

    kind: Literal["rigid", "compliant"] = "rigid"
    I_Eff: float = Field(gt=0, le=1000, description="kg m^2")
    T_Eff: float = Field(ge=0, le=500, description="N m")
    I_Crk: float = Field(paper.I_CRK, gt=0, le=10, description="kg m^2, crank-side inertia")
    K_Eff: float | None = Field(None, gt=0, le=1e7, description="N m/rad")
    C_Eff: float | None = Field(None, ge=0, le=1e4, description="N m s/rad")
    K_Eff_source: Literal["measured", "configured"] | None = None


# The rig config's default: the paper's road-riding emulator at its 60 rpm condition.
PAPER_ROAD = NominalDrive(I_Eff=paper.I_EFF_ROAD, T_Eff=paper.T_EFF_60RPM)
