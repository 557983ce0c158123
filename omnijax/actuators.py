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


class Segment(NamedTuple):
    """The exact solution of y' = clip((c - y)/tau, -r, r) from y0 over a step (per channel):
    a rate-limited ramp of slope sg r until t1, then the exponential approach from the gap d1."""

    y0: jnp.ndarray
    sg: jnp.ndarray  # sign of c - y0
    gap: jnp.ndarray  # |c - y0|
    r: jnp.ndarray  # rate limit (1 where none: unused then)
    t1: jnp.ndarray  # end of the ramp, s (0: no ramp)
    d1: jnp.ndarray  # gap left at t1
    tau: jnp.ndarray  # tau (1 where tau = 0: unused then)
    lagged: jnp.ndarray  # tau > 0


def segment(a: ActuatorParams, y0, c) -> Segment:
    """Constants of the step's closed-form solution; nothing here depends on the time s."""
    d0 = c - y0
    sg, gap = jnp.sign(d0), jnp.abs(d0)
    limited = jnp.isfinite(a.rate)
    r = jnp.where(limited, a.rate, 1.0)
    lagged = a.tau > 0
    tau = jnp.where(lagged, a.tau, 1.0)
    ramp = jnp.where(lagged, jnp.maximum(gap - r * tau, 0.0), gap)  # distance covered at the rate limit
    t1 = jnp.where(limited, ramp / r, 0.0)
    d1 = jnp.where(limited, gap - ramp, gap)
    return Segment(y0, sg, gap, r, t1, d1, tau, lagged)


def output(g: Segment, s):
    """(y(s), y'(s)) of the lag at time s >= 0 into the step (s = 0 gives the value just after
    the step's start: a channel without lag or rate limit has jumped to its target)."""
    on_ramp = s < g.t1
    since = jnp.maximum(s - g.t1, 0.0)
    decay = jnp.where(g.lagged, jnp.exp(-since / g.tau), 0.0)  # e^{-(s - t1)/tau}
    approach = 1.0 - decay  # its rounding (~1e-7 of d1 in float32) is far below any effect
    y = g.y0 + g.sg * jnp.where(on_ramp, g.r * s, (g.gap - g.d1) + g.d1 * approach)
    y_dot = g.sg * jnp.where(on_ramp, g.r, g.d1 * decay / g.tau)
    return y, y_dot


def start_value(g: Segment):
    """y(0+) of ``output(g, 0)`` without its exponential: at s = 0 the decay e^{-(s - t1)/tau} is
    exactly 1 (t1 >= 0), so off the ramp y = y0 + sg (gap - d1) with a lag, y0 + sg gap without."""
    off_ramp = jnp.where(g.lagged, g.gap - g.d1, g.gap)
    return g.y0 + g.sg * jnp.where(g.t1 > 0, 0.0, off_ramp)


def integral(g: Segment, T):
    """The integral of y(s) over [0, T], in closed form (ramp, then exponential approach)."""
    a = jnp.minimum(g.t1, T)
    ramp = g.y0 * a + g.sg * g.r * a * a / 2
    rest = jnp.maximum(T - g.t1, 0.0)
    settled = g.y0 + g.sg * g.gap  # the target c
    tail = rest * settled - jnp.where(g.lagged, g.sg * g.d1 * g.tau * -jnp.expm1(-rest / g.tau), 0.0)
    return ramp + tail


def stages(a: ActuatorParams, y0, c, dt):
    """The lag's exact solution at the RK4 stage times from y0 to the target c, then the error and
    the clamp (``applied``), on (nu,) arrays (elementwise over the channels), computed once and kept
    (``fusion.kept``: a few (B, nu) buffers, not a few per channel): (y(dt), the next lag state;
    (u_0, u_h, u_1); (u'_0, u'_h, u'_1); saturated at any stage; u(0+), ``_stages``'s last value)."""
    return fusion.kept(_applied_stages, a, y0, c, dt)


def _applied_stages(a: ActuatorParams, y0, c, dt):
    (y_0, yd_0), (y_h, yd_h), (y_1, yd_1), y_p = _stages(segment(a, y0, c), dt)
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
    applies that jump's momentum exchange itself, so the rates integrate from y(0+)."""
    yp, (yh, ydh), (y1, yd1) = start_value(g), output(g, 0.5 * dt), output(g, dt)
    y0 = 6.0 * integral(g, dt) / dt - 4.0 * yh - y1
    yd0 = 6.0 * (y1 - yp) / dt - 4.0 * ydh - yd1  # from y(0+): a lag-free jump is not a rate
    return (y0, yd0), (yh, ydh), (y1, yd1), yp


def applied(a: ActuatorParams, y, y_dot):
    """(u, u', saturated mask): the error (gain, offset) and the clamp applied to the lag output."""
    raw = y * a.gain + a.offset
    u = jnp.clip(raw, a.lo, a.hi)
    inside = (raw > a.lo) & (raw < a.hi)
    return u, jnp.where(inside, y_dot * a.gain, 0.0), u != raw
