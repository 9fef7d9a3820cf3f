# Hidden truth: a lightly damped chain (K_Eff 3000 N·m/rad, C_Eff 0.5 N·m·s)
# and a torque channel lagging 8 ms, on a Monark-like ergometer ridden below
# its transition (ω_z ≈ 114 rpm).  Alone, the compliance's damping absorbs
# the delay and pins at its bound; fitted together, both come out.
preset: monark
drive: {K_Eff: 3000, C_Eff: 0.5}
sensors: {torque_delay_s: 0.008}
rider:
  plan:
    - {rpm: 55, duration_s: 25}
    - {rpm: 70, duration_s: 25}
    - {rpm: 85, duration_s: 25}
