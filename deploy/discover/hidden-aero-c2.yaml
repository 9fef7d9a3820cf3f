# Hidden truth for `ergorig discover --active`: an aerodynamic resistance
# (c2 = 0.04 N·m·s²) on top of a 15 N·m brake, on a rigid Monark-like
# ergometer ridden at 65 and 75 rpm, a range too narrow to tell c2·ω² from
# c1·ω.  A wider cadence range tells them apart.
preset: monark
drive: {K_Eff: null, wind_c2: 0.04}
brake: {T_Eff: 15.0}
rider:
  plan:
    - {rpm: 65, duration_s: 37}
    - {rpm: 75, duration_s: 38}
