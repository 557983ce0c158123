# Global sensitivity: which uncertainty drives the response when all twelve of the
# paper's kinds act at once. Every kind is on, its magnitude a factor over its range (from
# absent to the paper's worst value; the servo slew time from a fast servo to the paper's
# 0.4 s per 60 deg); Saltelli sampling of N = 1024 base samples, N (D + 2) = 14336 flights;
# Sobol' first-order and total indices with bootstrap 95 % intervals (SALib) of rms_pos,
# rms_att_deg, npcf and the pass indicator at the designed gain kappa_o = 1 (the relative
# criterion of paper_uif.yaml against the nominal plant at kappa_o). Signs and per-actuator
# structure come from draw 0's key, so each flight is a deterministic function of the factors.
# 10 s flights (evaluation window 5-10 s) at dt = 1 ms, to keep it within minutes on 2 CPU cores
# (its time and what it finds: docs/sensitivity.md).
name: sensitivity
description: Sobol' indices of the twelve uncertainty kinds acting together, Hedral, SMC, maneuver 3, kappa_o = 1.
seed: 0
mode: sensitivity
chunk: 1024           # Saltelli rows per part (14 parts)
sensitivity:
  samples: 1024       # N, a power of 2
  draw: 0             # the draw whose key fixes the signs and the per-actuator structure
  bootstrap: 1000     # resamples for the intervals
  confidence: 0.95
sim:
  duration: 10.0
  dt: 1.0e-3
  control_dt: 1.0e-3
  eval_start: 5.0
  initial: reference
pass:                 # as paper_uif.yaml
  settle_tol: 1.0
  rms_pos_tol: 0.01
  max_pos_tol: 0.01
  rms_att_tol_deg: 0.5
  max_att_tol_deg: 0.5
grid:
  config: [hedral]
  controller: [smc]
  maneuver: [m3]
  kappa: [1.0]        # the designed gain kappa_o
  perturbations:
    - - {kind: random_disturbance, magnitude: {uniform: [0.0, 0.0707]}}    # fraction of g
      - {kind: constant_disturbance, magnitude: {uniform: [0.0, 0.0707]}}
      - {kind: servo_error, magnitude: {uniform: [0.0, 0.05]}}
      - {kind: bldc_error, magnitude: {uniform: [0.0, 0.10]}}
      - {kind: servo_delay, magnitude: {uniform: [0.05, 0.4]}}             # s per 60 deg (slew rate)
      - {kind: bldc_delay, magnitude: {uniform: [0.0, 1.0e-4]}}            # s, first-order lag
      - {kind: mass, magnitude: {uniform: [0.0, 0.05]}}
      - {kind: prop_coeffs, magnitude: {uniform: [-0.10, 0.0]}}
      - {kind: inertia, magnitude: {uniform: [0.0, 0.20]}}
      - {kind: gyroscopic, magnitude: {uniform: [0.0, 1.0]}}               # scale of J_r
      - {kind: unmodeled_eccentricity, magnitude: {uniform: [0.0, 0.05]}}  # m
      - {kind: eccentricity_error, magnitude: {uniform: [0.0, 0.20]}}
report:
  table: sensitivity
