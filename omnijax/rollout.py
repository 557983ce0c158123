"""One draw's closed loop as a ``lax.scan`` (the hot path), vmapped over draws.

Per control step, as named pure stages: reference (``trajectories.reference``) -> errors
(``errors_stage``) -> controller on the nominal model and allocation (``control_stage``) ->
control-step metrics (``control_metrics_stage``) -> n_sub plant steps of [delay line and the
actuators' exact solution at the RK4 stage times (``actuator_stage``) -> RK4 of the true plant
with the body wrench, the full gyroscopic reaction, external torques and disturbances at each
stage (``plant_stage``, which calls ``plant``: one physics path) -> power and saturation
(``plant_metrics_stage``)] -> failure checks (``failure_stage``). A draw that diverges, reaches theta = +-90 deg or
goes non-finite is frozen and flagged (with ``attitude: so3`` the state holds a unit quaternion
and no attitude is singular: ``omnijax.attitude``); the others in its batch are unaffected. Nothing in the
step branches on Python values, calls autodiff or LAPACK.

The time loop runs in blocks of ``BLOCK_STEPS`` control steps (a ``lax.while_loop`` over blocks,
each a ``lax.scan``): a draw stops at the end of a block once its outcome is decided, i.e. it has
failed (status not ok: its carry is frozen from then on anyway, so nothing changes), or a lower
bound on one of its ``metrics.DECIDABLE`` columns already exceeds the caller's upper bound
(``bounds``: the pass criterion of a bisection probe; those draws fail the criterion, and their
other columns are left unfinished). Under ``vmap`` a loop runs every lane while any lane is
undecided, so the runner's ``rollout_batch`` compacts: once at most half (then a quarter) of a
device's draws are undecided, it gathers them into a batch of that size and flies only those on.
A bisection probe whose draws mostly stop early then costs about what its undecided draws cost.

The step runs inside ``fusion.barrier(cell.barrier)``: the values its fusions share (the Euler
angles' trig per RK4 stage, each stage's derivative, the servo axes, the inverse map, the actuator
stage values, the reference pose that every draw shares) are computed once (``fusion.kept``);
``barrier=None`` gives the same rows, slower.

One draw's loop is built from named pieces: ``prepare`` (its ``Lane`` of constants and initial
``Carry``), ``run_block``, ``undecided`` and ``finish``.
"""
from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from . import (
    actuators,
    attitude as A,
    backend,
    configs,
    control,
    defaults as D,
    frames,
    fusion,
    metrics,
    perturbations,
    plant,
    precision,
    trajectories,
)
from .configs import Configuration
from .integrate import rk4_step_inputs, simpson
from .params import Params


class Sim(NamedTuple):
    """The flight's settings. What changes the program's structure is static (airframe, controller,
    allocation, attitude, recording, whether a control step holds one plant step or several, the
    block length ``block_steps``, the capacities ``n_dist_max`` and ``max_delay``); the numbers ``Span`` holds (step
    counts, the window, the disturbance rate, the step sizes, the plant steps per control step) are
    traced from ``CellInputs.span``: ``structure(sim)`` is the key a compiled rollout is kept on, so
    another duration or step size flies the same program."""

    cfg: Configuration
    controller: str  # 'smc' | 'pid'
    dt: float  # s, plant (RK4) step
    n_sub: int  # plant steps per control step (zero-order hold; ``structure``: 1, or 0 for several, counted by Span)
    n_steps: int  # control steps
    eval_start: int  # first control step of the evaluation window
    dist_every: int  # plant steps per update of the random disturbance
    max_delay: int  # length of the transport-delay line, plant steps
    record: bool = False  # also return the time series
    initial: str = D.INITIAL  # 'reference': start on x_d(0), x_d'(0); 'rest': at x_d(0) with zero velocity
    allocation: str = D.ALLOCATION  # 'min_norm' | 'bounded' | 'bounded_rate' (control.ALLOCATIONS): a mode, static
    early_stop: bool = D.EARLY_STOP  # stop decided draws (module docstring); False: every draw flies the whole flight
    attitude: str = D.ATTITUDE  # 'euler' (the paper's Z-Y-X angles) | 'so3' (unit quaternion): ``omnijax.attitude``
    actuator_dynamics: bool = True  # False: no lag or rate limit in the cell, the actuators pass through (faster)
    block_steps: int = 250  # control steps per block of the time loop (``blocks``; ``BLOCK_STEPS`` at most)
    n_dist_max: int = 0  # capacity of the disturbance sequence (>= n_dist; 0: n_dist), values
    sequences: bool = True  # False: no kind of the cell draws a disturbance sequence, none is built (faster compile)

    @property
    def dt_c(self):
        return self.dt * self.n_sub

    @property
    def duration(self):
        return self.n_steps * self.dt_c

    @property
    def n_dist(self):
        return -(-self.n_steps * self.n_sub // self.dist_every)


class Criteria(NamedTuple):
    """Traced thresholds used inside the loop."""

    settle_pos: jnp.ndarray  # m, settling band on |p - p_d|
    settle_att: jnp.ndarray  # rad, settling band on the attitude error (|o - o_d|; so3: the rotation angle)
    diverge_pos: jnp.ndarray  # m, error beyond which a draw is flagged diverged
    diverge_att: jnp.ndarray  # rad
    min_cos_theta: jnp.ndarray  # below this |cos theta| the Euler kinematics are singular


class Span(NamedTuple):
    """The flight's numbers, traced (``CellInputs.span``): changing one compiles nothing. The floats
    are computed on the host in float64 (``span``), as the constants they replace were."""

    n_steps: jnp.ndarray  # int32, control steps
    eval_start: jnp.ndarray  # int32, first control step of the evaluation window
    dist_every: jnp.ndarray  # int32, plant steps per update of the random disturbance
    n_sub: jnp.ndarray  # int32, plant steps per control step
    duration: jnp.ndarray  # s, n_steps dt_c
    window: jnp.ndarray  # s, length of the evaluation window
    dist_dt: jnp.ndarray  # s, dt dist_every
    dt: jnp.ndarray  # s, plant (RK4) step
    dt_c: jnp.ndarray  # s, control period, dt n_sub


def span(sim: Sim, dtype=None) -> Span:
    """The numbers of ``sim`` (Python scalars; arrays of ``dtype`` for the floats and int32 for the
    counts where ``dtype`` is given, as ``setup.make_inputs`` puts them in the cell)."""
    vals = Span(sim.n_steps, sim.eval_start, sim.dist_every, sim.n_sub, sim.duration,
                (sim.n_steps - sim.eval_start) * sim.dt_c, sim.dt * sim.dist_every, sim.dt, sim.dt_c)
    if dtype is None:
        return vals
    return Span(*(precision.array(v, np.int32) for v in vals[:4]), *(precision.array(v, dtype) for v in vals[4:]))


def structure(sim: Sim) -> Sim:
    """The static part of ``sim``, on which compiled rollouts are kept: its ``Span`` numbers zeroed
    (they come from the cell), ``n_sub`` kept only as one plant step per control step or several
    (0: a loop of traced length). A recording Sim keeps them (the series' length is a shape)."""
    if sim.record:
        return sim
    return sim._replace(n_steps=0, eval_start=0, dist_every=0, dt=0.0, n_dist_max=seq_len(sim),
                        n_sub=1 if sim.n_sub == 1 else 0)


def recording(sim: Sim) -> Sim:
    """The static part of a recorded flight flown piece by piece (``record_blocks``): ``structure``'s,
    recording kept. The pieces' length is static, the flight's is not, so another duration or step
    size records with the same programs."""
    return structure(sim._replace(record=False))._replace(record=True)


def seq_len(sim: Sim) -> int:
    """Length of the disturbance sequence a draw carries (static): ``n_dist_max``, or n_dist."""
    return sim.n_dist_max or sim.n_dist


class CellInputs(NamedTuple):
    """Traced per-cell inputs shared by all draws of the cell."""

    nominal: Params
    gains: NamedTuple
    traj: trajectories.Trajectory
    pert: perturbations.PerturbationSet
    limits: tuple  # (lo (nu,), hi (nu,)) actuator bounds
    crit: Criteria
    barrier: jnp.ndarray = True  # bool, traced, true: the fusion barriers' predicate (``omnijax.fusion``; None: none)
    span: Span | None = None  # the flight's numbers (None: the Sim's own, as constants)


INITIAL_STATES = ("reference", "rest")
BLOCK_STEPS = 250  # control steps per block of the time loop: a decided draw stops at most this late
DECIDE_MARGIN = 1e-5  # relative: a lower bound must exceed its upper bound by this much (round-off of the two paths)
# rollout_batch compacts batches of at least this many draws per device. Each window is one more copy
# of the block loop to compile: measured (benchmarks/lab/compaction.py, 15 s flights, 2-core EPYC,
# 2026-12-24), the two windows cost 6 s of compile at 32 lanes per device, 7.5 s at 64 and 8 s at
# 128, and save 0.06-0.10, 0.06-0.12 and 0.11-0.18 s per call: below 128 lanes they pay only after
# 60-120 calls of the program, so small calls (a falsify generation of 64 draws, most tests) fly one copy.
COMPACT_MIN_BATCH = 128


def numbers(sim: Sim, cell: CellInputs) -> Span:
    """The flight's numbers: the cell's traced ``span``, or the Sim's own (constants). One plant
    step per control step stays a constant (``structure``)."""
    sp = span(sim) if cell.span is None else cell.span
    return sp._replace(n_sub=1) if sim.n_sub == 1 else sp


def disturbance(sim: Sim, sp: Span, draw: perturbations.Draw, j):
    """a_d (6,) at plant step j (eq. cd): constant part plus the sequence (winds, gusts), held for
    ``dist_every`` steps."""
    seq = draw.a_seq[jnp.minimum(j // sp.dist_every, seq_len(sim) - 1)]
    return draw.a_const + jnp.concatenate([seq, jnp.zeros(3, seq.dtype)])


def gain_scale(kappa, dtype):
    """(6,) scale of the SMC's robust gain k: kappa (all six) or [kappa_t, kappa_r] (translational,
    rotational: the paper's vector reading)."""
    kappa = jnp.asarray(kappa, dtype)
    if kappa.ndim == 0:
        return jnp.full(6, kappa)
    return jnp.concatenate([jnp.full(3, kappa[0]), jnp.full(3, kappa[1])])


class Carry(NamedTuple):
    x: tuple  # the state's components (12; 13 on SO(3)), each its own array: under vmap (B,) arrays, not the
    #           columns of a (B, 12) carry that every step would restack and read strided (``state``)
    cstate: jnp.ndarray
    act: actuators.ActuatorState
    u_prev: jnp.ndarray  # last command (chattering)
    h_last: tuple  # rotor momentum at the end of the last plant step (three components, body axes)
    saturated: jnp.ndarray  # bool: an actuator was clamped during the last control period
    acc: metrics.Acc
    status: jnp.ndarray  # int32
    fail_time: jnp.ndarray


class Stages(NamedTuple):
    """The actuator output over one plant step, at the RK4 stage times 0, dt/2, dt."""

    u: tuple  # (u_0, u_h, u_1), each (nu,) or (held) one scalar per channel (u_0: Simpson-exact, ``actuators.stages``)
    u_dot: tuple  # their rates (rotor accelerations, servo rates)
    sat: tuple  # clamped at any stage, per channel ((nu,) or a tuple)
    u_start: tuple  # the value just after the step's start (a lag-free channel has jumped)
    held: bool = False  # static: one value over the whole step (no lag, no rate limit), actuation computed once


# The stages of one control step, in the order the rollout calls them: reference
# (``trajectories.reference``), errors, control, control-step metrics, then per plant step
# actuators -> plant -> plant-step metrics, then the failure checks. Each is pure.

def state(c: Carry):
    """The state vector x of the carry (its components stacked: what the controller, the errors, the
    failure checks and the recorded series read; XLA reads a component of it from the component)."""
    return jnp.stack(c.x)


def components(x) -> tuple:
    """The components of a state vector x, as ``Carry.x`` holds them (``state`` stacks them back)."""
    return tuple(x[i] for i in range(x.shape[0]))


def errors_stage(x, pose, attitude=D.ATTITUDE):
    """(|p - p_d|, attitude error) of state x against the pose (``attitude.errors``)."""
    return A.errors(attitude, x, pose)


def control_stage(sim: Sim, model, c: Carry, ref, dt_c):
    """The controller on the measured state and the allocation: (cstate, u_cmd, activity)."""
    return control.step_limited(sim.cfg, sim.controller, model, c.cstate, state(c), ref, dt_c, c.saturated,
                                sim.allocation, c.u_prev, sim.attitude)


def control_metrics_stage(acc: metrics.Acc, k, t, dt_c, in_win, alive, e_p, e_o, out_band, u_cmd, u_prev, lim,
                          step: metrics.Step) -> metrics.Acc:
    """One control step's contributions: squared errors (window and flown), peaks, the command's
    total variation, the settling time, allocation activity and the registered metrics."""
    f = acc.n_eval.dtype
    wf, wa = in_win.astype(f), alive.astype(f)
    acc = metrics.add(metrics.fold(acc, k % metrics.BLOCK == 0), pos_sq=wf * e_p**2, att_sq=wf * e_o**2,
                      pos_sq_all=wa * e_p**2, att_sq_all=wa * e_o**2, tv=wf * jnp.abs(u_cmd - u_prev))
    acc = acc._replace(
        pos_max=jnp.maximum(acc.pos_max, wf * e_p), att_max=jnp.maximum(acc.att_max, wf * e_o),
        n_eval=acc.n_eval + wf, n_all=acc.n_all + wa,
        last_out=jnp.where(out_band & alive, t + dt_c, acc.last_out))
    acc = metrics.count_limits(acc, wa, lim.range, lim.rate)
    return metrics.accumulate(acc, step)


def actuator_stage(a: actuators.ActuatorParams, a_ch: tuple, lag, s: actuators.ActuatorState, u_cmd, dt,
                   dynamics=True):
    """Delay line, then the lag's exact solution at the RK4 stage times, error and clamp:
    (new actuator state, Stages). With ``dynamics`` (the cell may have a lag or a rate limit), the
    lag on (nu,) arrays, kept (``actuators.stages``, with ``lag`` the draw's ``actuators.Lag``).
    ``dynamics`` False (static: the cell has no lag and no rate limit,
    ``perturbations.actuator_dynamics``): the lag is the identity, so the delayed command itself is
    held over the step with zero rate, one scalar per channel (``a_ch`` is ``a`` per channel,
    ``actuators.channels``; ``lag`` None, and ``a_ch`` None with dynamics); the full solution gives
    the same values to round-off, at about a third of the step's cost; the lag's state then stays
    as it started."""
    buf, target = actuators.delayed(a, s, u_cmd)
    if not dynamics:
        u, u_dot, sat = zip(*(actuators.applied(ai, c, jnp.zeros_like(c))
                              for ai, c in zip(a_ch, actuators.channels(target))))
        return actuators.ActuatorState(s.y, buf), Stages((u, u, u), (u_dot, u_dot, u_dot), sat, u, held=True)
    y, u, u_dot, sat, u_start = actuators.stages(a, lag, s.y, target, dt)
    return actuators.ActuatorState(y, buf), Stages(u, u_dot, sat, u_start)


def plant_stage(cfg: Configuration, p: Params, Gb, x, st: Stages, h_last, a_d, M_d, dt, attitude=D.ATTITUDE):
    """One RK4 step of the true plant (eqs. positioneq, orient dyn, dyn disturb): (x after the
    step, rotor momentum h at its end). First the momentum exchange of an actuator jump
    (``plant.momentum_exchange``: h_last, the momentum at the end of the last step, to h at the
    step's start), then the body with the wrench, the full gyroscopic reaction and the
    disturbances of ``plant.state_derivative_actuated``; what the actuators do at the three stage
    times does not depend on the body's state. On SO(3) the same physics on the quaternion state,
    renormalised after the step (``attitude``). ``x``: the state's components (``Carry.x``), and so
    the state after the step."""
    if st.held:
        act0 = act_h = act1 = plant.actuation(cfg, p, Gb, st.u[0], st.u_dot[0])
        h_start = act0[1]  # u_start is u_0
    else:
        act0, act_h, act1 = (plant.actuation(cfg, p, Gb, u, ud) for u, ud in zip(st.u, st.u_dot))
        h_start = plant.rotor_momentum3(cfg, p, st.u_start)
    dh = tuple(a - b for a, b in zip(h_start, h_last))
    if attitude != "euler":
        x = A.exchange(attitude)(p, jnp.stack(x), dh)
        f = A.derivative(attitude)
        x = A.project(attitude, rk4_step_inputs(lambda xx, act: fusion.kept(f, p, xx, act, a_d, M_d), x, dt,
                                                act0, act_h, act1))
        return components(x), act1[1]
    # On the state's twelve components: (B,) arrays under vmap, no strided columns.
    # The exchange leaves the angles alone: their trig serves it and the first stage.
    tr = frames.trig(x[3:6])
    x = x[:9] + plant.jump_rates(p, tr, x[9:12], dh)

    def f(xx, act, o=None):  # o: the angles xx[3:6] or their Trig
        p_dd, o_dd = fusion.kept(plant.body_accelerations, p, xx[3:6] if o is None else o, xx[9:12], act, a_d, M_d)
        return xx[6:12] + p_dd + o_dd

    return rk4_step_inputs(f, x, dt, act0, act_h, act1, k1=f(x, act0, tr)), act1[1]


def plant_metrics_stage(cfg: Configuration, acc: metrics.Acc, st: Stages, dt) -> metrics.Acc:
    """One plant step's contributions: the power integral (Simpson on the stage values, eq. PCF)
    and the saturation counts."""
    f = acc.n_plant.dtype
    power = (metrics.pcf_integrand(jnp.stack(u[cfg.omega])) for u in st.u)
    acc = metrics.add(acc, power=simpson(*power, dt))
    sat = jnp.stack(st.sat)
    return acc._replace(sat_omega=acc.sat_omega + jnp.any(sat[cfg.omega]).astype(f),
                        sat_angle=acc.sat_angle + jnp.any(sat[cfg.servos]).astype(f), n_plant=acc.n_plant + 1)


def failure_stage(crit: Criteria, singular_before, x, pose, u_cmd, alive, status_before, attitude=D.ATTITUDE):
    """The status after a control step: singular attitude (either end of the step; Euler only),
    non-finite, diverged, or ok; a draw that had already failed keeps its status. ``singular_before``:
    whether the state at the step's start is singular. Only the initial state can be (``Lane``):
    a step that ends singular fails, and a failed draw keeps its last good state."""
    err_p, err_o = errors_stage(x, pose, attitude)
    singular = singular_before | A.singular(attitude, crit.min_cos_theta, x)
    finite = jnp.all(jnp.isfinite(x)) & jnp.all(jnp.isfinite(u_cmd))
    diverged = (err_p > crit.diverge_pos) | (err_o > crit.diverge_att)
    status = jnp.where(singular, metrics.SINGULAR, jnp.where(~finite, metrics.NONFINITE,
                       jnp.where(diverged, metrics.DIVERGED, metrics.OK))).astype(jnp.int32)
    return jnp.where(alive, status, status_before)


class Lane(NamedTuple):
    """One draw's constants over its flight: what its time loop reads besides the carry."""

    draw: perturbations.Draw
    model: control.ControlModel  # the controller's nominal model, with the kappa-scaled gains
    Gb_true: tuple  # the true plant's G_b (6, nv): ``configs.G_b_entries`` (None where zero for all draws)
    act: tuple | None  # draw.act per channel (``actuators.channels``), for the held actuators (None: a lag)
    lag: actuators.Lag | None  # the lag's constants over a plant step (``actuators.lag_constants``; None: held)
    limit: jnp.ndarray  # (len(metrics.DECIDABLE),) the draw stops once a lower bound exceeds this (inf: never)
    singular0: jnp.ndarray  # bool: the initial state's attitude is singular (the draw fails at its first step)


def prepare(sim: Sim, cell: CellInputs, kappa, key, quantiles=None, bounds=None):
    """(Lane, initial Carry, sampled values dict) of one draw (``rollout``'s arguments)."""
    cfg, nu, f = sim.cfg, sim.cfg.nv, cell.nominal.m.dtype
    sp = numbers(sim, cell)
    dt_c = jnp.asarray(sp.dt_c, f)
    draw, sampled = perturbations.sample(cell.pert, cell.nominal, cell.limits, key, nu, sp.dt, seq_len(sim),
                                         sp.dist_dt, quantiles, cfg.n_rotors,
                                         (sp.n_steps * sp.n_sub + sp.dist_every - 1) // sp.dist_every,
                                         sim.sequences)
    rg = control.robust_gain(sim.controller)  # the gain kappa scales (None: kappa does nothing)
    gains = cell.gains if rg is None else cell.gains._replace(**{rg: getattr(cell.gains, rg) * gain_scale(kappa, f)})
    # The allocation knows the actuator ranges and the actuators' rate limits over one control period.
    model = control.control_model(cfg, draw.nominal, gains, cell.limits, draw.act.rate * dt_c)
    ctrl = control.CONTROLLERS[sim.controller]

    ref0 = trajectories.reference(cell.traj, jnp.zeros((), f))
    if sim.initial == "rest":
        ref0 = (ref0[0], jnp.zeros(6, f), jnp.zeros(6, f))
    x0 = A.initial_state(sim.attitude, ref0[0], ref0[1])
    # Actuators start at the command that holds x0 (the nominal model's, on the reference at t = 0).
    alloc0 = "bounded" if sim.allocation == "bounded_rate" else sim.allocation  # no previous command yet
    _, u0 = control.step(cfg, sim.controller, model, ctrl.init(model), x0, ref0, dt_c, jnp.bool_(False), alloc0,
                         attitude=sim.attitude)
    act0 = actuators.init(draw.act, u0, sim.max_delay)
    h_last0 = plant.rotor_momentum3(cfg, draw.plant, actuators.applied(draw.act, u0, jnp.zeros_like(u0))[0])
    carry = Carry(components(x0), ctrl.init(model), act0, u0, h_last0, jnp.bool_(False),
                  metrics.acc_init(nu, f), jnp.int32(metrics.OK), jnp.asarray(jnp.inf, f))
    bounds = jnp.full(len(metrics.DECIDABLE), jnp.inf, f) if bounds is None else jnp.asarray(bounds, f)
    Gb = configs.G_b_entries(cfg, draw.plant)
    # The actuators' constants for the path the cell takes (``actuator_stage``): the lag's, or per channel.
    lag = actuators.lag_constants(draw.act, jnp.asarray(sp.dt, f)) if sim.actuator_dynamics else None
    act_ch = None if sim.actuator_dynamics else actuators.channels(draw.act)
    lane = Lane(draw, model, Gb, act_ch, lag, bounds + DECIDE_MARGIN * jnp.abs(bounds),
                A.singular(sim.attitude, cell.crit.min_cos_theta, x0))
    return lane, carry, sampled


def control_step(sim: Sim, cell: CellInputs, lane: Lane, c: Carry, k):
    """One control step k of one draw: (next Carry, time-series sample or None)."""
    cfg, f, draw, crit, sp = sim.cfg, cell.nominal.m.dtype, lane.draw, cell.crit, numbers(sim, cell)
    dt, dt_c = jnp.asarray(sp.dt, f), jnp.asarray(sp.dt_c, f)

    def plant_step(state, j):
        x, act, acc, u_cmd, h_last, sat_any = state
        act, st = actuator_stage(draw.act, lane.act, lane.lag, act, u_cmd, dt, sim.actuator_dynamics)
        x, h_last = plant_stage(cfg, draw.plant, lane.Gb_true, x, st, h_last, disturbance(sim, sp, draw, j), draw.M_d,
                                dt, sim.attitude)
        acc = plant_metrics_stage(cfg, acc, st, dt)
        return (x, act, acc, u_cmd, h_last, sat_any | jnp.any(jnp.stack(st.sat))), (
            jnp.stack(st.u[2]) if sim.record else None)

    t = k.astype(f) * dt_c
    ref = fusion.kept(trajectories.reference, cell.traj, t)  # shared by the draws: once per step, not per lane
    # A step past the flight (the last block's tail, ``run_block``) is one in which no draw is
    # alive: the carry is kept as it was, by the same select that freezes a failed draw.
    alive = (c.status == metrics.OK) & (k < sp.n_steps)
    x_vec = state(c)
    e_p, e_o = errors_stage(x_vec, ref[0], sim.attitude)
    in_win = (k >= sp.eval_start) & alive
    out_band = (e_p > crit.settle_pos) | (e_o > crit.settle_att)
    cstate, u_cmd, lim = control_stage(sim, lane.model, c, ref, dt_c)
    step = metrics.Step(t, x_vec, ref[0], u_cmd, alive.astype(f), in_win.astype(f), dt_c)
    acc = control_metrics_stage(c.acc, k, t, dt_c, in_win, alive, e_p, e_o, out_band, u_cmd, c.u_prev, lim, step)
    plant0 = (c.x, c.act, acc, u_cmd, c.h_last, jnp.bool_(False))
    if sim.n_sub == 1:
        (x, act, acc, _, h_last, sat), u_app = jax.lax.scan(plant_step, plant0, k * sim.n_sub + jnp.arange(1))
    else:  # a loop of traced length: the plant steps per control step are a number (``structure``)
        def sub(i, s):
            state, u = plant_step(s[0], k * sp.n_sub + i)
            return state, (s[1] if u is None else u[None])

        (x, act, acc, _, h_last, sat), u_app = jax.lax.fori_loop(
            0, sp.n_sub, sub, (plant0, jnp.zeros((1, cfg.nv), f) if sim.record else None))
    # A failed draw keeps its last good state and metrics.
    status = failure_stage(crit, lane.singular0 & (k == 0), jnp.stack(x), ref[0], u_cmd, alive, c.status,
                           sim.attitude)
    keep = alive & (status == metrics.OK)
    new = (x, cstate, act, u_cmd, h_last, sat, acc)
    kept = jax.tree.map(lambda a, b: jnp.where(keep, a, b), new, tuple(c[:7]))
    nxt = Carry(*kept, status, jnp.where(alive & (status != metrics.OK), t + dt_c, c.fail_time))
    series = (t, x_vec, ref[0], u_cmd, u_app[-1]) if sim.record else None
    return nxt, series


def blocks(sim: Sim, n_steps):
    """(control steps per block, number of blocks) of the time loop: blocks of ``sim.block_steps``
    (static: ``setup.make_sim`` takes ``BLOCK_STEPS`` for every flight), as many as cover ``n_steps``
    (traced or not); the last block stops at the flight's end (``run_block``)."""
    b = sim.block_steps
    return b, (n_steps + b - 1) // b


def run_block(sim: Sim, cell: CellInputs, lane: Lane, c: Carry, b, whole: bool = False):
    """Control steps of block b: (Carry, series). It stops at the flight's last step (a loop of
    traced length, no tail of idle steps) where ``b`` is the same for every draw of a batch (the
    callers' loops over blocks but ``fly``'s while loop, whose count vmap batches: a loop bound
    that differs per lane is a loop that selects every lane's carry at every step). ``whole``
    (static), and for a recording Sim (the series has its static length): a scan of the whole
    block, whose steps past the flight change nothing (``control_step``)."""
    block = sim.block_steps
    if sim.record or whole:
        return jax.lax.scan(lambda c, k: control_step(sim, cell, lane, c, k), c, b * block + jnp.arange(block))
    end = jnp.minimum((b + 1) * block, numbers(sim, cell).n_steps)
    return jax.lax.fori_loop(b * block, end, lambda k, c: control_step(sim, cell, lane, c, k)[0], c), None


def undecided(sim: Sim, cell: CellInputs, lane: Lane, c: Carry, b):
    """Whether the draw runs block b: the flight is not over, it has not failed, and no lower bound
    on a ``metrics.DECIDABLE`` column has passed its limit."""
    sp = numbers(sim, cell)
    low = metrics.lower_bounds(c.acc, cell.nominal, sp.duration, sp.window, sp.n_steps - sp.eval_start,
                               sp.n_steps * sp.n_sub, sim.cfg.n_rotors)
    return (b < blocks(sim, sp.n_steps)[1]) & (c.status == metrics.OK) & ~jnp.any(low > lane.limit)


def finish(sim: Sim, cell: CellInputs, final: Carry, kappa):
    """The metrics dict of one draw from its final carry (``metrics.finish``), with status and kappa."""
    f = cell.nominal.m.dtype
    sp = numbers(sim, cell)
    out = metrics.finish(final.acc, cell.nominal, sp.duration, sp.window, final.status, final.fail_time,
                         sim.cfg.n_rotors)
    kap = jnp.asarray(kappa, f)
    out.update(status=final.status, **({"kappa": kap} if kap.ndim == 0 else {"kappa_t": kap[0], "kappa_r": kap[1]}))
    return out


def rollout(sim: Sim, cell: CellInputs, kappa, key, quantiles=None, bounds=None):
    """One draw: (metrics dict, sampled values dict[, time series]). ``kappa`` (scalar or
    [kappa_t, kappa_r]) scales the controller's robust gain; ``quantiles`` (K,) fixes magnitudes
    (NaN: random); ``bounds`` (len(metrics.DECIDABLE),) upper bounds past which the draw may stop
    (module docstring; None or inf: it stops only when it has failed)."""
    with fusion.barrier(cell.barrier):
        lane, carry, sampled = prepare(sim, cell, kappa, key, quantiles, bounds)
        out = fly(sim, cell, lane, carry, kappa)
    return (out[0], sampled, out[1]) if sim.record else (out[0], sampled)


def fly(sim: Sim, cell: CellInputs, lane: Lane, carry: Carry, kappa):
    """One prepared draw's time loop and metrics: (metrics dict, time series or None). Early
    stopping (``sim.early_stop``): a ``while_loop`` over the blocks while the draw is ``undecided``;
    otherwise every block; recording: a scan over the blocks (static count) that keeps the series."""
    sp = numbers(sim, cell)
    series = None
    if sim.record:
        final, series = jax.lax.scan(lambda c, b: run_block(sim, cell, lane, c, b), carry,
                                     jnp.arange(blocks(sim, sim.n_steps)[1]))
        series = jax.tree.map(lambda a: a.reshape((-1,) + a.shape[2:])[:sim.n_steps], series)
    elif not sim.early_stop:
        final = jax.lax.fori_loop(0, blocks(sim, sp.n_steps)[1],
                                  lambda b, c: run_block(sim, cell, lane, c, b)[0], carry)
    else:
        # Under vmap the loop's predicate differs per draw, so its whole carry is batched; saying so
        # from the start (a select on the draw's own kappa) spares vmap a pass of batching the body.
        one = jnp.ravel(kappa)[0] == jnp.ravel(kappa)[0]
        start = jax.tree.map(lambda a: jnp.where(one, a, a), (jnp.int32(0), carry))
        _, final = jax.lax.while_loop(lambda s: undecided(sim, cell, lane, s[1], s[0]),
                                      lambda s: (s[0] + 1, run_block(sim, cell, lane, s[1], s[0], whole=True)[0]),
                                      start)
    return finish(sim, cell, final, kappa), series


def record_start(sim: Sim, cell: CellInputs, kappa, key):
    """A recorded flight's first call (``record_blocks``): (Lane, initial Carry, sampled values)."""
    with fusion.barrier(cell.barrier):
        return prepare(sim, cell, kappa, key)


def record_blocks(sim: Sim, cell: CellInputs, lane: Lane, carry: Carry, b0, count: int, kappa):
    """``count`` (static) blocks of a recorded flight from block ``b0`` (traced), as ``fly``'s
    scan flies them: (Carry, series of count x block control steps, metrics of the flight so far).
    Blocks past the flight's last step change nothing (``control_step``)."""
    with fusion.barrier(cell.barrier):
        final, series = jax.lax.scan(lambda c, b: run_block(sim, cell, lane, c, b), carry, b0 + jnp.arange(count))
        return final, jax.tree.map(lambda a: a.reshape((-1,) + a.shape[2:]), series), finish(sim, cell, final, kappa)


def compaction_windows(batch: int) -> tuple:
    """The lane counts a batch of ``batch`` draws is compacted to as its draws are decided
    (``rollout_batch``): half, then a quarter of the batch, from ``COMPACT_MIN_BATCH`` draws up;
    none below, and none where the platform being traced for does not compact (``backend``). Each is
    one more copy of the block loop in the compiled program."""
    return (batch // 2, batch // 4) if batch >= COMPACT_MIN_BATCH and backend.choices().compaction else ()


def prepare_batch(sim: Sim, cell: CellInputs, kappas, keys, quantiles=None, bounds=None):
    """``vmap(prepare)`` over a batch: (lanes, carries, sampled)."""
    with fusion.barrier(cell.barrier):
        return jax.vmap(lambda k, key, q, b: prepare(sim, cell, k, key, q, b))(kappas, keys, quantiles, bounds)


def rollout_batch(sim: Sim, cell: CellInputs, kappas, keys, quantiles=None, bounds=None):
    """``vmap(rollout)`` over a batch (leading axis), with the same rows as one draw at a time.
    Where the batch is compacted (``compaction_windows``), ``fly_batch`` of ``prepare_batch``;
    otherwise one ``vmap`` of the whole rollout, so that what every draw shares stays unbatched
    in the time loop: across the two vmaps every prepared value is a batch, and the step was 14 %
    slower (docs/performance.md, "One vmap"). Returns (metrics, sampled), and for a recording Sim
    (metrics, sampled, series)."""
    if sim.record or not sim.early_stop or not compaction_windows(kappas.shape[0]):
        with fusion.barrier(cell.barrier):
            return jax.vmap(lambda k, key, q, b: rollout(sim, cell, k, key, q, b))(kappas, keys, quantiles, bounds)
    lanes, carry, sampled = prepare_batch(sim, cell, kappas, keys, quantiles, bounds)
    return fly_batch(sim, cell, lanes, carry, kappas), sampled


def fly_batch(sim: Sim, cell: CellInputs, lanes: Lane, carry: Carry, kappas):
    """The prepared draws' time loops (``fly``, vmapped) and their metrics (and, recording, their
    time series: (metrics, series)), in which decided draws stop
    costing time: under vmap a loop runs every lane while any lane is undecided, so once at most
    w lanes are (``compaction_windows``), those are gathered into a batch of w and the loop goes
    on with it alone; their carries are scattered back at the end. Each draw runs exactly the
    blocks it runs alone (a decided draw's carry is frozen), so its metrics are the same."""
    with fusion.barrier(cell.barrier):
        return _fly_batch(sim, cell, lanes, carry, kappas)


def _fly_batch(sim: Sim, cell: CellInputs, lanes: Lane, carry: Carry, kappas):
    n = kappas.shape[0]
    if sim.record:  # the metrics and the time series
        return jax.vmap(lambda lane, c, k: fly(sim, cell, lane, c, k))(lanes, carry, kappas)
    if not sim.early_stop or not compaction_windows(n):
        return jax.vmap(lambda lane, c, k: fly(sim, cell, lane, c, k)[0])(lanes, carry, kappas)
    und = jax.vmap(lambda lane, c, b: undecided(sim, cell, lane, c, b), in_axes=(0, 0, None))
    blk = jax.vmap(lambda lane, c, b: run_block(sim, cell, lane, c, b)[0], in_axes=(0, 0, None))

    def select(mask, new, old):
        return jax.tree.map(lambda a, b: jnp.where(mask.reshape((-1,) + (1,) * (a.ndim - 1)), a, b), new, old)

    def run(lanes, carry, b, u, cap):  # blocks while more than ``cap`` lanes are undecided (mask u)
        def body(s):
            b, c, u = s
            c = select(u, blk(lanes, c, b), c)
            return b + 1, c, und(lanes, c, b + 1)

        return jax.lax.while_loop(lambda s: jnp.sum(s[2]) > cap, body, (b, carry, u))

    def phases(lanes, carry, b, u, windows):
        if not windows:
            return run(lanes, carry, b, u, 0)[1]
        w = windows[0]
        b, carry, u = run(lanes, carry, b, u, w)
        idx = jnp.argsort((~u).astype(jnp.int32), stable=True)[:w]  # the undecided lanes first
        take = lambda t: jax.tree.map(lambda a: a[idx], t)  # noqa: E731
        sub = phases(take(lanes), take(carry), b, u[idx], windows[1:])
        return jax.tree.map(lambda a, s: a.at[idx].set(s), carry, sub)

    b0 = jnp.int32(0)
    final = phases(lanes, carry, b0, und(lanes, carry, b0), compaction_windows(n))
    return jax.vmap(lambda c, k: finish(sim, cell, c, k))(final, kappas)
