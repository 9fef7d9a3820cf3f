"""Detection limits: for each absent effect with a probe, the size this recording
could not have shown, the rest of the model held."""

from __future__ import annotations

import math
from typing import Any

from pipeline.discovery import data as dd
from pipeline.discovery import effects as fx
from pipeline.discovery.fitting import MIN_IMPROVEMENT, Fit, rms_deg
from pipeline.discovery.models import (
    mismatch,
)


def detection_limits(current: Fit, b: dd.CycleBatch) -> list[dict[str, Any]]:
    """What the final model could have missed: each effect with a ``probe`` that the
    model lacks is added at its probe size, the others held, and the change it makes to
    the mismatch is scaled to the size that would have cut the held-out error by
    MIN_IMPROVEMENT (the acceptance test's bar).  ``how``: the limit scales with the
    size ("size": a share or a value, below which it is missed) or inversely
    ("inverse": a cut-off or a stiffness, above which it is).  The size this recording
    could not have shown.  The other parameters are held, not refitted, so a limit is
    where a miss is certain, not where detection is: the true limit lies beyond it."""
    spec = current.spec
    bar = math.sqrt(MIN_IMPROVEMENT / (1.0 - MIN_IMPROVEMENT)) * current.val_rms_deg
    out: list[dict[str, Any]] = []
    probed = sorted(fx.with_role(lambda e: e.probe is not None), key=lambda n: fx.get(n).probe_rank)
    for effect in probed:
        fe = fx.get(effect)
        assert fe.probe is not None
        param, probe, how = fe.probe
        if effect in spec.effects or (fe.spring and math.isfinite(spec.K)):
            continue
        if how == "share":
            base = spec.I_Eff if param == "I_Eff" else 1.0
            vals = {param: base * (1.0 + probe)}
        else:
            vals = {param: probe}
        if fe.spring:
            vals["zeta"] = 0.1
        apart = rms_deg(mismatch(spec.plus(effect).with_values(vals), b) - current.mism, b)
        if not (apart > 0 and bar > 0):
            continue
        limit = probe * bar / apart if how != "inverse" else probe * apart / bar
        out.append({"effect": effect, "param": param, "how": how, "limit": limit,
                    "probe": probe, "probe_apart_deg": apart, "bar_deg": bar,
                    "needs_cut": MIN_IMPROVEMENT})
    return out
