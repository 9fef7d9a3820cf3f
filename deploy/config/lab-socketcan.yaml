# A lab PC with a USB-CAN adapter brought up as can0 at 1 Mbit/s
# (deploy/can/ergorig-can.service).  Listening stays on loopback; a lab network
# router is configured separately (deploy/zenoh/).
rig_id: lab1
crank_length_m: 0.170
tdc_offset_deg: 0.0          # set by `ergorig calibrate tdc`
bus:
  interface: socketcan
  channel: can0
  bitrate: 1000000
zenoh:
  mode: peer
  listen: [tcp/127.0.0.1:7447]
  multicast_scouting: false
recording:
  directory: /var/lib/ergorig/recordings
  flush_interval_s: 1.0
calibration:
  file: /etc/ergorig/calibration-lab1.yaml
  max_age_days: 180
drive:                        # the lab's nominal model, stored in every recording
  kind: rigid
  I_Eff: 101.6
  T_Eff: 20.7
  I_Crk: 0.06
live_view:                    # Foxglove: open ws://127.0.0.1:8765, layout deploy/foxglove/ergorig-live.json
  enabled: true
  host: 127.0.0.1
  port: 8765
  rate_hz: 50
