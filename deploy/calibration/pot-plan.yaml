# Potentiometer → T_Eff: one point per brake level and cadence. Two cadences make
# a flywheel wind-friction (cadence²) term identifiable.  Levels 2–12 span about
# 6–36 N·m of band friction on the paper's rig (3 N·m a level), which covers
# Table 1's 20.7 and 28.7 N·m with margin either side.
# Works as is against the virtual rig:
#   ergorig calibrate pot --rig virtual --scripted --plan deploy/calibration/pot-plan.yaml
kind: pot
points:
- {brake_level: 2, cadence_rpm: 60}
- {brake_level: 4, cadence_rpm: 60}
- {brake_level: 6, cadence_rpm: 60}
- {brake_level: 8, cadence_rpm: 60}
- {brake_level: 10, cadence_rpm: 60}
- {brake_level: 12, cadence_rpm: 60}
- {brake_level: 12, cadence_rpm: 90}
- {brake_level: 10, cadence_rpm: 90}
- {brake_level: 8, cadence_rpm: 90}
- {brake_level: 6, cadence_rpm: 90}
- {brake_level: 4, cadence_rpm: 90}
- {brake_level: 2, cadence_rpm: 90}
