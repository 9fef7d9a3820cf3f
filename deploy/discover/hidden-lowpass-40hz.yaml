# Hidden truth for `ergorig discover --active`: the torque channel is
# low-passed at 40 Hz (first order) on a rigid Monark-like ergometer.  At
# 50–60 rpm its lag is close to a 3.5 ms delay; the filter's falling gain at
# the higher harmonics is what names it.
preset: monark
drive: {K_Eff: null}
sensors: {torque_lowpass_hz: 40.0}
rider:
  plan:
    - {rpm: 50, duration_s: 37}
    - {rpm: 60, duration_s: 38}
