"""From user-level settings to what the rollout runs: the static ``Sim`` and the traced
``CellInputs`` (validated; defaults from ``omnijax.defaults``). Setup only: nothing here is
on the hot path.
"""
from __future__ import annotations

import math

import jax.numpy as jnp

from . import configs, control, defaults as D, perturbations, precision, trajectories
from .actuators import default_limits
from .attitude import ATTITUDES
from .params import Params, default_params, validate
from .rollout import BLOCK_STEPS, INITIAL_STATES, CellInputs, Criteria, Sim, span

DTYPES = {"float32": jnp.float32, "float64": jnp.float64}


def make_sim(config, controller, duration=D.DURATION, dt=D.DT, control_dt=D.CONTROL_DT, eval_start=D.EVAL_START,
             disturbance_rate_hz=D.DISTURBANCE_RATE_HZ, max_delay=0, record=False, initial=D.INITIAL,
             allocation=D.ALLOCATION, early_stop=D.EARLY_STOP, attitude=D.ATTITUDE, actuator_dynamics=True,
             sequences=False) -> Sim:
    """Validate the rates (s, Hz) and build the Sim; ``control_dt`` None: ``dt``; ``attitude``
    'euler' | 'so3' (``omnijax.attitude``); ``actuator_dynamics`` False: the cell has no actuator
    lag or rate limit (``perturbations.actuator_dynamics``), so the rollout skips their solution;
    ``sequences``: a kind may draw a disturbance sequence (``perturbations.has_sequences``; False,
    the default: the program holds no sequence code, and ``make_inputs`` refuses such a kind).
    The capacities (``max_delay``, the disturbance sequence) are rounded up to powers of two
    (``capacity``), and every flight has blocks of ``BLOCK_STEPS`` (a shorter one flies one block,
    idle past its end where it stops early), so that flights of other lengths and delays share a program."""
    cfg = configs.get_config(config) if isinstance(config, str) else config
    kind = control.get_controller(controller)
    configs.require_full_rank(cfg, f"the {kind} controller")
    control_dt = dt if control_dt is None else control_dt
    for name, v in (("dt", dt), ("control_dt", control_dt), ("duration", duration)):
        if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
            raise ValueError(f"{name} must be a positive number of seconds, got {v!r}")
    n_sub = round(control_dt / dt)
    if n_sub < 1 or abs(n_sub * dt - control_dt) > 1e-9 * control_dt:
        raise ValueError(f"control_dt = {control_dt} s must be a whole multiple of the plant step dt = {dt} s "
                         f"(the control rate must divide the plant rate)")
    n_steps = round(duration / control_dt)
    if n_steps < 1:
        raise ValueError(f"duration = {duration} s is shorter than one control step ({control_dt} s)")
    if not 0 <= eval_start < duration:
        raise ValueError(f"eval_start = {eval_start} s must lie in [0, duration = {duration} s)")
    if attitude not in ATTITUDES:
        raise ValueError(f"attitude = {attitude!r}: expected one of {list(ATTITUDES)}")
    control.require_attitude(kind, attitude)
    if initial not in INITIAL_STATES:
        raise ValueError(f"initial = {initial!r}: expected one of {list(INITIAL_STATES)}")
    dist_every = max(1, round(1.0 / (disturbance_rate_hz * dt)))
    n_dist = -(-n_steps * n_sub // dist_every)
    return Sim(cfg, kind, float(dt), int(n_sub), int(n_steps), int(round(eval_start / control_dt)), int(dist_every),
               capacity(int(max_delay) + 1) - 1, bool(record), initial, allocation=control.get_allocation(allocation),
               early_stop=bool(early_stop), attitude=attitude, actuator_dynamics=bool(actuator_dynamics),
               block_steps=BLOCK_STEPS,
               n_dist_max=capacity(n_dist, MIN_SEQUENCE) if sequences else 1, sequences=bool(sequences))


MIN_SEQUENCE = 64  # disturbance updates a sequence holds at least (0.64 s at the default 100 Hz)


def capacity(n: int, least: int = 1) -> int:
    """The power of two at or above n (and ``least``): a static length that serves every n up to it."""
    return max(least, 1 << max(0, int(n) - 1).bit_length())


def default_criteria(dtype=jnp.float32, settle_pos=D.SETTLE_POS, settle_att_deg=D.SETTLE_ATT_DEG,
                     diverge_pos=D.DIVERGE_POS, diverge_att_deg=D.DIVERGE_ATT_DEG,
                     min_cos_theta=D.MIN_COS_THETA) -> Criteria:
    """The traced thresholds (m, deg -> rad) of ``rollout.Criteria``."""
    return Criteria(*(precision.array(v, dtype) for v in
                      (settle_pos, math.radians(settle_att_deg), diverge_pos, math.radians(diverge_att_deg),
                       min_cos_theta)))


def make_inputs(sim: Sim, maneuver=D.MANEUVER, params: dict | Params | None = None, gains: dict | None = None,
                perturbations_spec=None, omega_max=D.OMEGA_MAX, angle_max_deg=D.ANGLE_MAX_DEG,
                criteria: dict | None = None, dtype=jnp.float32) -> CellInputs:
    """Traced inputs of one cell from user-level settings (validated)."""
    if jnp.dtype(dtype) == jnp.float64:
        precision.require_x64("a float64 cell")
    if not sim.sequences and perturbations.has_sequences(perturbations_spec or []):
        raise ValueError("perturbations: a kind that draws a disturbance sequence (random_disturbance, "
                         "dryden_turbulence or a registered disturbance kind) needs a Sim made with "
                         "sequences=True (setup.make_sim)")
    if isinstance(params, Params):
        validate(params)
        nominal = Params(*(precision.array(x, dtype) for x in params))
    else:
        nominal = default_params(dtype, **(params or {}))
    traj = trajectories.Trajectory(*(precision.array(a, dtype) for a in trajectories.get_maneuver(maneuver)))
    return CellInputs(
        nominal=nominal,
        gains=control.make_gains(sim.controller, gains, dtype),
        traj=traj,
        pert=perturbations.build(perturbations_spec or [], dtype),
        limits=default_limits(sim.cfg, omega_max, angle_max_deg, dtype),
        crit=default_criteria(dtype, **(criteria or {})),
        barrier=precision.array(True, bool),
        span=span(sim, dtype),
    )
