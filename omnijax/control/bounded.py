"""Bound-aware allocation: the minimum-norm v with G_b v = w inside the actuator bounds.

The paper's allocation (eq. psudo2) is v* = G_b^+ w, then u = inverse(v*) (eq. ucomp), clamped
by the actuators. It treats omega^2 and the sines and cosines of the servo angles as free, so
near the edge of a servo range the clamp changes the wrench (Tilt-Hedral at (10, 85, 30) deg:
gamma_1 = 166.5 deg, clamped to 90 deg, diverges). Here the bounds are mapped into v,

    C_n = { v_n : omega_lo <= |v_n|^(1/2) <= omega_hi,  servo angles of v_n within [lo, hi] }

per rotor n (v_n = omega_n^2 R_n^T e_z: (a_n, c_n) for 8 inputs, (a_n, b_n, c_n) for 12, the
scalar omega_n^2 for a fixed rotor), and

    v = argmin ||v||^2  subject to  G_b v = w,  v in C = C_1 x ... x C_N            (1)

is the allocation. C_n is a closed convex set for ranges of at most +-90 deg and omega_lo = 0 (the
defaults). Its projection P_C is per rotor and in closed form:
- 8 inputs: beta = atan2(a, c) in [lo, hi] is a wedge of the (a, c) plane: a point outside goes
  to the foot of the perpendicular on the nearer edge ray (the origin if behind both); then the
  radius omega^2 is clipped. Cone-then-ball is the exact projection onto their intersection.
- 12 inputs: gamma = atan2(b, c) in [lo, hi] is the same wedge in the (b, c) plane (a kept);
  beta = atan2(a, |(b, c)|) in [lo, hi] is a wedge in the meridian half-plane (|(b, c)|, a);
  then the radius. With beta's range +-90 deg (the default) the beta condition is void and the
  composition is exact; with a narrower beta range it is a composition of exact projections.

Method (``solve_newton``, chosen by measurement, docs/performance.md): (1) is solved through the
dual of its penalised, row-weighted form

    min_v 1/2 ||v||^2 + 1/(2 eps) ||S (G_b v - w)||^2,  v in C                      (2)

whose optimality conditions are v = P_C(G~^T mu), G~ P_C(G~^T mu) + eps mu = S w, with G~ = S G_b
and mu in R^6. That equation in mu is piecewise linear and strongly monotone; semismooth Newton
with the Jacobian G~ D G~^T + eps I (D: the Jacobian of P_C, I, e e^T or 0 per rotor block)
solves it in 2-3 steps, each a 6x6 unrolled Cholesky. Where (1) has a solution, (2)'s differs
from it by O(eps) (wrench residual ~1e-6 N in float32, eps = 1e-8 relative); where it has none,
(2) minimises the weighted wrench error ||S (G_b v - w)|| over C, ties going to the least |v|.
S = diag(1, 1, 1, 10, 10, 10) (N and N m): a 1 N m moment error costs as much as a 10 N force
error, i.e. **attitude before position** (the moment of a 1 kg, J ~ 1e-2 kg m^2 airframe is worth
100 times the force in acceleration). Dykstra's alternating projections between {G_b v = w} and
C (``solve``) converge to the same point and are kept as the independent reference of the tests;
they need ~1000 iterations near the edge of a servo range.

Rate limits (allocation 'bounded_rate'): the bounds become [lo, hi] intersected with
u_prev +- rate dt_c (the actuator model's rates, per control period), so the command never
asks a servo or a rotor for more than it can do in one period. The annulus omega in
[omega_lo, omega_hi] with omega_lo > 0 is not convex; the same projections are used there (a
heuristic; the output is clipped into the box in any case, so the bound always holds).

The output: where u* = inverse(v*) already lies inside the bounds, u* itself (the bounded
allocation equals min-norm whenever no bound is active, to the rounding of two compiled
programs); else inverse of (2)'s v; then clipped to the bounds against rounding. Servo angles
take the shortest path: atan2 returns (-pi, pi], and an angle is moved by whole turns to the
value nearest the previous command where the range allows, so a command that crosses +-180 deg
is never swept the long way round.

Pure jnp, a fixed number of iterations, no LAPACK and no autodiff in the hot path.
"""
from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

from .. import configs, frames
from . import allocation

ALLOCATIONS = ("min_norm", "bounded", "bounded_rate")
"""min_norm: the paper's G_b^+ w (default). bounded: (1) within the range bounds. bounded_rate:
(1) within the range bounds and the actuators' rate limits over one control period."""

ITERATIONS = 40  # Dykstra iterations (reference method only)
NEWTON_STEPS = 3  # semismooth Newton steps: 3 solve every reachable case measured, 2 miss 0.15 % (docs/performance.md)
MOMENT_WEIGHT = 10.0  # S = diag(1, 1, 1, 10, 10, 10): a 1 N m moment error counts as a 10 N force error
EPS = {"float32": 1e-8, "float64": 1e-12}  # penalty eps, relative to the largest diagonal of G~ G~^T, per dtype


def get_allocation(name) -> str:
    """Validate an allocation name ('min_norm', 'min-norm', 'bounded', 'bounded_rate')."""
    key = str(name).strip().lower().replace("-", "_").replace(" ", "_")
    if key not in ALLOCATIONS:
        raise ValueError(f"unknown allocation {name!r}; expected one of {list(ALLOCATIONS)} "
                         f"(min_norm: the paper's G_b^+ w; bounded: within the actuator ranges; "
                         f"bounded_rate: within the ranges and the rate limits over one control period)")
    return key


class BoundedModel(NamedTuple):
    """Per-draw constants of the bounded allocation (scaled by 1/k_f, as G_b^+ is)."""

    Gb_s: jnp.ndarray  # (6, nv) G_b / k_f
    Gw: jnp.ndarray  # (6, nv) S G_b / k_f, rows weighted (attitude before position)
    S: jnp.ndarray  # (6,) row weights
    eps: jnp.ndarray  # penalty of the dual Newton solve
    gram_inv: jnp.ndarray  # (6, 6) (G~ G~^T + eps I)^{-1}, the start of the Newton solve
    null: jnp.ndarray  # (nv, nv) I - G_b^+ G_b, the projector onto the null space of G_b
    lo: jnp.ndarray  # (nu,) range lower bounds, rad/s and rad
    hi: jnp.ndarray  # (nu,) range upper bounds
    du: jnp.ndarray  # (nu,) largest change of a command in one control period (inf: none)


def make_model(Gb, Gb_pinv, scale, limits, du=None) -> BoundedModel:
    """Constants of (1) from G_b (6, nv), its pseudo-inverse (nv, 6), k_f, the (lo, hi) bounds
    and the per-period rate bound ``du`` (None: no rate limit)."""
    lo, hi = limits[0], limits[1]
    Gs = Gb / scale
    null = jnp.eye(Gb.shape[1], dtype=Gb.dtype) - (Gb_pinv * scale) @ Gs
    du = jnp.full_like(lo, jnp.inf) if du is None else jnp.asarray(du, lo.dtype)
    S = jnp.asarray([1.0, 1.0, 1.0] + [MOMENT_WEIGHT] * 3, Gb.dtype)
    Gw = S[:, None] * Gs
    eps = EPS[jnp.dtype(Gb.dtype).name] * jnp.max(jnp.sum(Gw * Gw, axis=1))
    L = allocation._cholesky(Gw @ Gw.T + eps * jnp.eye(6, dtype=Gb.dtype), 6)
    gram_inv = allocation._cho_solve(L, jnp.eye(6, dtype=Gb.dtype), 6)  # once per draw
    return BoundedModel(Gs, Gw, S, eps, gram_inv, null, lo, hi, du)


def _wedge(p, q, lo, hi):
    """Project the 2-D point (p, q), angle atan2(p, q) measured from the q axis, onto the wedge
    of angles [lo, hi] (exact for a width of at most pi): unchanged inside, else the foot of the
    perpendicular on the nearer edge ray, or the origin when behind both.

    Returns (p', q', region, (sin, cos) of the edge used): region 0 inside, 1 on an edge, 2 at the
    origin; the projection's Jacobian is I, e e^T or 0 there (e the edge's unit vector)."""
    ang = jnp.arctan2(p, q)
    inside = (ang >= lo) & (ang <= hi)
    s_lo, c_lo, s_hi, c_hi = jnp.sin(lo), jnp.cos(lo), jnp.sin(hi), jnp.cos(hi)
    t_lo = jnp.maximum(p * s_lo + q * c_lo, 0.0)
    t_hi = jnp.maximum(p * s_hi + q * c_hi, 0.0)
    use_hi = t_hi >= t_lo
    t = jnp.where(use_hi, t_hi, t_lo)
    es, ec = jnp.where(use_hi, s_hi, s_lo), jnp.where(use_hi, c_hi, c_lo)
    region = jnp.where(inside, 0, jnp.where(t > 0, 1, 2))
    return jnp.where(inside, p, es * t), jnp.where(inside, q, ec * t), region, (es, ec)


def _wedge_jac(region, e):
    """(2, 2) nested lists: the Jacobian of ``_wedge`` (I inside, e e^T on an edge, 0 behind)."""
    es, ec = e
    one, edge = (region == 0).astype(es.dtype), (region == 1).astype(es.dtype)
    return [[one + edge * es * es, edge * es * ec], [edge * es * ec, one + edge * ec * ec]]


def _radius(comps, r_lo, r_hi):
    """Scale the rotor's vector so that its norm (omega^2) lies in [r_lo, r_hi]; also the
    factor k and whether it was clipped (for the Jacobian k (I - x^ x^T))."""
    r = jnp.sqrt(sum(c * c for c in comps))
    target = jnp.clip(r, r_lo, r_hi)
    k = jnp.where(r > 0, target / jnp.where(r > 0, r, 1.0), 1.0)
    unit = [c / jnp.where(r > 0, r, 1.0) for c in comps]
    return [c * k for c in comps], k, (target != r) & (r > 0), unit


def _radius_jac(D, k, clipped, unit):
    """Compose a rotor's Jacobian D (nested lists) with that of the radius clip."""
    n = len(unit)
    B = [[jnp.where(clipped, k * ((i == j) - unit[i] * unit[j]), 1.0 * (i == j)) for j in range(n)] for i in range(n)]
    return [[sum(B[i][m] * D[m][j] for m in range(n)) for j in range(n)] for i in range(n)]


def project_jac(cfg, v, lo, hi):
    """(P_C(v), rotor Jacobians): each rotor's block of v into its bounds (closed form, module
    docstring); the Jacobian per rotor is a nested list of (N,) arrays, (1, 1), (2, 2) or (3, 3).
    A fixed rotor's block is v_n = omega_n^2 alone: C_n is the interval [omega_lo^2, omega_hi^2]."""
    n = cfg.n_rotors
    r_lo, r_hi = lo[0:n] ** 2, hi[0:n] ** 2
    if cfg.nv == n:
        return jnp.clip(v, r_lo, r_hi), [[((v >= r_lo) & (v <= r_hi)).astype(v.dtype)]]
    if cfg.nv == 2 * n:
        a, c, reg, e = _wedge(v[0:n], v[n:2 * n], lo[n:2 * n], hi[n:2 * n])
        (a, c), k, clipped, unit = _radius([a, c], r_lo, r_hi)
        return jnp.concatenate([a, c]), _radius_jac(_wedge_jac(reg, e), k, clipped, unit)
    a, b, c = v[0:n], v[n:2 * n], v[2 * n:3 * n]
    b, c, reg, e = _wedge(b, c, lo[2 * n:3 * n], hi[2 * n:3 * n])  # gamma = atan2(b, c)
    rbc = jnp.sqrt(b * b + c * c)
    a, rbc_new, _, _ = _wedge(a, rbc, lo[n:2 * n], hi[n:2 * n])  # beta = atan2(a, |(b, c)|); void at +-90 deg
    rbc_new = jnp.maximum(rbc_new, 0.0)
    # Direction of (b, c): kept, or (where it vanished) the gamma-range point nearest gamma = 0.
    g0 = jnp.clip(0.0, lo[2 * n:3 * n], hi[2 * n:3 * n])
    has = rbc > 0
    sb = jnp.where(has, b / jnp.where(has, rbc, 1.0), jnp.sin(g0))
    cb = jnp.where(has, c / jnp.where(has, rbc, 1.0), jnp.cos(g0))
    (a, b, c), k, clipped, unit = _radius([a, rbc_new * sb, rbc_new * cb], r_lo, r_hi)
    W = _wedge_jac(reg, e)
    one, zero = jnp.ones_like(a), jnp.zeros_like(a)
    D = [[one, zero, zero], [zero, W[0][0], W[0][1]], [zero, W[1][0], W[1][1]]]  # beta wedge: taken as I
    return jnp.concatenate([a, b, c]), _radius_jac(D, k, clipped, unit)


def project(cfg, v, lo, hi):
    """P_C(v) (see ``project_jac``)."""
    return project_jac(cfg, v, lo, hi)[0]


def inside(cfg, v, lo, hi):
    """True where u = inverse(v) lies within [lo, hi] on every channel (scalar)."""
    u = configs.inverse(cfg, v)
    return jnp.all((u >= lo) & (u <= hi))


def shortest_path(cfg, u, u_prev, lo, hi):
    """Servo angles moved by a multiple of 2 pi to the value nearest the previous command
    where that value lies in [lo, hi]; speeds untouched. With ranges of at most +-180 deg this
    changes nothing; with wider ranges a command crossing +-180 deg turns the short way."""
    s = cfg.servos
    ang, prev = u[s], u_prev[s]
    two_pi = 2.0 * jnp.pi
    near = ang + jnp.round((prev - ang) / two_pi) * two_pi  # whole turns only: ang itself when k = 0
    ok = (near >= lo[s]) & (near <= hi[s])
    return jnp.concatenate([u[cfg.omega], jnp.where(ok, near, ang)])


class Activity(NamedTuple):
    """Which bounds the min-norm command v* = G_b^+ w would have left (scalars, bool)."""

    range: jnp.ndarray  # a rotor speed or servo angle outside its range
    rate: jnp.ndarray  # a change from the previous command beyond rate x dt_c


def representable(cfg, v):
    """True where u = inverse(v) reproduces v: always with servos (atan2 reaches every direction);
    fixed rotors cannot thrust backwards, so there v_n >= 0 on every rotor."""
    return jnp.bool_(True) if cfg.n_servos else jnp.all(v >= 0.0)


def activity(cfg, bm: BoundedModel, u_mn, u_prev, v_star=None) -> Activity:
    """Range and rate activity of the min-norm command ``u_mn`` = inverse(``v_star``) (PX4-style
    saturation flags); a fixed rotor asked for negative thrust counts as out of range."""
    rng = jnp.any((u_mn < bm.lo) | (u_mn > bm.hi))
    if v_star is not None:
        rng = rng | ~representable(cfg, v_star)
    rate = jnp.any(jnp.abs(u_mn - u_prev) > bm.du)
    return Activity(rng, rate)


def solve(cfg, bm: BoundedModel, v_star, lo, hi, iterations: int = ITERATIONS):
    """Dykstra's iteration for (1) from x_0 = 0: returns x_N in C. ``v_star`` = G_b^+ w, so
    P_A(x) = N x + v* with N the null-space projector. ``iterations`` is static (a fixed trip count).
    Kept as the reference method: it converges to (1) but needs ~1000 iterations near the edge
    of a servo range (docs/performance.md); ``solve_newton`` is used."""

    def body(_, carry):
        x, q = carry
        y = frames.mv(bm.null, x) + v_star
        z = y + q
        x = project(cfg, z, lo, hi)
        return x, z - x

    zero = jnp.zeros_like(v_star)
    x, _ = jax.lax.fori_loop(0, iterations, body, (zero, zero))
    return x


def _cols(cfg, G):
    """G (6, nv) split into the per-component column blocks (6, N): (v), (a, c) or (a, b, c)."""
    n = cfg.n_rotors
    return [G[:, n * i:n * i + n] for i in range(cfg.nv // n)]


def solve_newton(cfg, bm: BoundedModel, w_s, lo, hi, iterations: int = NEWTON_STEPS):
    """Semismooth Newton on the dual of the penalised form of (1) (weighted rows, eps small):

        min_v 1/2 ||v||^2 + 1/(2 eps) ||S (G_b v - w)||^2,  v in C
        <=>  v = P_C(G~^T mu),  F(mu) = G~ P_C(G~^T mu) + eps mu - S w = 0,   G~ = S G_b,

    (the optimality of the Lagrangian over C gives v = P_C(G~^T mu), and mu = S(w - G_b v)/eps).
    F is piecewise linear and strongly monotone, so F = 0 always has one solution; Newton's
    step uses J = G~ D G~^T + eps I with D the projection's Jacobian (``project_jac``), and the
    6x6 system is solved by the unrolled Cholesky. When (1) is feasible the residual is
    eps |mu|: ~1e-6 N in float32 at eps = 1e-8 (1e-6 gives 1e-4 N; 1e-10 breaks down when
    infeasible), ~1e-10 N in float64 at eps = 1e-12; when it is not, v minimises ||S (G_b v - w)|| over C."""
    G = bm.Gw
    Gc = _cols(cfg, G)
    n = G.shape[0]
    eps = bm.eps
    rhs = bm.S * w_s

    # Small products as elementwise multiply-and-reduce: one fusion under vmap, no batched dot.
    def GT(mu):  # G~^T mu (nv,)
        return (G * mu[:, None]).sum(axis=0)

    def Gx(v):  # G~ v (6,)
        return (G * v[None, :]).sum(axis=1)

    def jac(D):  # G~ D G~^T + eps I, D block-diagonal per rotor
        J = eps * jnp.eye(n, dtype=G.dtype)
        for j, Gj in enumerate(Gc):
            GDj = sum(Gi * D[i][j][None, :] for i, Gi in enumerate(Gc))  # (6, N)
            J = J + (GDj[:, None, :] * Gj[None, :, :]).sum(axis=-1)
        return J

    def body(_, mu):
        v, D = project_jac(cfg, GT(mu), lo, hi)
        F = Gx(v) + eps * mu - rhs
        L = allocation._cholesky(jac(D), n)
        return mu - allocation._cho_solve(L, F, n)

    mu0 = (bm.gram_inv * rhs[None, :]).sum(axis=1)  # the min-norm dual: G~^T mu0 = v*
    mu = jax.lax.fori_loop(0, iterations, body, mu0)
    v = project(cfg, GT(mu), lo, hi)
    # A breakdown of the 6x6 factorisation (never seen; guarded all the same) falls back to P_C(v*).
    return jnp.where(jnp.all(jnp.isfinite(v)), v, project(cfg, GT(mu0), lo, hi))


def allocate(cfg, bm: BoundedModel, v_star, w_s, u_prev, use_rate: bool, iterations: int = NEWTON_STEPS):
    """(u, Activity): the bounded command for the wrench ``w_s`` = w / k_f, whose min-norm solution
    is ``v_star`` = G_b^+ w.

    u_prev: the previous command (rate box and shortest path). ``use_rate`` (static): include
    u_prev +- du in the bounds."""
    lo, hi = bm.lo, bm.hi
    u_mn = configs.inverse(cfg, v_star)
    act = activity(cfg, bm, u_mn, u_prev, v_star)
    if use_rate:
        lo = jnp.maximum(lo, u_prev - bm.du)
        hi = jnp.maximum(jnp.minimum(hi, u_prev + bm.du), lo)  # a previous command outside the range: the range wins
    u_free = shortest_path(cfg, u_mn, u_prev, lo, hi)
    free = jnp.all((u_free >= lo) & (u_free <= hi)) & representable(cfg, v_star)
    x = solve_newton(cfg, bm, w_s, lo, hi, iterations)
    u_bnd = jnp.clip(shortest_path(cfg, configs.inverse(cfg, x), u_prev, lo, hi), lo, hi)
    return jnp.where(free, u_free, u_bnd), act
