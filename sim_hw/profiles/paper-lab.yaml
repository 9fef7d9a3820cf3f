# The simulated lab as untidy as the paper's (Fregly, Zajac & Dairaghi 2000):
# the rider and sensor options that `ergorig reproduce` runs on by default.
# Each value was chosen so that the paper's statistics of its own averaged data
# come out (docs/analysis.md, "As untidy as the paper's lab"):
#   - 4 harmonics keep 72–88 % of the residual's power over the ten cycles averaged;
#   - cycle-to-cycle torque variability about ±4 N·m;
#   - smoothing changes the averaged residual by < 0.03° rms;
#   - the road and ergometer residuals differ by 0.63° (60 rpm) and 0.80° (75 rpm);
# with the rigid model's errors near the paper's 0.22/0.41° (road) and 0.12/0.22°
# (ergometer).  Only the rider and the sensors are set here; the drive is each
# case's preset, and what the analysis is told is never read from this file.
rider:
  # Per leg [a1, a2, a4]; the bilateral 2nd harmonic is the one that matters.
  mean_torque_shape: [1.0, 0.62, 0.1]
  peak_angle_deg: 128
  asymmetry: 0.04
  # Cycle to cycle: the shape (a2) and the timing of the peak vary, not the mean
  # (a mean that changes within a revolution bends a Monark's residual by 1.4° per N·m).
  variability_Nm: 0.0
  shape_variability: 0.35
  peak_jitter_deg: 5.0
  # A harder effort is a choppier one: the paper's errors grow 1.8× from 60 to 75 rpm
  # where T_Eff grows 1.39×.
  shape_effort_exponent: 0.5
  shape_reference_Nm: 20.7
  # A person corrects cadence over several seconds, not every half revolution.
  cadence_time_constant_s: 6.0
  # Within a revolution a person feels the crank slow or run on and pushes harder or
  # eases.  Without it the rider on the Monark's light flywheel cannot hold 20–30 rpm
  # (one revolution's cadence 12–29 rpm on the 20 rpm plateau); at 60–75 rpm the crank
  # speed stays inside the ±5 % band and it does nothing.
  speed_reflex_time_s: 0.3
  speed_reflex_deadband: 0.05
sensors:
  # A 2048-count optical encoder (0.18°); the paper does not state its resolution.
  encoder_counts: 2048
  # Strain-gauge dynamometers: white noise plus a slow (red) component below 2 Hz.
  force_noise_N: 1.0
  force_noise_colored_N: 2.0
  force_noise_corner_hz: 2.0
