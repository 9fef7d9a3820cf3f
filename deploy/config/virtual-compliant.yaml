# The virtual rig with the chain's stiffness in its nominal model (Table 1's road
# drive, K_Eff 3000 N·m/rad as the wizard measures it): what the model monitor
# judges a loosening chain against (docs/monitor.md).
#   ergorig virtual-rig --config deploy/config/virtual-compliant.yaml \
#       --sim-config deploy/sim/loosening-chain.yaml --duration 90 &
#   ergorig monitor --rig virtual --config deploy/config/virtual-compliant.yaml
rig_id: virtual
bus: {interface: virtual, channel: ergorig}
zenoh:
  mode: peer
  listen: [tcp/127.0.0.1:7447]
  multicast_scouting: false
recording: {directory: recordings}
drive: {kind: compliant, I_Eff: 101.6, T_Eff: 20.7, I_Crk: 0.06, K_Eff: 3000, C_Eff: 2.0}
