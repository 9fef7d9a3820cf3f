# Hidden truth for `ergorig discover --active`: the road preset with an inertia
# 7 % under its nominal 101.6 kg·m² (94.5), ridden at 60 rpm.  Above ω_z ≈ 26 rpm
# the inertia barely shows; the loop designs a cadence plateau below ω_z, where
# it carries the response, and measures it there (docs/discovery.md).
preset: road
drive: {I_Eff: 94.5}
