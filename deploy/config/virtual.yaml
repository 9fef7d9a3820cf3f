# The embedded default: what `ergorig virtual-rig` uses when given no --config.
rig_id: virtual
bus: {interface: virtual, channel: ergorig}
zenoh:
  mode: peer
  listen: [tcp/127.0.0.1:7447]
  multicast_scouting: false
recording: {directory: recordings}
drive: {kind: rigid, I_Eff: 101.6, T_Eff: 20.7, I_Crk: 0.06}
