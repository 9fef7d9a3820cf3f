# Hidden truth for `ergorig discover --active`: the road preset (a chain of
# K 3000 N·m/rad, ω_z ≈ 26 rpm) ridden at 60 rpm, both pedal dynamometers
# reading 8 % high.  Far above ω_z the gain goes into the stiffness: the baseline
# gives K in the dynamometers' torque units and says it cannot tell the gain; a
# known static torque reads it (docs/discovery.md, "Identifiability").
preset: road
sensors: {torque_gain: 1.08}
