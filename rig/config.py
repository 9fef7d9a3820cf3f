"""The whole rig config file (``rig.yaml``): each package's sections, composed.

The daemon's sections are :class:`daq.config.DaqConfig`'s; road-load
control, the ergometer's stages and chains, and inertia emulation are
:mod:`emulator_control.config`'s.  Loaded with
:func:`contract.config.load_config` (environment prefix ``ERGORIG_``).
"""

from __future__ import annotations

from daq.config import DaqConfig
from emulator_control.config import ControlConfig, EmulationConfig, ErgometerConfig


class RigConfig(DaqConfig):
    control: ControlConfig = ControlConfig()
    ergometer: ErgometerConfig = ErgometerConfig()
    emulation: EmulationConfig = EmulationConfig()
