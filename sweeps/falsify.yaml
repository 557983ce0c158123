# The worst case inside the uncertainty ranges (mode falsify, docs/searches.md). Hedral with the SMC
# on maneuver 3 at kappa = 8.35; the plant's mass up to +5 % and its k_f, k_m down to -10 %, each
# uniform over its range. Both cost thrust, and the margin falls towards the corner (mass +5 %, k_f
# -10 %), which fails: at this gain the failing set is a triangle of about 3e-5 of the box by a
# linear fit of the margin near the corner (27 flights at kappa = 9), so 4096 Monte Carlo draws
# miss it about 9 times in 10. CMA-ES searches the two quantiles, 16 generations of 64 draws, and
# is reported beside the 4096 Monte Carlo draws. 10 s flights, evaluation window 5-10 s.
name: falsify
description: Worst case of mass and k_f errors for Hedral + SMC at kappa = 8.35, CMA-ES against 4096 Monte Carlo draws.
seed: 0
mode: falsify
falsify:
  budget: 1024          # draws the search flies: 16 generations of 64
  population: 64
  monte_carlo: 4096     # plain Monte Carlo draws beside it
  sigma0: 0.3           # quantile units
sim:
  duration: 10.0
  dt: 1.0e-3
  control_dt: 1.0e-3
  eval_start: 5.0
  initial: reference
pass:                   # as paper_uif.yaml, against the nominal plant at the same kappa
  settle_tol: 1.0
  rms_pos_tol: 0.01
  max_pos_tol: 0.01
  rms_att_tol_deg: 0.5
  max_att_tol_deg: 0.5
grid:
  config: [hedral]
  controller: [smc]
  maneuver: [m3]
  kappa: [8.35]
  perturbations:
    - - {kind: mass, magnitude: {uniform: [0.0, 0.05]}}
      - {kind: prop_coeffs, magnitude: {uniform: [-0.10, 0.0]}}
