"""The four airframes: rotor frames R_n, the maps u <-> v, the body wrench and G_b.

A configuration is data: for each rotor, the rotations that make R_n (section
"Coordinate Systems"), and where the components of omega_n^2 R_n^T e_z sit in the
virtual input v (eqs. affinev, affinev2). Everything else is derived from that data,
so a new airframe is one more entry in ``CONFIGS``.

u = [omega_1..4, beta_1..4] (8) or [omega_1..4, beta_1..4, gamma_1..4] (12), rad/s and rad.
"""
from __future__ import annotations

from dataclasses import dataclass

import jax.numpy as jnp
import numpy as np

from . import frames
from .params import Params

DRAG_SIGN = np.array([-1.0, 1.0, -1.0, 1.0])  # eq. (tau tot): -tau_1, +tau_2, -tau_3, +tau_4
SPIN_SIGN = -DRAG_SIGN  # rotor n spins about +SPIN_SIGN[n] R_n^T e_z (reaction torque opposes it)
ARM_DIR = np.array([[1.0, 0.0], [-1.0, 0.0], [0.0, -1.0], [0.0, 1.0]])  # r_n = [l*ARM_DIR, e]


@dataclass(frozen=True)
class Configuration:
    """One airframe. ``rotations[n]`` lists (axis, angle) factors of R_n from left to right;
    ``axis_map[n]`` gives, for the x, y, z components of omega_n^2 R_n^T e_z, the signed
    1-based index into v (0: always zero)."""

    name: str
    nv: int  # 8 (beta only) or 12 (beta and gamma)
    rotations: tuple
    axis_map: tuple

    @property
    def nu(self) -> int:
        return self.nv

    @property
    def P(self) -> np.ndarray:
        """(4, 3, nv) constant selection: omega_n^2 R_n^T e_z = P[n] v."""
        P = np.zeros((4, 3, self.nv))
        for n, comps in enumerate(self.axis_map):
            for k, idx in enumerate(comps):
                if idx:
                    P[n, k, abs(idx) - 1] = np.sign(idx)
        return P

    @property
    def angle_names(self) -> tuple:
        return ("beta",) if self.nv == 8 else ("beta", "gamma")

    @property
    def input_names(self) -> tuple:
        return tuple(f"{a}_{i}" for a in ("omega",) + self.angle_names for i in range(1, 5))


CONFIGS = {
    c.name: c
    for c in (
        Configuration(
            "hedral", 8,
            rotations=((("y", "beta"),), (("y", "beta"),), (("x", "beta"),), (("x", "beta"),)),
            axis_map=((1, 0, 5), (2, 0, 6), (0, -3, 7), (0, -4, 8)),
        ),
        Configuration(
            "tilt", 8,
            rotations=((("x", "beta"),), (("x", "beta"),), (("y", "beta"),), (("y", "beta"),)),
            axis_map=((0, -1, 5), (0, -2, 6), (3, 0, 7), (4, 0, 8)),
        ),
        Configuration(
            "half_tilt", 8,
            rotations=((("x", "beta"),),) * 4,
            axis_map=((0, -1, 5), (0, -2, 6), (0, -3, 7), (0, -4, 8)),
        ),
        Configuration(
            "tilt_hedral", 12,
            rotations=((("y", "beta"), ("x", "gamma")),) * 2 + ((("x", "beta"), ("y", "gamma")),) * 2,
            axis_map=((1, -5, 9), (2, -6, 10), (7, -3, 11), (8, -4, 12)),
        ),
    )
}


def get_config(name: str) -> Configuration:
    """Look up a configuration by name ('Hedral', 'tilt-hedral', 'half_tilt', ...)."""
    key = str(name).strip().lower().replace("-", "_").replace(" ", "_")
    if key not in CONFIGS:
        raise ValueError(f"unknown configuration {name!r}; expected one of {sorted(CONFIGS)}")
    return CONFIGS[key]


def split_u(cfg: Configuration, u):
    """(omega (4,), beta (4,), gamma (4,) or None)."""
    return u[0:4], u[4:8], (u[8:12] if cfg.nv == 12 else None)


def forward(cfg: Configuration, u):
    """u -> v, eqs. (affinev) and (affinev2)."""
    w2 = u[0:4] ** 2
    sb, cb = jnp.sin(u[4:8]), jnp.cos(u[4:8])
    if cfg.nv == 8:
        return jnp.concatenate([w2 * sb, w2 * cb])
    sg, cg = jnp.sin(u[8:12]), jnp.cos(u[8:12])
    return jnp.concatenate([w2 * sb, w2 * cb * sg, w2 * cb * cg])


def inverse(cfg: Configuration, v):
    """v -> u, the exact inverse of ``forward`` (eq. ucomp; NOTES point 2 for Tilt-Hedral).

    atan2 keeps a negative vertical component on its own side; omega >= 0 always."""
    if cfg.nv == 8:
        a, c = v[0:4], v[4:8]
        beta = jnp.arctan2(a, c)
        omega = jnp.sqrt(jnp.sqrt(a * a + c * c))
        return jnp.concatenate([omega, beta])
    a, b, c = v[0:4], v[4:8], v[8:12]
    bc = b * b + c * c
    gamma = jnp.arctan2(b, c)
    beta = jnp.arctan2(a, jnp.sqrt(bc))
    omega = jnp.sqrt(jnp.sqrt(a * a + bc))
    return jnp.concatenate([omega, beta, gamma])


def rotor_frames(cfg: Configuration, u):
    """R_n (4, 3, 3) from the configuration's rotation sequence (section "Coordinate Systems")."""
    _, beta, gamma = split_u(cfg, u)
    angles = {"beta": beta, "gamma": gamma}
    R = {"x": frames.Rx, "y": frames.Ry, "z": frames.Rz}
    out = []
    for n, seq in enumerate(cfg.rotations):
        M = jnp.eye(3, dtype=u.dtype)
        for axis, ang in seq:
            M = M @ R[axis](angles[ang][n])
        out.append(M)
    return jnp.stack(out)


def rotor_axes(cfg: Configuration, u):
    """Unit thrust axes R_n^T e_z in body coordinates, (4, 3), via the v-structure."""
    unit = u.at[0:4].set(1.0)
    return jnp.einsum("nkj,j->nk", jnp.asarray(cfg.P, u.dtype), forward(cfg, unit))


def arms(p: Params):
    """r_n, CoG to rotor n, (4, 3): [l,0,e], [-l,0,e], [0,-l,e], [0,l,e]."""
    d = jnp.asarray(ARM_DIR, dtype=p.l.dtype)
    return jnp.concatenate([p.l * d, jnp.broadcast_to(p.e, (4, 1))], axis=1)


def G_b(cfg: Configuration, p: Params):
    """Body wrench per unit v, (6, nv): wrench_B = G_b v. Forces k_f sum P_n v; moments
    sum (k_f [r_n]x + s_n k_m) P_n v (eqs. f tot, moment tot, tau tot, with R_n^T: NOTES 1)."""
    P = jnp.asarray(cfg.P, dtype=p.k_f.dtype)  # (4, 3, nv)
    r = arms(p)
    force = p.k_f * P.sum(axis=0)
    rx = jnp.stack([frames.cross(r[n], P[n]) for n in range(4)])  # (4, 3, nv)
    drag = jnp.asarray(DRAG_SIGN, P.dtype)[:, None, None] * P
    moment = p.k_f * rx.sum(axis=0) + p.k_m * drag.sum(axis=0)
    return jnp.concatenate([force, moment], axis=0)


def wrench(cfg: Configuration, p: Params, u):
    """[force_B; moment_B] about the CoG from actuator values u, (6,)."""
    return G_b(cfg, p) @ forward(cfg, u)


def rank(cfg: Configuration, p: Params | None = None) -> int:
    """Numerical rank of G_b (scaled by 1/k_f so that the tolerance is meaningful)."""
    from .params import default_params

    p = default_params(jnp.float32) if p is None else p
    M = np.asarray(G_b(cfg, p), dtype=np.float64) / float(p.k_f)
    return int(np.linalg.matrix_rank(M, tol=1e-5))


def require_full_rank(cfg: Configuration, what: str = "a fully-actuated controller") -> None:
    """Raise a clear error for an under-actuated airframe (Half-Tilt: rank 5)."""
    r = rank(cfg)
    if r < 6:
        raise ValueError(
            f"configuration {cfg.name!r} is under-actuated: rank(G_b) = {r} < 6, so {what} "
            f"cannot track all six degrees of freedom (see the paper's 'Control Allocation')"
        )
