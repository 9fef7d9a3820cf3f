"""What no measurement can be, and what no rig config may say."""

from __future__ import annotations

import math

# The dynamometers report at most ±1638.4 N per axis (ergorig.dbc's declared
# range; tests/test_recording_limits.py checks the two agree) on a crank of at
# most 0.25 m (the rig config's bound): both pedals at full scale give this crank
# torque, N·m.  Beyond it a value is not a reading.
DBC_FORCE_LIMIT_N = 1638.4
MAX_CRANK_LENGTH_M = 0.25
MAX_CRANK_TORQUE_NM = 2 * math.hypot(DBC_FORCE_LIMIT_N, DBC_FORCE_LIMIT_N) * MAX_CRANK_LENGTH_M
# No rider turns a crank faster than this (track sprint cadences peak near 250):
# an angle that moves further than it allows between samples, and straight back,
# is a glitch, not a crank.
MAX_CADENCE_RPM = 300.0

# The range of each quantity a person gives (low, high, unit): a command's option,
# a protocol, a calibration plan.  Outside it the input describes no rider, no
# road and no rig, and is refused naming this range; --help shows it.  One table,
# so that a cadence is the same 20–200 rpm to every command.
RANGES: dict[str, tuple[float, float, str]] = {
    "cadence": (20.0, 200.0, "rpm"),
    "rider_mass": (20.0, 200.0, "kg"),
    "bike_mass": (3.0, 50.0, "kg"),
    "wheel_radius": (0.15, 0.45, "m"),
    "grade": (-0.25, 0.25, "rise/run"),
    "wind_mps": (-30.0, 30.0, "m/s"),
    "inertia": (0.5, 500.0, "kg·m²"),
    "power": (1.0, 2500.0, "W"),
}
CADENCE_MIN_RPM, CADENCE_MAX_RPM = RANGES["cadence"][:2]
