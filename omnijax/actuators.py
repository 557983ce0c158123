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
import math
from typing import NamedTuple

import jax.numpy as jnp

from . import defaults as D, elementary, fusion, precision


class ActuatorParams(NamedTuple):
    tau: jnp.ndarray  # (nu,) s, first-order time constants (0: none)
    delay: jnp.ndarray  # (nu,) int32, transport delay in plant steps
    rate: jnp.ndarray  # (nu,) rate limit, rad/s^2 (BLDC) or rad/s (servo); inf = none
    gain: jnp.ndarray  # (nu,) 1 + eps, multiplicative actuation error
    offset: jnp.ndarray  # (nu,) additive actuation error, rad/s or rad
    lo: jnp.ndarray  # (nu,) lower bound, rad/s or rad
    hi: jnp.ndarray  # (nu,) upper bound


class ActuatorState(NamedTuple):
    y: jnp.ndarray  # (nu,) lag outputs in applied units, gain y + offset before the clamp (``stages``)
    buf: jnp.ndarray  # (max_delay + 1, nu) most recent command first


def channels(v) -> tuple:
    """A (nu,) vector as nu scalars, or ``ActuatorParams`` as one per channel: under vmap each is
    a contiguous (B,) array, so the per-channel solution reads no strided columns."""
    if isinstance(v, ActuatorParams):
        return tuple(ActuatorParams(*fields) for fields in zip(*(channels(f) for f in v)))
    return tuple(v[i] for i in range(v.shape[-1]))


def default_limits(cfg, omega_max=D.OMEGA_MAX, angle_max_deg=D.ANGLE_MAX_DEG, dtype=jnp.float32):
    """The bounds (lo, hi) (nu,) of a ``configs.Configuration``'s channels: omega in [0, omega_max]
    (rad/s), |angle| <= angle_max (deg, returned in rad); None: unbounded."""
    om = math.inf if omega_max is None else float(omega_max)
    an = math.inf if angle_max_deg is None else math.radians(float(angle_max_deg))
    n, ns = cfg.n_rotors, cfg.n_servos
    lo = precision.array([0.0] * n + [-an] * ns, dtype)
    hi = precision.array([om] * n + [an] * ns, dtype)
    return lo, hi


def init(a: ActuatorParams, u0, max_delay: int) -> ActuatorState:
    """Actuators at rest at u0, the delay line filled with u0, the lag's state in applied units."""
    return ActuatorState(u0 * a.gain + a.offset, jnp.broadcast_to(u0, (max_delay + 1,) + u0.shape))


def delayed(a: ActuatorParams, s: ActuatorState, u_cmd):
    """Push ``u_cmd`` into the delay line; returns (new buffer, the delayed target c)."""
    if s.buf.shape[0] == 1:
        return s.buf, u_cmd
    buf = jnp.concatenate([u_cmd[None], s.buf[:-1]], axis=0)
    return buf, jnp.take_along_axis(buf, a.delay[None, :], axis=0)[0]


class Lag(NamedTuple):
    """A draw's constants of the lag's solution over plant steps of dt (``lag_constants``), per
    channel, in applied units (``stages``): what the step would otherwise recompute (no division
    and one exponential per step). What follows from them is derived where it is used
    (``r_tau``, ``lagged``), so the step streams fewer (B, nu) arrays."""

    r: jnp.ndarray  # rate limit in applied units, |gain| rate (0 where none: the ramp never runs)
    inv_r: jnp.ndarray  # 1 / r (0 where none; > 0 wherever there is a rate limit)
    tau: jnp.ndarray  # s (0 where none)
    inv_tau: jnp.ndarray  # 1 / tau (0 where none)
    k_h: jnp.ndarray  # e^{-dt/(2 tau)}, the decay over half a step (0 where no lag)

    @property
    def r_tau(self):
        """The gap beyond which the rate limit binds: r tau (0 without lag; inf without rate limit)."""
        return jnp.where(self.inv_r > 0, self.r * self.tau, jnp.inf)

    @property
    def lagged(self):
        """tau > 0."""
        return self.tau > 0


def lag_constants(a: ActuatorParams, dt) -> Lag:
    """The ``Lag`` of ``a`` for plant steps of dt (s). The error is linear, so the lag of z = gain y +
    offset is the same lag with the rate limit |gain| r (``stages``): z' = gain y' = clip((gain c +
    offset - z) / tau, -|gain| r, |gain| r). A zero rate stays a rate (1 / r is large, not inf: with
    gain 0 the gap is 0 and the ramp's end 0 r^-1 stays 0)."""
    limited, lagged = jnp.isfinite(a.rate), a.tau > 0
    r = jnp.where(limited, jnp.abs(a.gain) * a.rate, 0.0)
    inv_r = jnp.where(limited, 1.0 / jnp.maximum(r, jnp.finfo(r.dtype).tiny), 0.0)
    inv_tau = jnp.where(lagged, 1.0 / jnp.where(lagged, a.tau, 1.0), 0.0)
    return Lag(r, inv_r, jnp.where(lagged, a.tau, 0.0), inv_tau, jnp.where(lagged, jnp.exp(-0.5 * dt * inv_tau), 0.0))


class Segment(NamedTuple):
    """The exact solution of y' = clip((c - y)/tau, -r, r) from y0 over a step (per channel):
    a rate-limited ramp of slope R = sign(c - y0) r until t1, then the exponential approach to c
    from the gap D1 left there, y = y0 + R t1 + D1 (1 - e^{-(s - t1)/tau})."""

    y0: jnp.ndarray
    c: jnp.ndarray  # the target
    t1: jnp.ndarray  # end of the ramp, s (0: no ramp)
    R: jnp.ndarray  # the ramp's slope, sign(c - y0) r
    D1: jnp.ndarray  # the signed gap left at t1, c - y(t1)
    lag: Lag


def segment(lag: Lag, y0, c) -> Segment:
    """Constants of the step's closed-form solution; nothing here depends on the time s. The ramp
    runs while the gap exceeds r tau (without lag: all of it; without rate limit: never)."""
    d0 = c - y0
    sg = jnp.sign(d0)
    ramp = jnp.maximum(jnp.abs(d0) - lag.r_tau, 0.0)
    return Segment(y0, c, ramp * lag.inv_r, sg * lag.r, d0 - sg * ramp, lag)


def _segment_values(lag: Lag, y0, c) -> Segment:
    """``segment`` without its inputs y0, c and lag (None), so that a barrier returns no copies of them."""
    return segment(lag, y0, c)._replace(y0=None, c=None, lag=None)


def output(g: Segment, s):
    """(y(s), y'(s)) of the lag at time s >= 0 into the step (s = 0 gives the value just after
    the step's start: a channel without lag or rate limit has jumped to its target)."""
    L = g.lag
    decay = jnp.where(L.lagged, jnp.exp(-jnp.maximum(s - g.t1, 0.0) * L.inv_tau), 0.0)  # e^{-(s - t1)/tau}
    return _at(g, s < g.t1, s, decay)


def _at(g: Segment, on_ramp, s, decay):
    """(y(s), y'(s)) given whether s is on the ramp and the decay e^{-(s - t1)/tau} there."""
    approach = 1.0 - decay  # its rounding (~1e-7 of D1 in float32) is far below any effect
    y = g.y0 + jnp.where(on_ramp, g.R * s, g.R * g.t1 + g.D1 * approach)
    y_dot = jnp.where(on_ramp, g.R, g.D1 * decay * g.lag.inv_tau)
    return y, y_dot


def start_value(g: Segment):
    """y(0+) of ``output(g, 0)`` without its exponential: at s = 0 the decay e^{-(s - t1)/tau} is
    exactly 1 and t1 = 0 off the ramp, so y = y0 with a lag or on the ramp, y0 + D1 (the target)
    without either."""
    return g.y0 + jnp.where(g.lag.lagged | (g.t1 > 0), 0.0, g.D1)


def integral(g: Segment, T, decay_T=None):
    """The integral of y(s) over [0, T], in closed form (ramp, then exponential approach);
    ``decay_T``: e^{-(T - t1)^+/tau} where the caller has it (otherwise computed here)."""
    L = g.lag
    a = jnp.minimum(g.t1, T)
    rest = jnp.maximum(T - g.t1, 0.0)
    approach = -jnp.expm1(-rest * L.inv_tau) if decay_T is None else 1.0 - decay_T
    return g.y0 * a + g.R * a * a * 0.5 + rest * g.c - g.D1 * L.tau * approach


def stages(a: ActuatorParams, lag: Lag, z0, c, dt):
    """The lag's exact solution at the RK4 stage times, then the clamp, on (nu,) arrays (elementwise
    over the channels), computed once and kept (``fusion.kept``: a few (B, nu) buffers, not a few
    per channel). The lag runs in applied units (``lag_constants``): its state z0 is gain y +
    offset, its target gain c + offset, so the error costs nothing per stage. Returns (z(dt), the
    next lag state; (u_0, u_h, u_1); (u'_0, u'_h, u'_1); saturated at any stage; u(0+), ``_stages``'s
    last value). ``lag``: ``lag_constants(a, dt)``."""
    z1, U, sat, u_start = fusion.kept(_applied_stages, a, lag, z0, c, dt)
    (u0, ud0), (uh, udh), (u1, ud1) = (elementary.parts(w) for w in U)
    return z1, (u0, uh, u1), (ud0, udh, ud1), sat, u_start


def _applied_stages(a: ActuatorParams, lag: Lag, z0, c, dt):
    """``stages`` with each stage's (u, u') as one complex value u + i u' (``elementary.pair``): a
    kept value is one fusion, which reads its inputs once for both."""
    # The segment's values, then the stage values, each kept: XLA:CPU would otherwise copy the
    # chain into each output's fusion (measured: 1.06x on the step, every kind on).
    cz = c * a.gain + a.offset
    g = fusion.kept(_segment_values, lag, z0, cz)._replace(y0=z0, c=cz, lag=lag)
    *Z, z_p = fusion.kept(lambda g, dt: _packed(_stages(g, dt)), g, dt)
    (z_0, zd_0), (z_h, zd_h), (z_1, zd_1) = (elementary.parts(w) for w in Z)
    (u0, ud0, s0), (uh, udh, sh), (u1, ud1, s1) = (clamp(a, z, zd) for z, zd in ((z_0, zd_0), (z_h, zd_h), (z_1, zd_1)))
    U = tuple(elementary.pair(u, ud) for u, ud in ((u0, ud0), (uh, udh), (u1, ud1)))
    return z_1, U, s0 | sh | s1, clamp(a, z_p, zd_0)[0]


def _packed(st):
    """``_stages``'s three (y, y') pairs as complex values, its y(0+) as it is."""
    return (*(elementary.pair(y, yd) for y, yd in st[:3]), st[3])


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
    return clamp(a, y * a.gain + a.offset, y_dot * a.gain)


def clamp(a: ActuatorParams, z, z_dot):
    """(u, u', saturated mask) of the saturation [lo, hi] applied to z (applied units: ``applied``
    has added the error)."""
    u = jnp.clip(z, a.lo, a.hi)
    inside = (z > a.lo) & (z < a.hi)
    return u, jnp.where(inside, z_dot, 0.0), u != z
