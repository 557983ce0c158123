# The gyroscopic reaction against actuator bandwidth (docs/montecarlo.md): Hedral, SMC,
# maneuver 3, at three gains, with the gyroscopic kind on instantaneous actuators, on 20 ms
# rotor and servo lags, and the lags alone. Every kind here is deterministic: one flight per cell.
name: gyroscopic_lags
description: The full gyroscopic reaction with instantaneous and with 20 ms actuators, at kappa 1, 3 and 10.
seed: 0
draws: 1
sim:
  duration: 10.0
  dt: 1.0e-3
  eval_start: 5.0
grid:
  config: [hedral]
  controller: [smc]
  maneuver: [m3]
  kappa: [1.0, 3.0, 10.0]
  perturbations:
    - [gyroscopic]
    - [gyroscopic, {kind: servo_delay, reading: lag, magnitude: 0.02}, {kind: bldc_delay, magnitude: 0.02}]
    - [{kind: servo_delay, reading: lag, magnitude: 0.02}, {kind: bldc_delay, magnitude: 0.02}]
