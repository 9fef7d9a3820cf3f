"""The mismatch's spectrum in crank orders, and the lines that are not crank orders.

A load that turns with the rear wheel or the flywheel, not the crank (an
out-of-round tyre, a rubbing brake, an imbalance), leaves a line at a
non-integer crank order.  From one revolution to the next it looks like
noise, so the adjacent-revolution noise floor would count it as noise and
call the residual explained.  Here the mismatch of consecutive revolutions
is resampled on a uniform crank-angle grid and joined into one record, whose
spectrum resolves orders to 1/(number of revolutions):

* the crank orders (within ``SYNC_BINS`` bins of an integer) are the
  synchronous content, which the models address;
* every other bin is compared with the median of its neighbours (a local
  floor: the mismatch's noise is coloured, stronger at low orders), and a
  bin is a **line** when the chance of white noise reaching it anywhere in
  the band is below ``ALPHA``;
* synchronous content whose size changes with the cadence plateaus has
  sidebands on both sides of its crank order; a line whose mirror about the
  nearest crank order is as strong (``MIRROR``) is such a sideband and not
  counted.  A load turning with the wheel has one line, no mirror.

Pure: numpy only.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from pipeline.discovery.data import CycleBatch

DEG = 180.0 / math.pi
NPTS = 120                 # grid points per revolution (orders up to 60)
SYNC_BINS = 2              # bins this close to an integer order are crank orders
MIRROR = 0.25              # a line whose mirror about the crank order has this share of its
                           # power is a sideband of synchronous content, not a line
BAND = (0.4, 12.0)         # orders searched for lines
RING_PROMINENCE = 3.0      # a ringing peak stands this far over the band's median
ALPHA = 0.01               # family-wise false-alarm probability of a line
NEIGHBOURS = 1.0           # the local floor: the median within ± this many orders


def angle_record(b: CycleBatch, m: np.ndarray) -> tuple[np.ndarray, int]:
    """The mismatch ``m`` (rad, ``(C, L)``) of consecutive revolutions on a uniform
    crank-angle grid, joined (a missing revolution is zeros): ``(R·NPTS,)`` and R."""
    k0, k1 = int(b.k.min()), int(b.k.max())
    n_rev = k1 - k0 + 1
    out = np.zeros((n_rev, NPTS))
    grid = np.arange(NPTS) / NPTS * 2 * math.pi
    for i in range(b.n):
        sel = b.mask[i]
        th = b.theta[i, sel]
        if len(th) < 4 or th[-1] <= th[0]:
            continue
        out[int(b.k[i]) - k0] = np.interp(grid, (th - th[0]) * (2 * math.pi / (th[-1] - th[0])),
                                          m[i, sel])
    return out.ravel(), n_rev


def order_spectrum(b: CycleBatch, m: np.ndarray) -> tuple[np.ndarray, np.ndarray, int]:
    """Orders, power (rad², one-sided, summing to the record's mean square) and R."""
    x, n_rev = angle_record(b, m)
    x = x - x.mean()
    X = np.fft.rfft(x)
    p = (np.abs(X) ** 2) / len(x) ** 2
    p[1:] *= 2.0
    orders = np.arange(len(p)) / n_rev
    return orders, p, n_rev


def lines(b: CycleBatch, m: np.ndarray) -> dict[str, Any]:
    """The non-synchronous lines of the mismatch, and the synchronous share.

    Returns ``lines`` (order, amplitude in degrees, power over the local floor),
    ``rms_deg`` of those lines together, ``synchronous_rms_deg`` (the crank
    orders' content) and ``resolution_orders``."""
    orders, p, n_rev = order_spectrum(b, m)
    nearest = np.round(orders)
    sync = np.abs(orders - nearest) * n_rev <= SYNC_BINS + 1e-9
    band = (orders >= BAND[0]) & (orders <= BAND[1]) & ~sync
    idx = np.flatnonzero(band)
    found: list[dict[str, Any]] = []
    if len(idx) >= 8:
        w = max(round(NEIGHBOURS * n_rev), 3)
        local = np.empty(len(idx))
        cand = np.flatnonzero(band)
        for j, i0 in enumerate(idx.tolist()):
            near = cand[(cand >= i0 - w) & (cand <= i0 + w) & (cand != i0)]
            local[j] = np.median(p[near]) if len(near) else np.inf
        ratio = p[idx] / np.maximum(local, 1e-300)
        # A periodogram bin of noise is exponential: P(ratio ≥ x) = 2^-x for a median
        # floor.  Over the band's bins, the family-wise threshold:
        thresh = math.log(len(idx) / ALPHA) / math.log(2.0)
        hit = ratio >= thresh
        # One line per peak (a line leaks into the bin beside it).
        for j in np.flatnonzero(hit).tolist():
            i = int(idx[j])
            if (i - 1 in idx[hit] and p[i - 1] > p[i]) or (i + 1 in idx[hit] and p[i + 1] >= p[i]):
                continue
            pw = p[max(i - 1, 0):i + 2].sum()        # the line and its leakage
            mirror = round((2 * nearest[i] - orders[i]) * n_rev)
            if 1 <= mirror < len(p) - 1 and p[mirror - 1:mirror + 2].sum() >= MIRROR * pw:
                continue                             # a sideband of a crank order
            found.append({"order": float(orders[i]),
                          "amplitude_deg": float(math.sqrt(2 * pw) * DEG),
                          "over_floor": float(ratio[j])})
    found.sort(key=lambda d: -d["amplitude_deg"])
    rms = math.sqrt(sum((d["amplitude_deg"] / DEG) ** 2 / 2 for d in found)) * DEG
    return {"lines": found[:6], "rms_deg": rms,
            "synchronous_rms_deg": float(math.sqrt(p[sync & (orders > 0)].sum()) * DEG),
            "resolution_orders": 1.0 / n_rev, "band_orders": list(BAND)}


def ringing_hz(b: CycleBatch, m: np.ndarray) -> float | None:
    """The frequency (Hz) at which the mismatch ``m`` rings, if it does: a lightly
    damped chain behind a one-way clutch rings at its mode after every engagement, which
    a model without the spring leaves in the mismatch.  The cycles' power spectra are
    averaged and searched above the eighth crank harmonic and below 0.8 of the Nyquist
    frequency for a peak :data:`RING_PROMINENCE` times over the median of the bins about
    it (the spectrum falls steeply there: a local, not a global, floor); the strongest
    such peak, or None."""
    lengths = b.mask.sum(axis=1)
    n = int(min(512, lengths.min()))
    if n < 64:
        return None
    win = np.hanning(n)
    power = np.zeros(n // 2 + 1)
    for row, valid in zip(m, b.mask, strict=True):
        x = row[valid]
        for s in range(0, len(x) - n + 1, n // 2):
            seg = x[s:s + n] - x[s:s + n].mean()
            power += np.abs(np.fft.rfft(seg * win)) ** 2
    f = np.fft.rfftfreq(n, b.dt)
    lo = 8.0 * float(b.cadence.max()) / 60.0
    best, at = RING_PROMINENCE, None
    for i in np.flatnonzero((f > lo) & (f < 0.8 * 0.5 / b.dt)):
        if i < 5 or i + 5 >= len(f):
            continue
        around = np.r_[power[i - 5:i - 1], power[i + 2:i + 6]]
        ratio = power[i] / max(float(np.median(around)), 1e-300)
        if ratio > best and power[i] >= power[i - 1] and power[i] >= power[i + 1]:
            best, at = ratio, i
    if at is None:
        return None
    # The peak between bins: a parabola through the log-power of three.
    y0, y1, y2 = np.log(power[at - 1:at + 2])
    shift = 0.5 * (y0 - y2) / (y0 - 2 * y1 + y2) if y0 - 2 * y1 + y2 < 0 else 0.0
    return float(f[at] + shift * (f[1] - f[0]))
