# A Monark-like ergometer (Table 1: 3.7:1 single stage): the nominal model that
# `ergorig discover --active --config` starts from.  Its drive is what the lab
# believes; the simulator's config (--sim-config) is the truth, never read by
# the analysis.
rig_id: virtual
zenoh: {enabled: false}
drive: {kind: rigid, I_Eff: 5.2, T_Eff: 20.7, I_Crk: 0.06}
