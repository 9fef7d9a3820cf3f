# The paper's study: each subject rides the four Table 1 conditions, one trial each,
# in one session, in a randomised order (the seed is recorded).  The loads are Table 1's:
# 20.7 N·m at 60 rpm (130 W) and 28.7 N·m at 75 rpm (225 W).  On the virtual rig:
#   ergorig session run --protocol deploy/study/table1.yaml --subject S01 --out studies --virtual --scripted
study: fzd2000
description: Fregly, Zajac & Dairaghi (2000), Table 1 conditions
subjects: {scheme: "S{n:02d}", count: 10}
order: {mode: randomised, seed: 2000}
quality: {max_lost_samples: 0, cadence_tolerance_rpm: 3.0, min_mean_torque_Nm: 0.5}
conditions:
  - name: road60
    title: road-riding emulator, 60 rpm
    setup: "flywheel: three-stage 16.4:1 gearing (101.6 kg·m²); standard chain"
    inertia_kgm2: 101.6
    T_Eff_Nm: 20.7
    cadence_rpm: 60
    duration_s: 30
  - name: road75
    title: road-riding emulator, 75 rpm
    setup: "flywheel: three-stage 16.4:1 gearing (101.6 kg·m²); standard chain"
    inertia_kgm2: 101.6
    T_Eff_Nm: 28.7
    cadence_rpm: 75
    duration_s: 30
  - name: ergo60
    title: Monark-like ergometer, 60 rpm
    setup: "flywheel: single stage 3.7:1 (5.2 kg·m²); standard chain"
    inertia_kgm2: 5.2
    T_Eff_Nm: 20.7
    cadence_rpm: 60
    duration_s: 30
  - name: ergo75
    title: Monark-like ergometer, 75 rpm
    setup: "flywheel: single stage 3.7:1 (5.2 kg·m²); standard chain"
    inertia_kgm2: 5.2
    T_Eff_Nm: 28.7
    cadence_rpm: 75
    duration_s: 30
