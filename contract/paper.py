"""The paper's numbers (Fregly, Zajac & Dairaghi 2000), named once.

Table 1 gives the two drive systems and the two test conditions; the text
gives the crank arm and the chain's stiffness.  Everything that means one of
these reads it from here.
"""

from __future__ import annotations

# Table 1: the road-riding emulator (52/17 road gear on a 16.4:1 flywheel train)
# and the Monark-like ergometer (3.7:1, one stage): effective inertia, kg m².
I_EFF_ROAD = 101.6
I_EFF_MONARK = 5.2
# The crank-side inertia (both cranks, pedals and chainring), kg m².
I_CRK = 0.06
# The chain drive's effective stiffness, N m/rad (the paper's order of magnitude for
# a 1/2-inch chain on a 52-tooth ring; what eq. 7's transition cadences use).
K_EFF_CHAIN = 3000.0
# Table 1: the two conditions, T_Eff in N m at cadence in rpm (130 W and 225 W).
T_EFF_60RPM = 20.7
T_EFF_75RPM = 28.7
CADENCES_RPM = (60.0, 75.0)
# The crank arm, m.
CRANK_LENGTH_M = 0.170
# The ergometer's transition cadence: measured, and from eq. 7.
MONARK_TRANSITION_MEASURED_RPM = 105.0
MONARK_TRANSITION_EQ7_RPM = 114.7
