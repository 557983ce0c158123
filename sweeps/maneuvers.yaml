# The paper's four maneuvers with Hedral and SMC, nominal plant: one draw each.
# Maneuver 4 (the helix) takes 30 s; the others are shown over the same horizon.
name: maneuvers
description: Hedral with SMC on maneuvers 1-4 (nominal, no perturbations), one 30 s run each.
draws: 1
sim:
  duration: 30.0
  dt: 1.0e-3
  eval_start: 5.0
grid:
  config: [hedral]
  controller: [smc]
  maneuver: [m1, m2, m3, m4]
  perturbations: [[]]
