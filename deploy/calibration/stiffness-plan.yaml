# Locked rear wheel: hold these crank torques in turn (loading, then unloading,
# which gives the hysteresis).  ergorig calibrate stiffness --rig virtual --scripted --plan deploy/calibration/stiffness-plan.yaml
kind: stiffness
points:
- {torque_Nm: 0}
- {torque_Nm: 10}
- {torque_Nm: 20}
- {torque_Nm: 30}
- {torque_Nm: 40}
- {torque_Nm: 50}
- {torque_Nm: 40}
- {torque_Nm: 30}
- {torque_Nm: 20}
- {torque_Nm: 10}
- {torque_Nm: 0}
