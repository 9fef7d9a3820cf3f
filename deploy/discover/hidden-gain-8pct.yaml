# Hidden truth for `ergorig discover --active`: both pedal dynamometers read
# 8 % high (measured ÷ true torque 1.08) on a rigid Monark-like ergometer.
# With T_Eff refitted this is exactly an inertia error of +8 % in one
# recording; a known added inertia or a known static torque tells them apart.
preset: monark
drive: {K_Eff: null}
sensors: {torque_gain: 1.08}
rider:
  plan:
    - {rpm: 55, duration_s: 25}
    - {rpm: 70, duration_s: 25}
    - {rpm: 85, duration_s: 25}
