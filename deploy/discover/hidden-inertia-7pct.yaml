# Hidden truth for `ergorig discover --active`: the flywheel's effective
# inertia is 7 % above what the rig config says (5.564 against 5.2 kg·m²), on
# a rigid Monark-like ergometer with correct dynamometers.
preset: monark
drive: {K_Eff: null, I_Eff: 5.564}
rider:
  plan:
    - {rpm: 55, duration_s: 25}
    - {rpm: 70, duration_s: 25}
    - {rpm: 85, duration_s: 25}
