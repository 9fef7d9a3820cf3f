# Potentiometer → T_Eff: one point per brake level and cadence. Two cadences make
# a flywheel wind-friction (cadence²) term identifiable.  Works as is against the
# virtual rig: ergorig calibrate pot --rig virtual --scripted deploy/calibration/pot-plan.yaml
kind: pot
points:
- {brake_level: 2, cadence_rpm: 60}
- {brake_level: 3.5, cadence_rpm: 60}
- {brake_level: 5, cadence_rpm: 60}
- {brake_level: 6.5, cadence_rpm: 60}
- {brake_level: 8, cadence_rpm: 60}
- {brake_level: 9.5, cadence_rpm: 60}
- {brake_level: 9.5, cadence_rpm: 90}
- {brake_level: 8, cadence_rpm: 90}
- {brake_level: 6.5, cadence_rpm: 90}
- {brake_level: 5, cadence_rpm: 90}
- {brake_level: 3.5, cadence_rpm: 90}
- {brake_level: 2, cadence_rpm: 90}
