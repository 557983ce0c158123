"""Dryden turbulence of MIL-F-8785C (sec. 3.7.2.1, low altitude h < 1000 ft), sampled exactly at
the disturbance rate.

The gust components [u_g, v_g, w_g] (m/s) are longitudinal (along the relative-wind / airspeed
direction), lateral and vertical; each is a zero-mean Gaussian process, independent of the others,
with the 8785C spectra (see ``psd``). They come from three shaping filters driven by white noise,
discretized exactly (no Euler or Tustin error): the samples every dt have the autocovariance of the
continuous process at lags k dt,

    R_u(t) = sigma_u^2 exp(-a t),    R_v(t) = sigma_v^2 exp(-a t) (1 - a t / 2),    a = V / L

(MIL-HDBK-1797 eqs. for the Dryden correlation functions). The disturbance is then held constant
over each dt by the caller (sample and hold).

Coordinates. Each filter state is scaled so that its stationary covariance is the identity; the
filters then depend on tau = V dt / L only:

    u:  z' = -a z + ...,  exp(A t) = exp(-a t),                          y_u = sigma_u z
    v, w (double pole at -a, numerator 1 + sqrt(3) (L/V) s):
        A = a [[0, 1], [-1, -2]],  exp(A t) = e^{-a t} [[1 + a t, a t], [-a t, 1 - a t]],
        y = (sigma / 2) (z_1 + sqrt(3) z_2)

and Q_d = I - A_d A_d^T (the stationary covariance is the identity), written below in closed form
without cancellation: float32 entries within 1e-6 relative of float64 for tau in [1e-7, 3] (tested).
"""
from __future__ import annotations

import math
from typing import NamedTuple

import jax
import jax.numpy as jnp
from jax.scipy.linalg import block_diag

FT = 0.3048  # m per ft
KNOT = 1852.0 / 3600.0  # m/s per knot

# W20, the wind speed at 20 ft, that sets the low-altitude intensity (MIL-F-8785C fig. 11), m/s.
INTENSITY_W20 = {"light": 15.0 * KNOT, "moderate": 30.0 * KNOT, "severe": 45.0 * KNOT}

H_MIN_FT = 10.0  # scales() clamps h to [10, 1000] ft: L_w = h -> 0 at the ground, 8785C stops at 1000 ft
H_MAX_FT = 1000.0

# Floor of the convection speed, m/s. Dryden is a frozen-turbulence model (time = distance / V); it is
# undefined at V = 0 (hover). At 1 m/s the correlation times L/V are 3 s to 5 min: the gust is then
# quasi-steady over a flight, which is the hover limit, and tau = V dt / L stays >= 3e-5 at 100 Hz.
# In hover in wind the physical convection speed is the mean wind relative to the drone: pass that.
V_MIN = 1.0

N_STATE = 5  # filter states: u (1), v (2), w (2)
SQRT3 = math.sqrt(3.0)


class DrydenFilter(NamedTuple):
    """Exact discrete-time Dryden filters, z_{k+1} = A_d z_k + G_d xi_k, xi_k ~ N(0, I),
    gust_k = C z_k; stationary covariance of z is I. Traced leaves, so vmap never recompiles."""

    A_d: jnp.ndarray  # (5, 5) block diagonal: u (1x1), v (2x2), w (2x2), exp(A dt)
    G_d: jnp.ndarray  # (5, 5) lower-triangular Cholesky factor of Q_d = int_0^dt e^{As} B B^T e^{A^T s} ds
    C: jnp.ndarray  # (3, 5) output map to [u_g, v_g, w_g], m/s
    sigma: jnp.ndarray  # (3,) sigma_u, sigma_v, sigma_w, m/s
    L: jnp.ndarray  # (3,) L_u, L_v, L_w, m
    V: jnp.ndarray  # () convection speed max(airspeed, V_MIN), m/s
    dt: jnp.ndarray  # () sample time, s


def scales(w20, altitude):
    """MIL-F-8785C low-altitude scales and intensities (sec. 3.7.2.1, figs. 10-11): h in ft clamped
    to [10, 1000], L_w = h, L_u = L_v = h / (0.177 + 0.000823 h)^1.2, sigma_w = 0.1 W20,
    sigma_u = sigma_v = sigma_w / (0.177 + 0.000823 h)^0.4. w20 in m/s, altitude in m; returns
    (sigma_u, sigma_v, sigma_w, L_u, L_v, L_w) in m/s and m, broadcast to one shape."""
    w20, altitude = jnp.broadcast_arrays(jnp.asarray(w20), jnp.asarray(altitude))
    h = jnp.clip(altitude / FT, H_MIN_FT, H_MAX_FT)
    d = 0.177 + 0.000823 * h
    sigma_w = 0.1 * w20
    sigma_u = sigma_w / d**0.4
    L_u = h / d**1.2 * FT
    return sigma_u, sigma_u, sigma_w, L_u, L_u, h * FT


def _first_order(tau):
    """u filter, 1/(1 + (L/V) s): A_d = e^{-tau}, Q_d = 1 - e^{-2 tau} (unit stationary variance)."""
    return jnp.exp(-tau), jnp.sqrt(-jnp.expm1(-2.0 * tau))


def _double_pole(tau):
    """v/w filter, (1 + sqrt(3) (L/V) s)/(1 + (L/V) s)^2 in unit-covariance coordinates:
    A_d = e^{-tau} [[1 + tau, tau], [-tau, 1 - tau]] and the Cholesky factor of Q_d = I - A_d A_d^T,
    Q_11 = 1 - e^{-2 tau} (1 + 2 tau + 2 tau^2), Q_12 = 2 tau^2 e^{-2 tau},
    Q_22 = 1 - e^{-2 tau} (1 - 2 tau + 2 tau^2), det Q_d = 4 e^{-2 tau} (sinh^2 tau - tau^2);
    Q_11 ~ 4 tau^3 / 3 and sinh tau - tau ~ tau^3 / 6 are summed as series below tau = 1/2."""
    e1 = jnp.exp(-tau)
    e2 = e1 * e1
    A_d = e1 * jnp.stack([jnp.stack([1.0 + tau, tau]), jnp.stack([-tau, 1.0 - tau])])
    small = tau < 0.5
    ts = jnp.minimum(tau, 0.5)  # the series only sees tau <= 1/2 (no overflow in the unused branch)
    x = 2.0 * ts
    r3 = 1.0  # sum_{k>=3} x^k / k! = x^3/6 (1 + x/4 (1 + x/5 (...))), truncation < 1e-14 relative
    for k in range(18, 3, -1):
        r3 = 1.0 + x / k * r3
    r3 = x**3 / 6.0 * r3
    q11 = jnp.where(small, e2 * r3, 1.0 - e2 * (1.0 + 2.0 * tau + 2.0 * tau * tau))
    q12 = 2.0 * tau * tau * e2
    half = -0.5 * jnp.expm1(-2.0 * tau)  # e^{-tau} sinh tau
    q22 = 2.0 * half + 2.0 * tau * (1.0 - tau) * e2
    s2 = ts * ts  # sinh t - t = t^3/6 (1 + t^2/20 (1 + t^2/42 (...)))
    sh3 = 1.0
    for k in range(6, 1, -1):
        sh3 = 1.0 + s2 / ((2 * k) * (2 * k + 1)) * sh3
    sh3 = ts**3 / 6.0 * sh3
    g_minus = jnp.where(small, e1 * sh3, half - tau * e1)  # e^{-tau} (sinh tau - tau)
    det = 4.0 * g_minus * (half + tau * e1)
    l11 = jnp.sqrt(q11)
    safe = jnp.where(l11 > 0, l11, 1.0)
    l21 = jnp.where(l11 > 0, q12 / safe, 0.0)
    l22 = jnp.sqrt(jnp.where(l11 > 0, det / safe**2, q22))
    zero = jnp.zeros_like(tau)
    return A_d, jnp.stack([jnp.stack([l11, zero]), jnp.stack([l21, l22])])


def make_filter(w20, altitude, airspeed, dt, dtype=jnp.float32) -> DrydenFilter:
    """Exact discretization at sample time dt (s) of the three MIL-F-8785C Dryden shaping filters
    H_u(s) = sigma_u sqrt(2 L_u/(pi V)) / (1 + (L_u/V) s) and
    H_{v,w}(s) = sigma sqrt(L/(pi V)) (1 + sqrt(3) (L/V) s) / (1 + (L/V) s)^2, V = max(airspeed, V_MIN).
    w20 (m/s), altitude (m), airspeed (m/s), dt (s) may be traced scalars."""
    w20, altitude, airspeed, dt = (jnp.asarray(a, dtype) for a in (w20, altitude, airspeed, dt))
    s_u, s_v, s_w, L_u, L_v, L_w = scales(w20, altitude)
    V = jnp.maximum(airspeed, V_MIN)
    phi_u, g_u = _first_order(V * dt / L_u)
    A_v, G_v = _double_pole(V * dt / L_v)
    A_w, G_w = _double_pole(V * dt / L_w)
    z = jnp.zeros((), dtype)
    C = jnp.stack([jnp.stack([s_u, z, z, z, z]), jnp.stack([z, 0.5 * s_v, 0.5 * SQRT3 * s_v, z, z]),
                   jnp.stack([z, z, z, 0.5 * s_w, 0.5 * SQRT3 * s_w])])
    # block_diag pads and concatenates: no scatters into zeros
    return DrydenFilter(block_diag(phi_u.reshape(1, 1), A_v, A_w), block_diag(g_u.reshape(1, 1), G_v, G_w), C,
                        jnp.stack([s_u, s_v, s_w]), jnp.stack([L_u, L_v, L_w]), V, dt)


def step(filt: DrydenFilter, z, xi):
    """One sample: returns (z_{k+1}, gust_k) with gust_k = C z_k (3,) m/s and xi (5,) ~ N(0, I)."""
    return filt.A_d @ z + filt.G_d @ xi, filt.C @ z


def stationary_state(key, dtype=jnp.float32):
    """A filter state drawn from the stationary distribution, N(0, I_5): no start-up transient."""
    return jax.random.normal(key, (N_STATE,), dtype)


def gust_sequence(filt: DrydenFilter, key, n: int):
    """(n, 3) gusts [u_g, v_g, w_g] in m/s at t = k dt, k = 0..n-1, started in the stationary
    distribution. n is static (the scan length)."""
    k0, k1 = jax.random.split(key)
    dtype = filt.A_d.dtype
    xi = jax.random.normal(k1, (n, N_STATE), dtype)
    _, gusts = jax.lax.scan(lambda z, x: step(filt, z, x), stationary_state(k0, dtype), xi)
    return gusts


def psd(omega, sigma, L, V, component: str):
    """One-sided temporal PSD, (m/s)^2 per rad/s over omega in [0, inf) (integrates to sigma^2), of
    the MIL-F-8785C spatial spectra Phi_u(Omega) = sigma^2 (2L/pi) / (1 + (L Omega)^2) and
    Phi_{v,w}(Omega) = sigma^2 (L/pi) (1 + 3 (L Omega)^2) / (1 + (L Omega)^2)^2 at Omega = omega / V,
    Phi(omega) = Phi(Omega) / V. component is 'u', 'v' or 'w' (static)."""
    x2 = (L * jnp.asarray(omega) / V) ** 2
    if component == "u":
        return sigma**2 * 2.0 * L / (math.pi * V) / (1.0 + x2)
    if component in ("v", "w"):
        return sigma**2 * L / (math.pi * V) * (1.0 + 3.0 * x2) / (1.0 + x2) ** 2
    raise ValueError(f"psd: component must be 'u', 'v' or 'w', got {component!r}")
