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
