"""ergorig: the command-line composition root.

This is the only package that wires the services (``daq``, ``calibration``,
``emulator_control``) to the simulator (``sim_hw``) — in
:mod:`ergorig.virtual_rig` — and to the terminal.
"""

__version__ = "0.1.0"
