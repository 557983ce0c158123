# The paper's table of uncertainty types (section "Fabrication Considerations"): the UIF of
# each of its eleven uncertainty types, for Hedral, Tilt and Tilt-Hedral with the SMC, with
# the paper's magnitudes ("Robustness Study" a-d). kappa* is the smallest scale of the SMC's
# robust gain k = kappa k_base that passes the criterion below; UIF = kappa*_n / kappa*_o.
name: paper_uif
description: Uncertainty Impact Factors of the paper's eleven uncertainty types.
seed: 0
draws: 256
chunk: 256
mode: bisect
sim:
  duration: 15.0
  dt: 1.0e-3
  control_dt: 1.0e-3
  eval_start: 5.0
pass:               # "closely matches the original behaviour": see README, "UIF criterion"
  rms_pos: 0.01     # m, over the evaluation window 5-15 s
  rms_att_deg: 0.5  # deg
  settle_by: 5.0    # s, into the settling band (1 cm, 0.5 deg)
bisect:
  kappa_lo: 0.01
  kappa_hi: 100.0
  iterations: 8
  scan_points: 5
grid:
  config: [hedral, tilt, tilt_hedral]
  controller: [smc]
  maneuver: [m3]
  perturbations:
    - []
    - [random_disturbance]        # 3.53-7.07 % of g per axis, redrawn at 100 Hz
    - [constant_disturbance]      # same range, constant over the flight
    - [servo_error]               # 1-5 %, random sign, per servo
    - [bldc_error]                # 4-10 %, random sign, per motor
    - [servo_delay]               # first-order lag, 10 ms (the paper's value is garbled: NOTES 4)
    - [bldc_delay]                # first-order lag, 100 us
    - [mass]                      # +5 %
    - [prop_coeffs]               # k_f and k_m -10 %
    - [inertia]                   # +20 %
    - [gyroscopic]                # unmodeled propeller gyroscopic moment, J_r = 3e-5 kg m^2
    - [unmodeled_eccentricity]    # plant e = 0.05 m, controller e = 0
report:
  table: uif
