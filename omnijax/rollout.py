"""One draw's closed loop as a ``lax.scan`` (the hot path), vmapped over draws.

Per control step: reference -> metrics -> controller (nominal model) -> n_sub plant steps
of [actuators -> body wrench of the true plant -> RK4 with the wrench held]. A draw that
diverges, reaches theta = +-90 deg or goes non-finite is frozen and flagged; the others in
its batch are unaffected. Nothing in the step branches on Python values, calls autodiff or
LAPACK.
"""
from __future__ import annotations

import math
from typing import NamedTuple

import jax
import jax.numpy as jnp

from . import actuators, configs, control, frames, metrics, perturbations, plant, trajectories
from .configs import Configuration
from .integrate import lag_gain, rk4_step
from .params import Params


class Sim(NamedTuple):
    """Static settings: changing one of these compiles a new rollout."""

    cfg: Configuration
    controller: str  # 'smc' | 'pid'
    dt: float  # s, plant (RK4) step
    n_sub: int  # plant steps per control step (zero-order hold)
    n_steps: int  # control steps
    eval_start: int  # first control step of the evaluation window
    dist_every: int  # plant steps per update of the random disturbance
    max_delay: int  # length of the transport-delay line, plant steps
    record: bool = False  # also return the time series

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
    settle_att: jnp.ndarray  # rad, settling band on |o - o_d|
    diverge_pos: jnp.ndarray  # m, error beyond which a draw is flagged diverged
    diverge_att: jnp.ndarray  # rad
    min_cos_theta: jnp.ndarray  # below this |cos theta| the Euler kinematics are singular


class CellInputs(NamedTuple):
    """Traced per-cell inputs shared by all draws of the cell."""

    nominal: Params
    gains: NamedTuple
    traj: trajectories.Trajectory
    pert: perturbations.PerturbationSet
    limits: tuple  # (lo (nu,), hi (nu,)) actuator bounds
    crit: Criteria


def make_sim(config, controller, duration, dt=1e-3, control_dt=None, eval_start=0.0, disturbance_rate_hz=100.0,
             max_delay=0, record=False) -> Sim:
    """Validate rates and build the static Sim."""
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
    dist_every = max(1, round(1.0 / (disturbance_rate_hz * dt)))
    return Sim(cfg, kind, float(dt), int(n_sub), int(n_steps), int(round(eval_start / control_dt)), int(dist_every),
               int(max_delay), bool(record))


def default_limits(cfg: Configuration, omega_max=1500.0, angle_max_deg=90.0, dtype=jnp.float32):
    """Actuator bounds: omega in [0, omega_max] (rad/s), |angle| <= angle_max (deg); None: unbounded."""
    om = math.inf if omega_max is None else float(omega_max)
    an = math.inf if angle_max_deg is None else math.radians(float(angle_max_deg))
    ns = cfg.nv - 4
    lo = jnp.asarray([0.0] * 4 + [-an] * ns, dtype)
    hi = jnp.asarray([om] * 4 + [an] * ns, dtype)
    return lo, hi


def default_criteria(dtype=jnp.float32, settle_pos=0.01, settle_att_deg=0.5, diverge_pos=5.0, diverge_att_deg=90.0,
                     min_cos_theta=1e-2) -> Criteria:
    return Criteria(*(jnp.asarray(v, dtype) for v in
                      (settle_pos, math.radians(settle_att_deg), diverge_pos, math.radians(diverge_att_deg),
                       min_cos_theta)))


def disturbance(sim: Sim, draw: perturbations.Draw, j):
    """a_d (6,) at plant step j (eq. cd): constant part plus xi g, held for ``dist_every`` steps."""
    xi = draw.xi[jnp.minimum(j // sim.dist_every, sim.n_dist - 1)]
    return draw.a_const + jnp.concatenate([xi * draw.plant.g, jnp.zeros(4, xi.dtype)])


class Carry(NamedTuple):
    x: jnp.ndarray
    cstate: jnp.ndarray
    act: actuators.ActuatorState
    u_prev: jnp.ndarray
    acc: metrics.Acc
    status: jnp.ndarray  # int32
    fail_time: jnp.ndarray


def rollout(sim: Sim, cell: CellInputs, kappa, key):
    """One draw: (metrics dict, sampled values dict[, time series]). ``kappa`` scales the SMC's k."""
    cfg, nu, f = sim.cfg, sim.cfg.nv, cell.nominal.m.dtype
    dt, dt_c = jnp.asarray(sim.dt, f), jnp.asarray(sim.dt_c, f)
    draw, sampled = perturbations.sample(cell.pert, cell.nominal, cell.limits, key, nu, sim.dt, sim.n_dist)
    gains = cell.gains._replace(k=cell.gains.k * kappa) if sim.controller == "smc" else cell.gains
    model = control.control_model(cfg, draw.nominal, gains)
    Gb_true = configs.G_b(cfg, draw.plant)
    lag = lag_gain(dt, draw.act.tau)  # loop-invariant: exp(-dt/tau) once per draw
    crit = cell.crit

    xd0, _, _ = trajectories.reference(cell.traj, jnp.zeros((), f))
    x0 = jnp.concatenate([xd0, jnp.zeros(6, f)])
    # Actuators start at the hover command of the nominal model at x0.
    _, u0 = control.step(cfg, sim.controller, model, control.CONTROLLERS[sim.controller].init(model), x0,
                         (xd0, jnp.zeros(6, f), jnp.zeros(6, f)), dt_c)
    carry = Carry(x0, control.CONTROLLERS[sim.controller].init(model), actuators.init(u0, sim.max_delay), u0,
                  metrics.acc_init(nu, f), jnp.int32(metrics.OK), jnp.asarray(jnp.inf, f))

    def plant_step(state, j):
        x, act, acc, u_cmd = state
        act, u, sat = actuators.step(draw.act, act, u_cmd, dt, lag)
        wrench = Gb_true @ configs.forward(cfg, u)
        h = plant.rotor_momentum(cfg, draw.plant, u)
        a_d = disturbance(sim, draw, j)

        def f_x(xx):
            w = frames.W(xx[3:6]) @ xx[9:12]
            wr = wrench.at[3:6].add(-frames.cross(w, h))
            return plant.state_derivative(draw.plant, xx, wr, a_d)

        x = rk4_step(f_x, x, dt)
        acc = acc._replace(power=acc.power + metrics.pcf_integrand(u[0:4]) * dt,
                           sat_omega=acc.sat_omega + jnp.any(sat[0:4]).astype(f),
                           sat_angle=acc.sat_angle + jnp.any(sat[4:]).astype(f), n_plant=acc.n_plant + 1)
        return (x, act, acc, u_cmd), u

    def control_step(c: Carry, k):
        t = k.astype(f) * dt_c
        ref = trajectories.reference(cell.traj, t)
        alive = c.status == metrics.OK
        e_p = jnp.linalg.norm(c.x[0:3] - ref[0][0:3])
        e_o = jnp.linalg.norm(c.x[3:6] - ref[0][3:6])
        in_win = (k >= sim.eval_start) & alive
        wf = in_win.astype(f)
        out_band = (e_p > crit.settle_pos) | (e_o > crit.settle_att)
        cstate, u_cmd = control.step(cfg, sim.controller, model, c.cstate, c.x, ref, dt_c)
        acc = c.acc._replace(
            pos_sq=c.acc.pos_sq + wf * e_p**2, att_sq=c.acc.att_sq + wf * e_o**2,
            pos_max=jnp.maximum(c.acc.pos_max, wf * e_p), att_max=jnp.maximum(c.acc.att_max, wf * e_o),
            n_eval=c.acc.n_eval + wf, last_out=jnp.where(out_band & alive, t + dt_c, c.acc.last_out),
            tv=c.acc.tv + wf * jnp.abs(u_cmd - c.u_prev))
        (x, act, acc, _), u_app = jax.lax.scan(plant_step, (c.x, c.act, acc, u_cmd),
                                               k * sim.n_sub + jnp.arange(sim.n_sub))
        # Failure checks on the new state; a failed draw keeps its last good state and metrics.
        err_p = jnp.linalg.norm(x[0:3] - ref[0][0:3])
        err_o = jnp.linalg.norm(x[3:6] - ref[0][3:6])
        singular = (jnp.abs(jnp.cos(c.x[4])) < crit.min_cos_theta) | (jnp.abs(jnp.cos(x[4])) < crit.min_cos_theta)
        finite = jnp.all(jnp.isfinite(x)) & jnp.all(jnp.isfinite(u_cmd))
        diverged = (err_p > crit.diverge_pos) | (err_o > crit.diverge_att)
        status = jnp.where(singular, metrics.SINGULAR, jnp.where(~finite, metrics.NONFINITE,
                           jnp.where(diverged, metrics.DIVERGED, metrics.OK))).astype(jnp.int32)
        status = jnp.where(alive, status, c.status)
        keep = alive & (status == metrics.OK)
        kept = jax.tree.map(lambda a, b: jnp.where(keep, a, b), (x, cstate, act, u_cmd, acc), tuple(c[:5]))
        nxt = Carry(*kept, status, jnp.where(alive & (status != metrics.OK), t + dt_c, c.fail_time))
        series = (t, c.x, ref[0], u_cmd, u_app[-1]) if sim.record else None
        return nxt, series

    final, series = jax.lax.scan(control_step, carry, jnp.arange(sim.n_steps))
    window = (sim.n_steps - sim.eval_start) * sim.dt_c
    out = metrics.finish(final.acc, cell.nominal, sim.duration, window)
    out.update(status=final.status, fail_time=final.fail_time, kappa=jnp.asarray(kappa, f))
    if sim.record:
        return out, sampled, series
    return out, sampled
