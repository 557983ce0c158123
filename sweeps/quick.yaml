# A quick robustness check: two airframes, SMC, maneuver 3, nominal against uncertain plant.
# About 1.5 min on an idle 2-core CPU, 2-3 min on a shared one: mostly XLA compiling two rollouts, one per
# configuration (set JAX_COMPILATION_CACHE_DIR to keep them across runs).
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
