# Table 1, emulated road riding at the high cadence (75 rpm, 28.7 N·m).
preset: road
brake: {T_Eff: 28.7}
rider:
  plan:
    - {rpm: 75, duration_s: 3600}
