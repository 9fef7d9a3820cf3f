# The road-riding emulator at 60 rpm whose chain loosens 30 s in (K_Eff 3000 → 2000
# N·m/rad; docs/simulator.md, Changes). Recorded against the compliant nominal the
# monitor judges it by (docs/monitor.md):
#   ergorig virtual-rig --config deploy/config/virtual-compliant.yaml \
#       --sim-config deploy/sim/loosening-chain.yaml --duration 60 --fast
#   ergorig monitor recordings/virtual_*.mcap
preset: road
changes:
  - {at_s: 30, set: {drive.K_Eff: 2000}}
