# The road-riding emulator at 60 rpm whose chain loosens 30 s in (K_Eff 3000 → 2000
# N·m/rad), then whose right dynamometer path starts to lag (docs/simulator.md, Changes):
#   ergorig virtual-rig --sim-config deploy/sim/loosening-chain.yaml --duration 90
preset: road
changes:
  - {at_s: 30, set: {drive.K_Eff: 2000}}
  - {at_s: 60, set: {sensors.torque_delay_s: 0.008}}
