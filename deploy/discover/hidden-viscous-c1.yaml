# Hidden truth for `ergorig discover --active`: a viscous resistance
# (c1 = 0.6 N·m·s) on top of a 15 N·m brake, ridden at 65 and 75 rpm, the
# counterpart of hidden-aero-c2.yaml.
preset: monark
drive: {K_Eff: null, viscous_c1: 0.6}
brake: {T_Eff: 15.0}
rider:
  plan:
    - {rpm: 65, duration_s: 37}
    - {rpm: 75, duration_s: 38}
