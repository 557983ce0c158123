# The paper's table of uncertainty types (section "Fabrication Considerations"): the UIF of
# each of its eleven uncertainty types, for Hedral, Tilt and Tilt-Hedral with the SMC, with
# the paper's magnitudes ("Robustness Study" a-d). UIF = max(k_n) / max(k_o) (NOTES 6): k_o is
# the designed robust gain (k = kappa_o k_base, kappa_o = 1); the "original behaviour" is the
# nominal plant flown at k_o; kappa*_n is the smallest kappa >= kappa_o at which the perturbed
# draw closely matches it (the relative criterion under `pass`). UIF = kappa*_n / kappa_o >= 1.
# Per cell the table also gives distribution-free 95 % CIs of the median and p95, the pass
# fraction at kappa_o (Clopper-Pearson), the certificate kappa_cert with its eps at beta = 1e-6,
# a held-out batch of 256 fresh draws flown at kappa_cert, and the median UIF with every
# tolerance halved and doubled (first 128 draws) with the Kendall tau of the rankings.
name: paper_uif
description: Uncertainty Impact Factors of the paper's eleven uncertainty types, against the designed gain.
seed: 0
draws: 256
chunk: 256            # bisect mode: every draw of a cell in one part (the certificate is about all of them)
mode: bisect
sim:
  duration: 15.0
  dt: 1.0e-3
  control_dt: 1.0e-3
  eval_start: 5.0
  initial: reference  # start on the reference pose and velocity (the baseline shares any start-up transient)
pass:                 # "closely matches the original behaviour": see sweeps/README.md, "UIF criterion"
  settle_tol: 1.0        # s, settling_time <= baseline + 1 s (band: criteria.settle_pos / settle_att_deg)
  rms_pos_tol: 0.01      # m, RMS position error over 5-15 s <= baseline + 1 cm
  max_pos_tol: 0.01      # m, peak position error over 5-15 s <= baseline + 1 cm
  rms_att_tol_deg: 0.5   # deg
  max_att_tol_deg: 0.5   # deg
bisect:
  kappa_o: 1.0          # the designed gain: k_o = k_base (SMC defaults)
  kappa_hi: 100.0       # top of the bracket: no kappa* above it is reported (unreachable instead)
  scan_points: 9        # geometric bracket scan 1, 1.78, 3.16, ..., 100: the pass region is not monotone, and
                        # BLDC errors pass only in windows as narrow as kappa 43-51 (servo lag, saturation above)
  iterations: 7         # bisection steps: resolution 1.78^(1/128) = 0.45 %
  reading: scalar       # k = kappa k_base; 'vector' searches translational and rotational gains apart
  criterion_draws: 128  # criterion sensitivity: tolerances x0.5 and x2 on the first 128 draws of each cell
                        # (packed with the main search: 256 + 2 x 128 draws = two runner chunks per step)
  holdout: true         # fly 256 fresh draws (indices 256-511) at kappa_cert
  beta: 1.0e-6          # confidence 1 - beta of the certificate: eps = 1 - beta^(1/N) = 5.25 % at N = 256
grid:
  config: [hedral, tilt, tilt_hedral]
  controller: [smc]     # the PID-based controller has no robust gain: bisect mode refuses it
  maneuver: [m3]
  perturbations:
    - []                          # nominal: UIF = 1 by definition (no search)
    - [random_disturbance]        # 3.53-7.07 % of g, redrawn at 100 Hz
    - [constant_disturbance]      # same range, constant over the flight
    - [servo_error]               # 1-5 %, random sign, per servo
    - [bldc_error]                # 4-10 %, random sign, per motor
    - [servo_delay]               # the paper's garbled servo "delay" (NOTES 4): the kind's default reading
    - [bldc_delay]                # first-order lag, 100 us
    - [mass]                      # +5 %
    - [prop_coeffs]               # k_f and k_m -10 %
    - [inertia]                   # +20 %
    - [gyroscopic]                # unmodeled propeller gyroscopic reaction, J_r = 3e-5 kg m^2
    - [unmodeled_eccentricity]    # plant e = 0.05 m, controller e = 0
report:
  table: uif
