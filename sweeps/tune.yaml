# Robust gains (mode tune, docs/searches.md): the SMC's translational and rotational gain scales
# [kappa_t, kappa_r] of least median NPCF that keep every one of 256 training draws within the
# UIF's pass criterion with a fifth of each tolerance to spare, certified on 512 held-out draws
# (one-sided Clopper-Pearson at 95 %), beside the scalar gain (kappa_t = kappa_r) the same training
# batch asks for: the paper's UIF reading. Hedral and Tilt-Hedral with the SMC on maneuver 3; the
# plant's mass, inertia, k_f and k_m drawn from their ranges, with BLDC speed errors up to 3 %.
# 10 s flights, evaluation window 5-10 s; 11 calls of 8 candidates x 256 draws per cell.
name: tune
description: Robust SMC gains [kappa_t, kappa_r] of least NPCF for Hedral and Tilt-Hedral, certified on held-out draws.
seed: 0
mode: tune
tune:
  kappa_o: 1.0          # the designed gain: the baseline (the nominal plant) flies there
  kappa_hi: 100.0       # the box [1, 100]^2 of kappa_t and kappa_r
  train: 256            # training draws every candidate flies
  holdout: 512          # held-out draws of the certificate
  population: 8         # candidates per call: the scalar scan's points, the CMA-ES population
  scan_rounds: 3        # scalar scan: 8 points of [1, 100], then twice 8 inside the bracket (0.8 % resolution)
  generations: 8        # CMA-ES over (log kappa_t, log kappa_r), from the scalar gain
  sigma0: 0.15          # of the box's log width
  epsilon: 0.0          # every training draw must pass ...
  margin: 0.2           # ... with a fifth of its tolerance to spare
  confidence: 0.95
sim:
  duration: 10.0
  dt: 1.0e-3
  control_dt: 1.0e-3
  eval_start: 5.0
  initial: reference
pass:                   # as paper_uif.yaml: against the nominal plant at the designed gain
  settle_tol: 1.0
  rms_pos_tol: 0.01
  max_pos_tol: 0.01
  rms_att_tol_deg: 0.5
  max_att_tol_deg: 0.5
grid:
  config: [hedral, tilt_hedral]
  controller: [smc]
  maneuver: [m3]
  perturbations:
    - - {kind: mass, magnitude: {uniform: [0.0, 0.05]}}
      - {kind: inertia, magnitude: {uniform: [0.0, 0.20]}}
      - {kind: prop_coeffs, magnitude: {uniform: [-0.10, 0.0]}}
      - {kind: bldc_error, magnitude: {uniform: [0.0, 0.03]}}
