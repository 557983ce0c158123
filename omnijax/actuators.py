"""Actuator models between the controller's command and the plant (NOTES point 4).

Per channel (4 BLDC speeds, then 4 or 8 servo angles), in this order:
pure transport delay (a ring of past commands) -> exact first-order lag -> rate limit
-> multiplicative error (1 + eps) -> saturation [lo, hi]. Every setting is a traced array;
a neutral setting (tau = 0, delay = 0, rate = inf, gain = 1, bounds = +-inf) is exact
pass-through, so one compiled rollout serves every actuator perturbation.
"""
from typing import NamedTuple

import jax.numpy as jnp

from .integrate import lag_gain, lag_step


class ActuatorParams(NamedTuple):
    tau: jnp.ndarray  # (nu,) s, first-order time constants
    delay: jnp.ndarray  # (nu,) int32, transport delay in plant steps
    rate: jnp.ndarray  # (nu,) rate limit, rad/s^2 (BLDC) or rad/s (servo); inf = none
    gain: jnp.ndarray  # (nu,) 1 + eps, actuation error
    lo: jnp.ndarray  # (nu,) lower bound, rad/s or rad
    hi: jnp.ndarray  # (nu,) upper bound


class ActuatorState(NamedTuple):
    y: jnp.ndarray  # (nu,) lag output
    buf: jnp.ndarray  # (max_delay + 1, nu) most recent command first


def init(u0, max_delay: int) -> ActuatorState:
    """Actuators at rest at u0, the delay line filled with u0."""
    return ActuatorState(u0, jnp.broadcast_to(u0, (max_delay + 1,) + u0.shape))


def step(a: ActuatorParams, s: ActuatorState, u_cmd, dt, lag=None):
    """Advance one plant step; returns (state, applied u, saturated mask). ``lag`` is
    ``lag_gain(dt, a.tau)``, passed in when the caller has hoisted it out of its loop."""
    if s.buf.shape[0] > 1:
        buf = jnp.concatenate([u_cmd[None], s.buf[:-1]], axis=0)
        target = jnp.take_along_axis(buf, a.delay[None, :], axis=0)[0]
    else:
        buf, target = s.buf, u_cmd
    y_lag = lag_step(s.y, target, lag_gain(dt, a.tau) if lag is None else lag)
    max_dy = a.rate * dt
    y = s.y + jnp.clip(y_lag - s.y, -max_dy, max_dy)
    raw = y * a.gain
    applied = jnp.clip(raw, a.lo, a.hi)
    return ActuatorState(y, buf), applied, applied != raw
