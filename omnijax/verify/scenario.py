"""The flight both MuJoCo cross-checks fly (``compare``, ``gyroscopic``): the SMC on maneuver 3,
starting on the reference of t = 0 (pose and velocity, as omnijax's rollout), float64 numpy state
x = [p, o, p', o'] (12,) (m, rad, m/s, rad/s)."""
from __future__ import annotations

import numpy as np

INITIAL = "reference"  # as omnijax.rollout's default: on x_d(0), x_d'(0); 'rest': zero velocity


def reference_fn():
    """t -> (x_d, x_d', x_d'') of maneuver 3."""
    from ..trajectories import reference_fn

    return reference_fn("m3")


def controller(cfg, params, robust):
    """The SMC for ``cfg`` with the nominal ``params``; ``robust`` False: k = 0 (the paper's Simscape check)."""
    from ..control import make_controller

    return make_controller("smc", cfg, params, gains=None, robust=robust)


def initial_state(ref_fn, initial=None):
    """x0 at the reference pose of t = 0, with the reference velocity ('reference') or at rest."""
    initial = INITIAL if initial is None else initial
    if initial not in ("reference", "rest"):
        raise ValueError(f"initial = {initial!r}: expected 'reference' or 'rest'")
    xd, xd_dot, _ = ref_fn(0.0)
    v0 = np.asarray(xd_dot, dtype=np.float64) if initial == "reference" else np.zeros(6)
    return np.concatenate([np.asarray(xd, dtype=np.float64), v0])
