"""Run metrics: power factors (eqs. PCF, NPCF, CF), tracking errors, settling, chattering,
saturation and status. Accumulated inside the time loop (``Acc``) and finished at the end."""
from typing import NamedTuple

import jax.numpy as jnp

# Status codes of a draw: failure is data, never an exception inside jit.
OK, DIVERGED, SINGULAR, NONFINITE = 0, 1, 2, 3
STATUS_NAMES = {OK: "ok", DIVERGED: "diverged", SINGULAR: "singular_attitude", NONFINITE: "non_finite"}


class Acc(NamedTuple):
    pos_sq: jnp.ndarray  # sum of |p - p_d|^2 over the evaluation window
    att_sq: jnp.ndarray
    pos_max: jnp.ndarray
    att_max: jnp.ndarray
    n_eval: jnp.ndarray
    last_out: jnp.ndarray  # last time (s) the error was outside the settling band
    power: jnp.ndarray  # integral of sqrt(sum omega^4) dt, whole run
    tv: jnp.ndarray  # (nu,) total variation of u_cmd over the evaluation window
    sat_omega: jnp.ndarray  # plant steps with a rotor-speed limit binding
    sat_angle: jnp.ndarray
    n_plant: jnp.ndarray


def acc_init(nu, dtype):
    z = jnp.zeros((), dtype)
    return Acc(z, z, z, z, z, z, z, jnp.zeros(nu, dtype), z, z, z)


def pcf_integrand(omega):
    """(omega_1^4 + ... + omega_4^4)^(1/2) = ||v|| (eq. normv)."""
    w2 = omega * omega
    return jnp.sqrt(jnp.sum(w2 * w2))


def npcf_from_pcf(pcf, p):
    """NPCF = 2 k_f / (m g) PCF (eq. NPCF)."""
    return 2.0 * p.k_f / (p.m * p.g) * pcf


def cf(npcf_1, npcf_2):
    """Comparison factor, % (eq. CF)."""
    return 200.0 * abs(npcf_1 - npcf_2) / (npcf_1 + npcf_2)


def finish(acc: Acc, p_plant, duration, window, nu_omega=4):
    """Scalars of one run from its accumulators."""
    n = jnp.maximum(acc.n_eval, 1.0)
    pcf = acc.power / duration
    tv = acc.tv / window
    rad2deg = 180.0 / jnp.pi
    out = dict(
        rms_pos=jnp.sqrt(acc.pos_sq / n), max_pos=acc.pos_max,
        rms_att_deg=jnp.sqrt(acc.att_sq / n) * rad2deg, max_att_deg=acc.att_max * rad2deg,
        settling_time=acc.last_out, pcf=pcf, npcf=npcf_from_pcf(pcf, p_plant),
        chatter_omega=tv[:nu_omega].mean(), chatter_beta=tv[nu_omega:nu_omega + 4].mean() * rad2deg,
        sat_omega_frac=acc.sat_omega / jnp.maximum(acc.n_plant, 1.0),
        sat_angle_frac=acc.sat_angle / jnp.maximum(acc.n_plant, 1.0),
    )
    if tv.shape[0] > nu_omega + 4:
        out["chatter_gamma"] = tv[nu_omega + 4:].mean() * rad2deg
    return out
