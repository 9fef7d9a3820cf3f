# Example calibration file for a lab rig (schema_version 1).
# Written by `ergorig calibrate pot|stiffness|tare|tdc --rig lab1`; shown here
# so that a lab engineer can see every field.  The content hash of the exact
# bytes is stored in every recording made with it.
schema_version: 1
rig_id: lab1
date: 2026-12-01T09:30:00Z
operator: C. Dairaghi
sensor_ids: {pot: POT-0042, pedal_r: DYN-R-117, pedal_l: DYN-L-118, encoder: ENC-7781}
pot:
  form: linear+cadence2          # T_Eff = c0 + c1·V + c2·ω²  (V volts, ω rad/s)
  coefficients: [1.62, 8.91, 0.0123]
  valid_range_V: [0.3, 4.6]
  full_scale_Nm: 45.0
  quality: {r2: 0.9991, stderr: 0.21, validation_error_pct_fs: 0.6, n_points: 8}
stiffness: {K_Eff: 3010.0, r2: 0.985, hysteresis_Nm: 1.2}
tare: {offsets_N: [1.8, -0.6, 2.1, 0.4]}
tdc: {offset_deg: 0.35}
notes: example
