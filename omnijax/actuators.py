"""Actuator models between the controller's command and the plant (NOTES point 4).

Per channel (4 BLDC speeds, then 4 or 8 servo angles), in this order:
pure transport delay (a ring of past commands) -> first-order lag with a rate limit,
y' = clip((c - y) / tau, -r, r), solved exactly -> error (gain (1 + eps) and offset)
-> saturation [lo, hi]. The lag is solved in closed form at any time s inside a plant step
(``output``), so the rigid body sees the actuator output as the continuous system would at
each RK4 stage, together with its rate (rotor accelerations and servo rates, for the
gyroscopic reaction). Every setting is a traced array; a neutral setting (tau = 0,
delay = 0, r = inf, gain = 1, offset = 0, bounds = +-inf) is exact pass-through, so one
compiled rollout serves every actuator perturbation.
"""
from typing import NamedTuple

import jax.numpy as jnp

from . import fusion


class ActuatorParams(NamedTuple):
    tau: jnp.ndarray  # (nu,) s, first-order time constants (0: none)
    delay: jnp.ndarray  # (nu,) int32, transport delay in plant steps
    rate: jnp.ndarray  # (nu,) rate limit, rad/s^2 (BLDC) or rad/s (servo); inf = none
    gain: jnp.ndarray  # (nu,) 1 + eps, multiplicative actuation error
    offset: jnp.ndarray  # (nu,) additive actuation error, rad/s or rad
    lo: jnp.ndarray  # (nu,) lower bound, rad/s or rad
    hi: jnp.ndarray  # (nu,) upper bound


class ActuatorState(NamedTuple):
    y: jnp.ndarray  # (nu,) lag outputs
    buf: jnp.ndarray  # (max_delay + 1, nu) most recent command first


def channels(v) -> tuple:
    """A (nu,) vector as nu scalars, or ``ActuatorParams`` as one per channel: under vmap each is
    a contiguous (B,) array, so the per-channel solution reads no strided columns."""
    if isinstance(v, ActuatorParams):
        return tuple(ActuatorParams(*fields) for fields in zip(*(channels(f) for f in v)))
    return tuple(v[i] for i in range(v.shape[-1]))


def init(u0, max_delay: int) -> ActuatorState:
    """Actuators at rest at u0, the delay line filled with u0."""
    return ActuatorState(u0, jnp.broadcast_to(u0, (max_delay + 1,) + u0.shape))


def delayed(a: ActuatorParams, s: ActuatorState, u_cmd):
    """Push ``u_cmd`` into the delay line; returns (new buffer, the delayed target c)."""
    if s.buf.shape[0] == 1:
        return s.buf, u_cmd
    buf = jnp.concatenate([u_cmd[None], s.buf[:-1]], axis=0)
    return buf, jnp.take_along_axis(buf, a.delay[None, :], axis=0)[0]


class Lag(NamedTuple):
    """A draw's constants of the lag's solution over plant steps of dt (``lag_constants``), per
    channel: what the step would otherwise recompute (no division and one exponential per step)."""

    r: jnp.ndarray  # rate limit (0 where none: the ramp never runs)
    inv_r: jnp.ndarray  # 1 / r (0 where none)
    r_tau: jnp.ndarray  # the gap beyond which the rate limit binds: r tau (0 without lag; inf without rate limit)
    tau: jnp.ndarray  # s (0 where none)
    inv_tau: jnp.ndarray  # 1 / tau (0 where none)
    k_h: jnp.ndarray  # e^{-dt/(2 tau)}, the decay over half a step (0 where no lag)
    lagged: jnp.ndarray  # tau > 0


def lag_constants(a: ActuatorParams, dt) -> Lag:
    """The ``Lag`` of ``a`` for plant steps of dt (s)."""
    limited, lagged = jnp.isfinite(a.rate), a.tau > 0

    def where_on(on, x):  # (x, 1/x) where on, (0, 0) elsewhere
        return jnp.where(on, x, 0.0), jnp.where(on, 1.0 / jnp.where(on, x, 1.0), 0.0)

    (r, inv_r), (tau, inv_tau) = where_on(limited, a.rate), where_on(lagged, a.tau)
    return Lag(r, inv_r, jnp.where(limited, r * tau, jnp.inf), tau, inv_tau,
               jnp.where(lagged, jnp.exp(-0.5 * dt * inv_tau), 0.0), lagged)


class Segment(NamedTuple):
    """The exact solution of y' = clip((c - y)/tau, -r, r) from y0 over a step (per channel):
    a rate-limited ramp of slope sg r until t1, then the exponential approach from the gap d1."""

    y0: jnp.ndarray
    sg: jnp.ndarray  # sign of c - y0
    gap: jnp.ndarray  # |c - y0|
    ramp: jnp.ndarray  # distance covered on the ramp, gap - d1
    t1: jnp.ndarray  # end of the ramp, s (0: no ramp)
    d1: jnp.ndarray  # gap left at t1
    lag: Lag


def segment(lag: Lag, y0, c) -> Segment:
    """Constants of the step's closed-form solution; nothing here depends on the time s. The ramp
    runs while the gap exceeds r tau (without lag: all of it; without rate limit: never)."""
    d0 = c - y0
    sg, gap = jnp.sign(d0), jnp.abs(d0)
    ramp = jnp.maximum(gap - lag.r_tau, 0.0)
    return Segment(y0, sg, gap, ramp, ramp * lag.inv_r, gap - ramp, lag)


def _segment_values(lag: Lag, y0, c) -> Segment:
    """``segment`` without its inputs y0 and lag (None), so that a barrier returns no copies of them."""
    return segment(lag, y0, c)._replace(y0=None, lag=None)


def output(g: Segment, s):
    """(y(s), y'(s)) of the lag at time s >= 0 into the step (s = 0 gives the value just after
    the step's start: a channel without lag or rate limit has jumped to its target)."""
    L = g.lag
    decay = jnp.where(L.lagged, jnp.exp(-jnp.maximum(s - g.t1, 0.0) * L.inv_tau), 0.0)  # e^{-(s - t1)/tau}
    return _at(g, s < g.t1, s, decay)


def _at(g: Segment, on_ramp, s, decay):
    """(y(s), y'(s)) given whether s is on the ramp and the decay e^{-(s - t1)/tau} there."""
    approach = 1.0 - decay  # its rounding (~1e-7 of d1 in float32) is far below any effect
    y = g.y0 + g.sg * jnp.where(on_ramp, g.lag.r * s, g.ramp + g.d1 * approach)
    y_dot = g.sg * jnp.where(on_ramp, g.lag.r, g.d1 * decay * g.lag.inv_tau)
    return y, y_dot


def start_value(g: Segment):
    """y(0+) of ``output(g, 0)`` without its exponential: at s = 0 the decay e^{-(s - t1)/tau} is
    exactly 1 (t1 >= 0), so off the ramp y = y0 + sg ramp with a lag, y0 + sg gap without."""
    return g.y0 + g.sg * jnp.where(g.t1 > 0, 0.0, jnp.where(g.lag.lagged, g.ramp, g.gap))


def integral(g: Segment, T, decay_T=None):
    """The integral of y(s) over [0, T], in closed form (ramp, then exponential approach);
    ``decay_T``: e^{-(T - t1)^+/tau} where the caller has it (otherwise computed here)."""
    L = g.lag
    a = jnp.minimum(g.t1, T)
    rest = jnp.maximum(T - g.t1, 0.0)
    approach = -jnp.expm1(-rest * L.inv_tau) if decay_T is None else 1.0 - decay_T
    settled = g.y0 + g.sg * g.gap  # the target c
    return g.y0 * a + g.sg * L.r * a * a * 0.5 + rest * settled - g.sg * g.d1 * L.tau * approach


def stages(a: ActuatorParams, lag: Lag, y0, c, dt):
    """The lag's exact solution at the RK4 stage times from y0 to the target c, then the error and
    the clamp (``applied``), on (nu,) arrays (elementwise over the channels), computed once and kept
    (``fusion.kept``: a few (B, nu) buffers, not a few per channel): (y(dt), the next lag state;
    (u_0, u_h, u_1); (u'_0, u'_h, u'_1); saturated at any stage; u(0+), ``_stages``'s last value).
    ``lag``: ``lag_constants(a, dt)``."""
    return fusion.kept(_applied_stages, a, lag, y0, c, dt)


def _applied_stages(a: ActuatorParams, lag: Lag, y0, c, dt):
    # The segment's values, then the seven stage values, each kept: XLA:CPU would otherwise copy
    # the chain into each of the nine outputs' fusions (measured: 1.06x on the step, every kind on).
    g = fusion.kept(_segment_values, lag, y0, c)._replace(y0=y0, lag=lag)
    (y_0, yd_0), (y_h, yd_h), (y_1, yd_1), y_p = fusion.kept(_stages, g, dt)
    (u0, ud0, s0), (uh, udh, sh), (u1, ud1, s1) = (applied(a, y, yd) for y, yd in
                                                   ((y_0, yd_0), (y_h, yd_h), (y_1, yd_1)))
    return y_1, (u0, uh, u1), (ud0, udh, ud1), s0 | sh | s1, applied(a, y_p, yd_0)[0]


def _stages(g: Segment, dt):
    """(y, y') at the RK4 stage times 0, dt/2, dt, the first one replaced by the value that makes
    the RK4 (Simpson) weights 1/6, 4/6, 1/6 reproduce the exact integrals of y and y' over the step:
    y_0 = 6 mean(y) - 4 y(dt/2) - y(dt). For a lag slower than the step this differs from y(0) by
    Simpson's O(dt^4) error (fourth order kept); for a lag faster than the step (100 us against
    1 ms) the body feels the lag's true average instead of a transient the stages miss. A channel
    without lag or rate limit jumps at s = 0 (``yp`` = y(0+), the last value returned): the rollout
    applies that jump's momentum exchange itself, so the rates integrate from y(0+).

    One exponential per channel: off the ramp at dt/2 (t1 <= dt/2), e^{-(dt - t1)/tau} is
    e^{-(dt/2 - t1)/tau} k_h; on it, only the decay at dt is used."""
    L, half = g.lag, 0.5 * dt
    past = g.t1 > half  # the ramp outlasts half the step
    e = jnp.where(L.lagged, jnp.exp(-jnp.where(past, jnp.maximum(dt - g.t1, 0.0), half - g.t1) * L.inv_tau), 0.0)
    decay_1 = jnp.where(past, e, e * L.k_h)
    yp, (yh, ydh), (y1, yd1) = start_value(g), _at(g, past, half, e), _at(g, dt < g.t1, dt, decay_1)
    six_dt = 6.0 / dt
    y0 = integral(g, dt, decay_1) * six_dt - 4.0 * yh - y1
    yd0 = (y1 - yp) * six_dt - 4.0 * ydh - yd1  # from y(0+): a lag-free jump is not a rate
    return (y0, yd0), (yh, ydh), (y1, yd1), yp


def applied(a: ActuatorParams, y, y_dot):
    """(u, u', saturated mask): the error (gain, offset) and the clamp applied to the lag output."""
    raw = y * a.gain + a.offset
    u = jnp.clip(raw, a.lo, a.hi)
    inside = (raw > a.lo) & (raw < a.hi)
    return u, jnp.where(inside, y_dot * a.gain, 0.0), u != raw
