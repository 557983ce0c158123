# The paper's power table (section "Energy Considerations", table of NPCF):
# NPCF for {SMC, PID-based} x {e = 0, e = 0.05 m} x {Hedral, Tilt, Tilt-Hedral} on the ideal
# maneuver 3 "in a long flight": two common periods of its 0.4 and 0.3 rad/s sinusoids
# (2 x 2 pi / 0.1 = 125.664 s). No uncertainty: one draw per cell.
name: paper_npcf
description: NPCF of the ideal maneuver 3, with the CF comparisons of the paper.
seed: 0
draws: 1
chunk: 2
mode: simulate
sim:
  duration: 125.664
  dt: 1.0e-3
  control_dt: 1.0e-3
  eval_start: 5.0
grid:
  config: [hedral, tilt, tilt_hedral]
  controller: [smc, pid]
  maneuver: [m3]
  params: [{e: 0.0}, {e: 0.05}]
report:
  table: npcf
