"""Physical parameters of the airframe as a pytree of arrays (paper, table "Parameter values").

Every field is an array leaf, so a Monte Carlo draw can carry its own values and
``jax.vmap`` over draws never recompiles.
"""
from __future__ import annotations

from typing import NamedTuple

import jax.numpy as jnp
import numpy as np

from . import precision


class Params(NamedTuple):
    """Rigid-body and propeller parameters (SI units)."""

    g: jnp.ndarray  # m/s^2, gravitational acceleration
    m: jnp.ndarray  # kg, mass
    l: jnp.ndarray  # m, arm length (CoG to thrust point, along the arm)
    e: jnp.ndarray  # m, CoG eccentricity (thrust point above the CoG, body z)
    J: jnp.ndarray  # kg m^2, (3,) principal moments of inertia Ixx, Iyy, Izz
    k_f: jnp.ndarray  # N s^2, thrust coefficient, f = k_f omega^2
    k_m: jnp.ndarray  # N m s^2, drag-torque coefficient, tau = k_m omega^2
    J_r: jnp.ndarray  # kg m^2, rotor + propeller inertia about its spin axis (gyroscopic term)


PAPER = dict(g=9.81, m=1.0, l=0.3, e=0.05, J=(10e-3, 10e-3, 17e-3), k_f=6e-6, k_m=4e-7, J_r=3e-5)
"""The paper's values. ``J_r`` is not in the paper: 3e-5 kg m^2 is a typical value for a
10-inch propeller with its motor bell, used only when the gyroscopic term is switched on."""


def default_params(dtype=jnp.float32, **overrides) -> Params:
    """The paper's parameters, with ``overrides`` (same names), validated."""
    unknown = set(overrides) - set(Params._fields)
    if unknown:
        raise ValueError(f"unknown parameter(s) {sorted(unknown)}; expected some of {list(Params._fields)}")
    values = {**PAPER, **overrides}
    validate(values)
    return Params(**{k: precision.array(values[k], dtype) for k in Params._fields})


def validate(values) -> None:
    """Raise ``ValueError`` naming the field when a parameter is non-finite or out of range."""
    if isinstance(values, Params):
        values = values._asdict()
    positive = ("g", "m", "l", "J", "k_f", "k_m")
    for name in Params._fields:
        arr = np.asarray(values[name], dtype=float)
        if name == "J" and arr.shape[-1:] != (3,):
            raise ValueError(f"parameter J must have 3 entries (Ixx, Iyy, Izz), got shape {arr.shape}")
        if not np.all(np.isfinite(arr)):
            raise ValueError(f"parameter {name} must be finite, got {arr.tolist()}")
        if name in positive and not np.all(arr > 0):
            raise ValueError(f"parameter {name} must be positive, got {arr.tolist()}")
        if name == "J_r" and not np.all(arr >= 0):
            raise ValueError(f"parameter J_r must be non-negative, got {arr.tolist()}")


def hover_speed(p: Params):
    """omega_h = sqrt(m g / (4 k_f)), rad/s: the rotor speed of a level hover with beta = 0."""
    return jnp.sqrt(p.m * p.g / (4.0 * p.k_f))
