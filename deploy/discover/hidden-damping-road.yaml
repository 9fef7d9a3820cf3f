# Hidden truth: no lag, but the chain is damped four times more than the lab
# believes (C_Eff 8.0 against 2.0); ridden below the transition like
# hidden-delay-road.yaml.
preset: road
drive: {K_Eff: 3000, C_Eff: 8.0}
rider:
  plan:
    - {rpm: 35, duration_s: 37.5}
    - {rpm: 45, duration_s: 37.5}
