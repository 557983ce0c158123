"""Reference trajectories: the paper's maneuvers 1-4, a 360 deg flip and a nose-up hover, and
user sinusoids, hovers, helices and flips.

Every reference is one family, per axis of xbar = [X, Y, Z, phi, theta, psi]:
    x_d(t) = offset + rate t + amplitude sin(omega t + phase),
with analytic first and second derivatives. A trajectory is a pytree of (6,) arrays, so a
sweep over maneuvers needs no recompilation. Angles are in rad.
"""
from __future__ import annotations

import math
from typing import NamedTuple

import jax.numpy as jnp
import numpy as np

from . import elementary

DEG = math.pi / 180.0


class Trajectory(NamedTuple):
    offset: jnp.ndarray  # (6,) m or rad
    rate: jnp.ndarray  # (6,) m/s or rad/s
    amplitude: jnp.ndarray  # (6,) m or rad
    omega: jnp.ndarray  # (6,) rad/s
    phase: jnp.ndarray  # (6,) rad


def reference(traj: Trajectory, t):
    """(x_d, x_d', x_d'') at time t, each (6,)."""
    arg = traj.omega * t + traj.phase
    s, c = elementary.sincos(arg)
    xd = traj.offset + traj.rate * t + traj.amplitude * s
    xd_dot = traj.rate + traj.amplitude * traj.omega * c
    xd_ddot = -traj.amplitude * traj.omega**2 * s
    return xd, xd_dot, xd_ddot


def _vec(x, name):
    a = np.broadcast_to(np.asarray(x, dtype=float), (6,)).copy() if np.ndim(x) == 0 else np.asarray(x, float)
    if a.shape != (6,) or not np.all(np.isfinite(a)):
        raise ValueError(f"trajectory field {name!r} must be a finite number or 6 numbers, got {x!r}")
    return a


def make(offset=0.0, rate=0.0, amplitude=0.0, omega=0.0, phase=0.0) -> Trajectory:
    return Trajectory(*(_vec(v, n) for v, n in zip((offset, rate, amplitude, omega, phase), Trajectory._fields)))


def sinusoid(amplitude, omega, phase=0.0, offset=0.0) -> Trajectory:
    """Per-axis sinusoid (attitude entries in rad)."""
    return make(offset=offset, amplitude=amplitude, omega=omega, phase=phase)


def hover(position=(0.0, 0.0, 2.0), attitude_deg=(0.0, 0.0, 0.0)) -> Trajectory:
    """Constant pose."""
    return make(offset=np.concatenate([np.asarray(position, float), np.asarray(attitude_deg, float) * DEG]))


def helix(radius=2.0, height=3.0, period=30.0, center=(0.0, 0.0), z0=0.0,
          roll_amplitude_deg=30.0, roll_omega=2 * math.pi / 15.0) -> Trajectory:
    """Maneuver 4: one turn of a helix of ``radius`` (m) rising ``height`` (m) in ``period`` (s),
    starting at (cx + radius, cy, z0); the heading psi = Omega t + pi points at the helix axis;
    roll phi = roll_amplitude sin(roll_omega t). The paper gives no roll frequency: the default
    2 pi / 15 rad/s is two roll cycles per turn."""
    if radius <= 0 or period <= 0:
        raise ValueError(f"helix radius and period must be positive, got radius={radius}, period={period}")
    Om = 2 * math.pi / period
    return make(
        offset=[center[0], center[1], z0, 0.0, 0.0, math.pi],
        rate=[0.0, 0.0, height / period, 0.0, 0.0, Om],
        amplitude=[radius, radius, 0.0, roll_amplitude_deg * DEG, 0.0, 0.0],
        omega=[Om, Om, 0.0, roll_omega, 0.0, 0.0],
        phase=[math.pi / 2, 0.0, 0.0, 0.0, 0.0, 0.0],
    )


def flip(period=20.0, position=(0.0, 0.0, 2.0), axis=1) -> Trajectory:
    """A slow 360 deg flip about body-axis angle ``axis`` (0 roll, 1 pitch, 2 yaw) in ``period``
    (s) while holding ``position``: angle(t) = Omega t - sin(Omega t), Omega = 2 pi / period, which
    starts and ends at rest (rate Omega (1 - cos Omega t)). It passes theta = 90 deg, so it needs
    ``attitude: so3``; flights longer than ``period`` flip again."""
    if period <= 0 or axis not in (0, 1, 2):
        raise ValueError(f"flip period must be positive and axis 0, 1 or 2, got period={period}, axis={axis}")
    Om = 2 * math.pi / period
    rate, amp, om = np.zeros(6), np.zeros(6), np.zeros(6)
    rate[3 + axis], amp[3 + axis], om[3 + axis] = Om, -1.0, Om
    return make(offset=np.concatenate([np.asarray(position, float), np.zeros(3)]), rate=rate, amplitude=amp,
                omega=om)


MANEUVERS = {
    # Maneuver 1: sinusoidal translation without rotation.
    "m1": lambda: make(offset=[0, 0, 2, 0, 0, 0], amplitude=[1, 1, 0, 0, 0, 0], omega=[0.4, 0.4, 0, 0, 0, 0]),
    # Maneuver 2: hover with attitude (20, 25, 90) deg.
    "m2": lambda: hover((0.0, 0.0, 2.0), (20.0, 25.0, 90.0)),
    # Maneuver 3: simultaneous sinusoidal translation and rotation.
    "m3": lambda: make(amplitude=[1, 1, 1, 20 * DEG, 20 * DEG, 20 * DEG], omega=[0.4, 0.4, 0.4, 0.3, 0.3, 0.3]),
    # Maneuver 4: helix with heading to its axis and a 30 deg sinusoidal roll.
    "m4": helix,
    # Omniorientational flight (issue 16; needs attitude: so3): the 360 deg pitch flip and a
    # nose-up hover at theta = 90 deg, both at (0, 0, 2) m.
    "flip": flip,
    "hover_90": lambda: hover((0.0, 0.0, 2.0), (0.0, 90.0, 0.0)),
}

BUILDERS = {"sinusoid": sinusoid, "hover": hover, "helix": helix, "flip": flip}


def maneuver_key(name: str) -> str:
    """The canonical key of a named maneuver ('Maneuver 3', 'maneuver_3' -> 'm3'), or the name
    unchanged when it names none."""
    if name.strip().lower() in MANEUVERS:
        return name.strip().lower()
    key = name.strip().lower().replace("maneuver", "m").replace("_", "").replace(" ", "")
    return key if key in MANEUVERS else name


def get_maneuver(spec) -> Trajectory:
    """A Trajectory from a name ('m1'..'m4', 'maneuver3', 'flip', 'hover_90') or a dict
    {kind: sinusoid|hover|helix|flip, ...}."""
    if isinstance(spec, Trajectory):
        return spec
    if isinstance(spec, str):
        key = maneuver_key(spec)
        if key not in MANEUVERS:
            raise ValueError(f"unknown maneuver {spec!r}; expected one of {sorted(MANEUVERS)} or a dict with kind "
                             f"in {sorted(BUILDERS)}")
        return MANEUVERS[key]()
    if isinstance(spec, dict):
        kind = spec.get("kind")
        if kind not in BUILDERS:
            raise ValueError(f"unknown maneuver kind {kind!r}; expected one of {sorted(BUILDERS)}")
        args = {k: v for k, v in spec.items() if k != "kind"}
        try:
            return BUILDERS[kind](**args)
        except TypeError as err:
            raise ValueError(f"maneuver {kind!r}: {err}") from None
    raise ValueError(f"a maneuver is a name or a mapping, got {type(spec).__name__}")


def reference_fn(spec):
    """t -> (x_d, x_d', x_d'') for a maneuver spec (the API that external plants use)."""
    traj = Trajectory(*(jnp.asarray(a) for a in get_maneuver(spec)))
    return lambda t: reference(traj, t)
