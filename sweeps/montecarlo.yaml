# The Monte Carlo showcase: 4096 draws of Hedral with the SMC on maneuver 3 for 20 s, every perturbation
# kind of the paper on at once, at the designed robust gain (kappa = 1) and at kappa = 10.
#
# The actuators have the bandwidth of real ones (the paper's own 100 us BLDC "delay" is a jump at 1 kHz
# control, and with the gyroscopic reaction an actuator that jumps is unphysical: omnijax validate warns):
# - rotors: a first-order lag of 20 ms, the time constant of a BLDC motor, its ESC and a 10-inch propeller
#   (published step responses of this size: 20-50 ms; the RotorS / PX4 SITL Gazebo motor model of the Iris,
#   10-inch propellers, uses 12.5 ms spinning up and 25 ms spinning down);
# - servos: a standard digital hobby servo, 0.1 s per 60 deg = 10.47 rad/s (datasheets: 0.08-0.17 s per 60 deg
#   at 6 V, e.g. TowerPro MG996R 0.14 s), with a 20 ms first-order lag for its position loop (about 8 Hz:
#   assumed, datasheets do not state it).
# What it gives, and what else was tried (the paper's 150 deg/s servo, faster servos): docs/montecarlo.md.
name: montecarlo
description: Hedral, SMC, maneuver 3, 20 s, every perturbation with real actuator bandwidths, 4096 draws.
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
    - [random_disturbance, constant_disturbance, servo_error, bldc_error,
       {kind: servo_delay, reading: lag, magnitude: 0.02, rate_limit: 10.47}, {kind: bldc_delay, magnitude: 0.02},
       mass, prop_coeffs, inertia, gyroscopic, unmodeled_eccentricity, eccentricity_error]
