"""The noise floor and the non-synchronous lines: what "explained" is judged against,
and the two ways an effect short of the 20 % cut still earns its place."""

from __future__ import annotations

import math
from typing import Any

from pipeline.discovery import data as dd
from pipeline.discovery import effects as fx
from pipeline.discovery import spectrum
from pipeline.discovery.fitting import LINE_SHARE, NOISE_RATIO, Fit, incoherent

FLOOR_MAX_RATIO = 2.0


#: The adjacent-revolution floor is measurement noise only while the recording's own
#: white noise (:func:`noise_floor`, through the final model) accounts for it.  Where
#: the model reproduces the recording the two agree within a factor of about 2
#: (docs/discovery.md).  Beyond this factor the mismatch changes from one revolution
#: to the next in a way the model does not follow (free play crossed on the crank's
#: own inertia at each reversal, whose timing changes with the rider's torque), and
#: nothing is "explained" against it.
FLOOR_WHITE_RATIO = 4.0


def floor_and_lines(current: Fit, b: dd.CycleBatch) -> tuple[float, dict[str, Any]]:
    """The noise floor and the mismatch's non-synchronous lines.

    The floor must not absorb structure: a line at a non-crank order (a load turning
    with the wheel) differs from one revolution to the next and would pass for noise.
    Its share of the adjacent-revolution differences is taken out, and the
    non-synchronous content is judged on its own."""
    ns = spectrum.lines(b, current.mism)
    raw_noise = incoherent(current.mism, b)
    line_ms = sum((ln["amplitude_deg"] ** 2 / 2) * (1 - math.cos(2 * math.pi * ln["order"]))
                  for ln in ns["lines"])
    noise = math.sqrt(max(raw_noise ** 2 - line_ms, 0.1 * raw_noise ** 2))
    ns["lines"] = [ln for ln in ns["lines"]
                   if ln["amplitude_deg"] / math.sqrt(2) >= LINE_SHARE * noise]
    ns["rms_deg"] = math.sqrt(sum(ln["amplitude_deg"] ** 2 / 2 for ln in ns["lines"]))
    ns["adjacent_revolution_floor_deg"] = raw_noise
    return noise, ns


def line_earns(effect: str, without: Fit, with_: Fit, b: dd.CycleBatch) -> bool:
    """A wheel load short of the 20 % cut in held-out error still earns its place when
    the model with it leaves none of the non-synchronous lines the model without it
    has (as the explained test counts them): a load small beside the noise is shown
    by its line, and the broadband error is no measure of it."""
    return fx.get(effect).line_signature and bool(floor_and_lines(without, b)[1]["lines"]) \
        and not floor_and_lines(with_, b)[1]["lines"]


def brings_to_floor(without: Fit, floor_without: float, with_: Fit, b: dd.CycleBatch) -> bool:
    """An effect short of the 20 % cut still earns its place when the mismatch is
    small beside the noise: without it the held-out mismatch is beyond the explained
    test's bar (NOISE_RATIO times the floor), with it within, and it took at least
    half of the mean square that was above the floor (the partial-fit rule's share).
    A second effect near the floor (a 5 % gain beside a chain) can take no more than
    the 20 % that the floor leaves."""
    floor_with = floor_and_lines(with_, b)[0]
    before, after = without.val_rms_deg, with_.val_rms_deg
    excess = before ** 2 - floor_without ** 2
    return (before > NOISE_RATIO * floor_without and after <= NOISE_RATIO * floor_with
            and excess > 0 and before ** 2 - after ** 2 >= 0.5 * excess)
