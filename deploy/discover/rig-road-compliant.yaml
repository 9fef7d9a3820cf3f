# The paper's road-riding emulator (Table 1: 101.6 kg·m², 16.4:1), with the chain's
# stiffness and damping as the lab believes them: the nominal model that
# `ergorig discover --active --config` starts from (ω_z ≈ 52 rpm).
rig_id: virtual
zenoh: {enabled: false}
drive: {kind: compliant, I_Eff: 101.6, T_Eff: 20.7, I_Crk: 0.06, K_Eff: 3000, C_Eff: 2.0}
