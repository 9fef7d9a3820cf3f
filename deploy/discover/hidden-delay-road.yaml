# Hidden truth: the chain is as the lab believes (K_Eff 3000, C_Eff 2.0), and the
# torque channel lags 8 ms; ridden below the transition (ω_z ≈ 52 rpm), where a
# delay and a damping both shift the residual's phase.
preset: road
drive: {K_Eff: 3000, C_Eff: 2.0}
sensors: {torque_delay_s: 0.008}
rider:
  plan:
    - {rpm: 35, duration_s: 37.5}
    - {rpm: 45, duration_s: 37.5}
