"""Airframes: rotor frames R_n, the maps u <-> v, the body wrench and G_b.

A configuration is data: for each rotor, the rotations that make R_n (section
"Coordinate Systems"), its arm and spin, and where the components of omega_n^2 R_n^T e_z sit
in the virtual input v (eqs. affinev, affinev2). Everything else is derived from that data,
so a new airframe is one file in ``omnijax/airframes`` that calls ``register`` (docs/EXTENDING.md).

u = [omega_1..N, beta_1..N(, gamma_1..N)], rad/s and rad: the paper's four have N = 4 and 8 or
12 inputs; a fixed-tilt airframe has N inputs (v = omega^2).
"""
from __future__ import annotations

import functools
from dataclasses import dataclass

import jax.numpy as jnp
import numpy as np

from . import elementary, frames, fusion
from .params import Params

QUAD_ARMS = ((1.0, 0.0), (-1.0, 0.0), (0.0, -1.0), (0.0, 1.0))  # r_n = [l*ARM_DIR, e] of the paper's four
QUAD_SPIN = (1.0, -1.0, 1.0, -1.0)  # eq. (tau tot): -tau_1, +tau_2, -tau_3, +tau_4 (drag opposes the spin)


@dataclass(frozen=True)
class Configuration:
    """One airframe: ``n_rotors`` rotors, each with the rotations that make R_n (section
    "Coordinate Systems") listed as (axis, angle) factors from left to right, where an angle is
    a servo's name ('beta', 'gamma': an input) or a number (rad: a fixed tilt). ``axis_map[n]``
    gives, for the x, y, z components of omega_n^2 R_n^T e_z, the signed 1-based index into v
    (0: always zero; eqs. affinev, affinev2); a rotor without servos has v_n = omega_n^2 and
    ``axis_map`` None. ``arms[n]`` is the arm's direction in the body x-y plane (r_n = [l arms_n, e])
    and ``spin[n]`` = +-1 the sense in which rotor n turns about R_n^T e_z (its drag torque opposes it).

    u = [omega_1..N, beta_1..N(, gamma_1..N)] (rad/s, rad): N, 2N or 3N inputs, nu = nv."""

    name: str
    nv: int  # inputs: n_rotors x (1 + number of servo angles per rotor)
    rotations: tuple
    axis_map: tuple | None = None
    n_rotors: int = 4
    arms: tuple = QUAD_ARMS
    spin: tuple = QUAD_SPIN

    def __post_init__(self):
        n = self.n_rotors
        if self.nv not in (n, 2 * n, 3 * n):
            raise ValueError(f"airframe {self.name!r}: nv = {self.nv} must be n_rotors x 1, 2 or 3 (n_rotors = {n})")
        for field in ("rotations", "arms", "spin"):
            if len(getattr(self, field)) != n:
                raise ValueError(f"airframe {self.name!r}: {field} has {len(getattr(self, field))} entries "
                                 f"for {n} rotors")
        if self.nv > n and (self.axis_map is None or len(self.axis_map) != n):
            raise ValueError(f"airframe {self.name!r}: a servo airframe needs one axis_map entry per rotor")

    @property
    def nu(self) -> int:
        return self.nv

    @property
    def n_servos(self) -> int:
        """Servo inputs (nu - n_rotors): 0 for fixed rotors."""
        return self.nv - self.n_rotors

    @property
    def omega(self) -> slice:
        """Where the rotor speeds sit in u."""
        return slice(0, self.n_rotors)

    @property
    def servos(self) -> slice:
        """Where the servo angles sit in u (empty for fixed rotors)."""
        return slice(self.n_rotors, self.nv)

    @property
    def drag(self) -> np.ndarray:
        """(N,) signs of the drag torques about R_n^T e_z (eq. tau tot): -spin."""
        return -np.asarray(self.spin, dtype=float)

    @property
    def P(self) -> np.ndarray:
        """(N, 3, nv) constant selection: omega_n^2 R_n^T e_z = P[n] v."""
        n_r = self.n_rotors
        P = np.zeros((n_r, 3, self.nv))
        if self.axis_map is None:  # fixed rotors: v_n = omega_n^2 along the constant axis
            for n, axis in enumerate(self.fixed_axes):
                P[n, :, n] = axis
            return P
        for n, comps in enumerate(self.axis_map):
            for k, idx in enumerate(comps):
                if idx:
                    P[n, k, abs(idx) - 1] = np.sign(idx)
        return P

    @property
    def fixed_axes(self) -> np.ndarray:
        """(N, 3) R_n^T e_z of rotors without servos, from their constant rotations."""
        axes = []
        for seq in self.rotations:
            M = np.eye(3)
            for axis, ang in seq:
                M = M @ _rot_np(axis, float(ang))
            axes.append(M[2])  # R_n^T e_z: the third row of R_n
        return np.asarray(axes)

    @property
    def angle_names(self) -> tuple:
        """The servo angles of each rotor: (), ('beta',) or ('beta', 'gamma')."""
        return ("beta", "gamma")[: self.nv // self.n_rotors - 1]

    @property
    def input_names(self) -> tuple:
        return tuple(f"{a}_{i}" for a in ("omega",) + self.angle_names for i in range(1, self.n_rotors + 1))


_ROT = {"x": frames.Rx, "y": frames.Ry, "z": frames.Rz}


def _rot_np(axis: str, a: float) -> np.ndarray:
    """``frames.Rx/Ry/Rz`` (passive) in numpy, for constant angles (no tracing)."""
    c, s = np.cos(a), np.sin(a)
    i, j = {"x": (1, 2), "y": (2, 0), "z": (0, 1)}[axis]
    M = np.eye(3)
    M[i, i], M[i, j], M[j, i], M[j, j] = c, s, -s, c
    return M
CONFIGS: dict = {}


def register(cfg: Configuration) -> Configuration:
    """Add an airframe to ``CONFIGS`` (one file per airframe in ``omnijax/airframes``)."""
    if cfg.name in CONFIGS and CONFIGS[cfg.name] != cfg:
        raise ValueError(f"an airframe named {cfg.name!r} is already registered")
    CONFIGS[cfg.name] = cfg
    return cfg


def get_config(name: str) -> Configuration:
    """Look up a configuration by name ('Hedral', 'tilt-hedral', 'half_tilt', ...)."""
    key = str(name).strip().lower().replace("-", "_").replace(" ", "_")
    if key not in CONFIGS:
        raise ValueError(f"unknown configuration {name!r}; expected one of {sorted(CONFIGS)}")
    return CONFIGS[key]


def split_u(cfg: Configuration, u):
    """(omega (N,), beta (N,) or None, gamma (N,) or None)."""
    n = cfg.n_rotors
    return u[0:n], (u[n:2 * n] if cfg.nv >= 2 * n else None), (u[2 * n:3 * n] if cfg.nv == 3 * n else None)


def forward(cfg: Configuration, u):
    """u -> v, eqs. (affinev) and (affinev2); v = omega^2 for fixed rotors."""
    omega, beta, gamma = split_u(cfg, u)
    w2 = omega ** 2
    if beta is None:
        return w2
    sb, cb = elementary.sincos(beta)
    if gamma is None:
        return jnp.concatenate([w2 * sb, w2 * cb])
    sg, cg = elementary.sincos(gamma)
    return jnp.concatenate([w2 * sb, w2 * cb * sg, w2 * cb * cg])


def inverse(cfg: Configuration, v):
    """v -> u, the exact inverse of ``forward`` (eq. ucomp; NOTES point 2 for Tilt-Hedral).

    atan2 keeps a negative vertical component on its own side; omega >= 0 always. A fixed rotor
    cannot thrust backwards: omega = sqrt(max(v, 0)). Kept (``fusion.kept``): computed once."""
    return fusion.kept(lambda v: _inverse(cfg, v), v)


def _inverse(cfg: Configuration, v):
    n = cfg.n_rotors
    if cfg.nv == n:
        return jnp.sqrt(jnp.maximum(v, 0.0))
    if cfg.nv == 2 * n:
        a, c = v[0:n], v[n:2 * n]
        beta = elementary.atan2(a, c)
        omega = jnp.sqrt(jnp.sqrt(a * a + c * c))
        return jnp.concatenate([omega, beta])
    a, b, c = v[0:n], v[n:2 * n], v[2 * n:3 * n]
    bc = b * b + c * c
    gamma = elementary.atan2(b, c)
    beta = elementary.atan2(a, jnp.sqrt(bc))
    omega = jnp.sqrt(jnp.sqrt(a * a + bc))
    return jnp.concatenate([omega, beta, gamma])


def rotor_frames(cfg: Configuration, u):
    """R_n (N, 3, 3) from the configuration's rotation sequence (section "Coordinate Systems")."""
    _, beta, gamma = split_u(cfg, u)
    angles = {"beta": beta, "gamma": gamma}
    out = []
    for n, seq in enumerate(cfg.rotations):
        M = jnp.eye(3, dtype=u.dtype)
        for axis, ang in seq:
            M = M @ _ROT[axis](angles[ang][n] if isinstance(ang, str) else jnp.asarray(ang, u.dtype))
        out.append(M)
    return jnp.stack(out)


def rotor_axes(cfg: Configuration, u):
    """Unit thrust axes R_n^T e_z in body coordinates, (N, 3), via the v-structure."""
    unit = u.at[cfg.omega].set(1.0)
    return jnp.einsum("nkj,j->nk", jnp.asarray(cfg.P, u.dtype), forward(cfg, unit))


def arms(cfg: Configuration, p: Params):
    """r_n, CoG to rotor n, (N, 3): [l arms_n, e] (the paper's four: [l,0,e], [-l,0,e], [0,-l,e], [0,l,e])."""
    d = jnp.asarray(cfg.arms, dtype=p.l.dtype)
    return jnp.concatenate([p.l * d, jnp.broadcast_to(p.e, (cfg.n_rotors, 1))], axis=1)


def G_b(cfg: Configuration, p: Params):
    """Body wrench per unit v, (6, nv): wrench_B = G_b v. Forces k_f sum P_n v; moments
    sum (k_f [r_n]x + s_n k_m) P_n v (eqs. f tot, moment tot, tau tot, with R_n^T: NOTES 1)."""
    P = jnp.asarray(cfg.P, dtype=p.k_f.dtype)  # (N, 3, nv)
    r = arms(cfg, p)
    force = p.k_f * P.sum(axis=0)
    rx = jnp.stack([frames.cross(r[n], P[n]) for n in range(cfg.n_rotors)])  # (N, 3, nv)
    drag = jnp.asarray(cfg.drag, P.dtype)[:, None, None] * P
    moment = p.k_f * rx.sum(axis=0) + p.k_m * drag.sum(axis=0)
    return jnp.concatenate([force, moment], axis=0)


@functools.cache
def G_b_terms(cfg: Configuration) -> np.ndarray:
    """(4, 6, nv) constant matrices T with G_b = k_f T_0 + k_f l T_1 + k_f e T_2 + k_m T_3 (``G_b``):
    the forces sum P_n, and the moments sum [arms_n, 0]x P_n, sum [e_z]x P_n and sum drag_n P_n."""
    P, z = cfg.P, np.zeros((3, cfg.nv))
    arms = [np.array([a[0], a[1], 0.0]) for a in cfg.arms]
    cross = lambda r, M: np.cross(r, M.T).T  # noqa: E731  r x each column of M (3, nv)
    return np.stack([np.concatenate([P.sum(axis=0), z]),
                     np.concatenate([z, sum(cross(arms[n], P[n]) for n in range(cfg.n_rotors))]),
                     np.concatenate([z, sum(cross(np.array([0.0, 0.0, 1.0]), P[n]) for n in range(cfg.n_rotors))]),
                     np.concatenate([z, sum(cfg.drag[n] * P[n] for n in range(cfg.n_rotors))])])


@functools.cache
def G_b_pattern(cfg: Configuration) -> tuple:
    """(6, nv) nested tuples of bools: where ``G_b`` can be nonzero, for any parameters: an entry
    that is zero in all of its terms (``G_b_terms``) is zero for every draw (Hedral: 24 of its 48 entries)."""
    nonzero = np.any(np.abs(G_b_terms(cfg)) > 1e-12, axis=0)
    return tuple(tuple(bool(b) for b in row) for row in nonzero)


def G_b_host(cfg: Configuration, p: Params) -> np.ndarray:
    """``G_b`` in float64 numpy from its terms (``G_b_terms``): for checks on the host, nothing compiled."""
    kf, km, arm, e = (float(x) for x in (p.k_f, p.k_m, p.l, p.e))
    T = G_b_terms(cfg)
    return kf * T[0] + kf * arm * T[1] + kf * e * T[2] + km * T[3]


def G_b_entries(cfg: Configuration, p: Params) -> tuple:
    """``G_b`` as nested tuples (row, column) of scalars, None where it is zero for every draw
    (``G_b_pattern``): the wrench G_b v then skips them (``plant.actuation``)."""
    Gb = G_b(cfg, p)
    return tuple(tuple(Gb[i, j] if nz else None for j, nz in enumerate(row)) for i, row in enumerate(G_b_pattern(cfg)))


def wrench(cfg: Configuration, p: Params, u):
    """[force_B; moment_B] about the CoG from actuator values u, (6,)."""
    return G_b(cfg, p) @ forward(cfg, u)


def hover_command(cfg: Configuration, p: Params):
    """u of a level hover at rest (servos at 0): the min-norm v for the wrench [0, 0, m g, 0, 0, 0]."""
    from .control.allocation import min_norm_solve

    w = jnp.zeros(6, p.m.dtype).at[2].set(p.m * p.g)
    return inverse(cfg, min_norm_solve(G_b(cfg, p), w, scale=p.k_f))


def rank(cfg: Configuration, p: Params | None = None) -> int:
    """Numerical rank of G_b (scaled by 1/k_f so that the tolerance is meaningful)."""
    from .params import default_params

    p = default_params(jnp.float32) if p is None else p
    return int(np.linalg.matrix_rank(G_b_host(cfg, p) / float(p.k_f), tol=1e-5))


@functools.cache
def nominal_rank(cfg: Configuration) -> int:
    """``rank(cfg)`` at the paper's parameters, computed once per airframe (every cell asks)."""
    return rank(cfg)


def require_full_rank(cfg: Configuration, what: str = "a fully-actuated controller") -> None:
    """Raise a clear error for an under-actuated airframe (Half-Tilt: rank 5)."""
    r = nominal_rank(cfg)
    if r < 6:
        raise ValueError(
            f"configuration {cfg.name!r} is under-actuated: rank(G_b) = {r} < 6, so {what} "
            f"cannot track all six degrees of freedom (see the paper's 'Control Allocation')"
        )


from . import airframes  # noqa: E402, F401  (registers every airframe module; they import this one)
