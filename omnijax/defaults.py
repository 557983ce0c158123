"""Every user-level default, once: the sweep schema, ``omnijax simulate``, the engine, the setup
functions and the feasibility maps read this table (a signature default of None means "from
here"). Units in the comments; the sweep file's keys are documented in ``sweeps/README.md``.

``EVAL_START`` is 5 s: the evaluation window of the tracking metrics opens once the start-up
transient has died out (the designed SMC settles in about 1.5 s on maneuver 3, and the pass
criterion allows +1 s more), which keeps the RMS errors a statement about tracking rather than
about the start. The sweep schema, the engine and ``omnijax simulate`` always used 5 s, so the
shipped sweeps and the README's commands are unchanged; ``make_sim`` used 0 s, and its callers
that want the whole flight now say ``eval_start=0.0``. ``omnijax simulate`` still halves it for
flights of 10 s or less (``min(eval_start, duration / 2)``).
"""
from __future__ import annotations

# --- sim: time settings, static per compiled rollout ---
DURATION = 20.0  # s, length of each flight
DT = 1e-3  # s, plant (RK4) step
CONTROL_DT = None  # s, control period, a whole multiple of DT; None: DT (one control update per plant step)
EVAL_START = 5.0  # s, start of the evaluation window of the tracking metrics (module docstring)
DISTURBANCE_RATE_HZ = 100.0  # Hz, redraw rate of the random disturbance
DTYPE = "float32"  # 'float32' | 'float64'
INITIAL = "reference"  # 'reference': start on x_d(0), x_d'(0); 'rest': at x_d(0), at rest
ALLOCATION = "min_norm"  # 'min_norm' (the paper's G_b^+ w) | 'bounded' | 'bounded_rate'
EARLY_STOP = True  # a draw stops once its outcome is decided (rollout's module docstring)
ATTITUDE = "euler"  # 'euler' (the paper's Z-Y-X angles, singular at theta = +-90 deg) | 'so3' (unit quaternion)
SIM = dict(duration=DURATION, dt=DT, control_dt=CONTROL_DT, eval_start=EVAL_START,
           disturbance_rate_hz=DISTURBANCE_RATE_HZ, dtype=DTYPE, initial=INITIAL, allocation=ALLOCATION,
           attitude=ATTITUDE)

# --- limits: actuator bounds (None: unbounded) ---
OMEGA_MAX = 1500.0  # rad/s, rotor speed bound, omega in [0, OMEGA_MAX]
ANGLE_MAX_DEG = 90.0  # deg, servo angle bound, |angle| <= ANGLE_MAX_DEG
LIMITS = dict(omega_max=OMEGA_MAX, angle_max_deg=ANGLE_MAX_DEG)

# --- criteria: settling bands and failure thresholds ---
SETTLE_POS = 0.01  # m, settling band on |p - p_d|
SETTLE_ATT_DEG = 0.5  # deg, settling band on |o - o_d|
DIVERGE_POS = 5.0  # m, a draw beyond this position error is 'diverged'
DIVERGE_ATT_DEG = 90.0  # deg, a draw beyond this attitude error is 'diverged'
MIN_COS_THETA = 1e-2  # below this |cos theta| the Euler kinematics are singular ('singular_attitude')
CRITERIA = dict(settle_pos=SETTLE_POS, settle_att_deg=SETTLE_ATT_DEG, diverge_pos=DIVERGE_POS,
                diverge_att_deg=DIVERGE_ATT_DEG, min_cos_theta=MIN_COS_THETA)

# --- pass: when a run closely matches the baseline (bisect.PassCriterion's docstring says why) ---
PASS = dict(settle_tol=1.0,  # s, settling_time <= baseline + this
            rms_pos_tol=0.01,  # m, RMS position error over the evaluation window
            max_pos_tol=0.01,  # m, peak position error
            rms_att_tol_deg=0.5,  # deg
            max_att_tol_deg=0.5,  # deg
            max_chatter_omega=None,  # rad/s per s (total variation), absolute; None: not checked
            max_chatter_beta=None,  # deg per s, absolute
            max_sat_omega_frac=None,  # fraction of plant steps with a rotor speed clamped, absolute
            max_sat_angle_frac=None)  # fraction of plant steps with a servo angle clamped, absolute

# --- bisect: the gain search ---
KAPPA = 1.0  # scale of the SMC's robust gain k (simulate mode; sensitivity mode: the designed kappa_o)
BISECT = dict(kappa_o=1.0,  # the designed gain scale: the search starts there, UIF >= 1
              kappa_hi=100.0,  # top of the bracket
              iterations=8,  # the resolution of this many bisection steps (the root finder's target)
              scan_points=5,  # points of the geometric bracket scan
              reading="scalar",  # 'scalar': one kappa; 'vector': [kappa_t, kappa_r]
              criterion_draws=128,  # draws of the criterion-sensitivity searches (half, double); 0: none
              holdout=True,  # check the certificate on a held-out batch of as many draws
              beta=1e-6)  # confidence parameter of the certificate

# --- falsify: the worst case by CMA-ES ---
FALSIFY = dict(budget=1024,  # draws the search flies
               monte_carlo=1024,  # plain Monte Carlo draws flown beside it (the comparison)
               population=64,  # CMA-ES candidates per generation: one runner call
               sigma0=0.3)  # CMA-ES initial step size, in quantile units (the search box is [0, 1]^D)

# --- tune: robust gains ---
TUNE = dict(kappa_o=1.0,  # the designed gain scale: the baseline (the nominal plant) flies there; bottom of the box
            kappa_hi=100.0,  # top of the box of kappa_t and kappa_r
            train=256,  # training draws every candidate flies (draws 0..train-1)
            holdout=512,  # held-out draws of the certificate (draws train..train+holdout-1)
            population=8,  # candidates per runner call: the scalar scan's points, CMA-ES's population
            scan_rounds=3,  # rounds of the scalar scan (kappa_t = kappa_r), each narrowing its bracket
            generations=8,  # CMA-ES generations over (log kappa_t, log kappa_r)
            sigma0=0.15,  # CMA-ES initial step size, in units of the box's log width
            epsilon=0.0,  # the training batch may fail this fraction of its draws
            margin=0.0,  # a training draw counts as passing only with this margin (fraction of its tolerance) left
            confidence=0.95)  # one-sided Clopper-Pearson level of the certified pass fraction

# --- sensitivity: Saltelli design and Sobol' indices ---
SENSITIVITY = dict(samples=1024,  # N, base samples (a power of 2): N (D + 2) rows for D factors
                   draw=0,  # the draw whose key fixes signs and per-actuator structure
                   bootstrap=1000,  # bootstrap resamples of the indices
                   confidence=0.95)  # level of their intervals

# --- a cell's axes, and a sweep's top-level settings ---
CONFIG = "hedral"  # configuration of ``omnijax simulate`` (a sweep lists its own)
CONTROLLER = "smc"
MANEUVER = "m3"
AXES = dict(controller=CONTROLLER, maneuver=MANEUVER, params={}, perturbations=[], gains={}, kappa=KAPPA)
SEED = 0
DRAWS = 1  # Monte Carlo draws per cell
CHUNK = 256  # draws per part file
MODE = "simulate"
