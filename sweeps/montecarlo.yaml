# Issue "Monte Carlo uncertainty engine": 4096 draws of Hedral with the SMC on maneuver 3 for
# 20 s, with every perturbation kind of the engine switched on at once (paper's magnitudes),
# at the nominal robust gain (kappa = 1) and at kappa = 10 (at kappa = 60 the 10 ms servo lag destabilises the loop).
name: montecarlo
description: Hedral, SMC, maneuver 3, 20 s, all perturbations, 4096 draws.
seed: 0
draws: 4096
chunk: 1024
sim:
  duration: 20.0
  dt: 1.0e-3
  eval_start: 5.0
grid:
  config: [hedral]
  controller: [smc]
  maneuver: [m3]
  kappa: [1.0, 10.0]
  perturbations:
    - [random_disturbance, constant_disturbance, servo_error, bldc_error, servo_delay, bldc_delay, mass,
       prop_coeffs, inertia, gyroscopic, unmodeled_eccentricity, eccentricity_error]
