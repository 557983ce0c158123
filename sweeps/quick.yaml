# A quick robustness check: two airframes, SMC, maneuver 3, nominal against uncertain plant.
# About 15 s on a 2-core CPU the first time, most of it XLA compiling two rollouts (one per
# configuration), and about 4 s after: the programs are kept in ~/.cache/omnijax (OMNIJAX_CACHE=0: off).
name: quick
description: >
  Hedral and Tilt-Hedral with SMC on maneuver 3 for 10 s, nominal and with mass, inertia
  and BLDC speed errors (64 draws each), at the nominal robust gain and at 10 times it.
seed: 0
draws: 64
chunk: 32
sim:
  duration: 10.0
  dt: 2.0e-3
  control_dt: 2.0e-3
  eval_start: 2.0
grid:
  config: [hedral, tilt_hedral]
  controller: [smc]
  maneuver: [m3]
  kappa: [1.0, 10.0]        # scale of the SMC's robust gain k
  perturbations:
    - []
    - [mass, inertia, bldc_error]
