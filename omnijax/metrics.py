"""Run metrics: power factors (eqs. PCF, NPCF, CF), tracking errors, settling, chattering,
saturation and status. Accumulated inside the time loop (``Acc``) and finished at the end.

Long sums (power, squared errors, total variation) are blocked: each step adds to a block sum
that is folded into the total every ``BLOCK`` control steps, so no addend is ever small
against its sum and a float32 run's metrics agree with float64 to ~1e-6 however long the
flight (a naive float32 sum of the 1.26e5 steps of a 125.7 s flight loses 1e-3). Compensated
(Kahan) summation was tried first: XLA's CPU fusion recomputes the addend in several fusions,
so the error term is not the rounding error of the add, and it recovered only part of it. A draw whose status
is not ok gets NaN for every metric of the whole flight (it did not fly it); what it flew is in
the ``*_flown`` columns, beside ``flown_time``.
"""
from collections.abc import Callable
from typing import NamedTuple

import jax.numpy as jnp

# Status codes of a draw: failure is data, never an exception inside jit.
OK, DIVERGED, SINGULAR, NONFINITE = 0, 1, 2, 3
STATUS_NAMES = {OK: "ok", DIVERGED: "diverged", SINGULAR: "singular_attitude", NONFINITE: "non_finite"}

WHOLE_FLIGHT = ("rms_pos", "max_pos", "rms_att_deg", "max_att_deg", "settling_time", "pcf", "npcf",
                "chatter_omega", "chatter_beta", "chatter_gamma", "sat_omega_frac", "sat_angle_frac")
"""Metrics that describe the whole flight: NaN for a draw that did not finish it."""


DECIDABLE = ("settling_time", "rms_pos", "max_pos", "rms_att_deg", "max_att_deg", "chatter_omega", "chatter_beta",
             "sat_omega_frac", "sat_angle_frac")
"""Columns whose final value an unfinished flight already bounds from below (``lower_bounds``):
every one only grows with time, so a draw past an upper bound on one of them has decided it."""

BLOCK = 256  # control steps per block of the blocked sums
SUMS = ("pos_sq", "att_sq", "power", "pos_sq_all", "att_sq_all")  # then tv (nu,)


class Acc(NamedTuple):
    hi: tuple  # folded sums, one array per sum: SUMS (scalars), then the total variation of u_cmd (nu,)
    lo: tuple  # the current block's sums, as hi
    pos_max: jnp.ndarray
    att_max: jnp.ndarray
    n_eval: jnp.ndarray  # control steps in the evaluation window
    last_out: jnp.ndarray  # last time (s) the error was outside the settling band
    sat_omega: jnp.ndarray  # plant steps with a rotor-speed limit binding
    sat_angle: jnp.ndarray
    n_plant: jnp.ndarray
    n_all: jnp.ndarray  # control steps flown (for *_flown)
    lim_range: jnp.ndarray  # control steps flown whose min-norm command left an actuator range
    lim_rate: jnp.ndarray  # control steps flown whose min-norm command left the rate box of one period
    extra: tuple = ()  # the states of the registered metrics (``register``), in EXTRA's order


"""pos_sq, att_sq: |p - p_d|^2 and the attitude error^2 (|o - o_d|, or the rotation angle with
sim.attitude so3) over the evaluation window; power: the integral of
sqrt(sum omega^4) dt over the whole run; *_all: over every control step flown."""


class Step(NamedTuple):
    """What a registered metric sees at each control step (before the control update)."""

    t: jnp.ndarray  # s
    x: jnp.ndarray  # (12,) state; (13,) [p, q, p', omega_B] with sim.attitude so3 (omnijax.attitude)
    ref: jnp.ndarray  # (6,) reference pose
    u: jnp.ndarray  # (nu,) command computed at t
    alive: jnp.ndarray  # 1.0 while the draw flies (ok), else 0.0
    in_window: jnp.ndarray  # 1.0 inside the evaluation window (and alive), else 0.0
    dt_c: jnp.ndarray  # s, control period


class Metric(NamedTuple):
    """A registered metric (one file, docs/EXTENDING.md): ``init(dtype)`` its state (a pytree),
    ``accumulate(state, step: Step)`` once per control step, ``finish(state, n_eval)`` a scalar
    (n_eval: control steps in the evaluation window). A whole-flight column: NaN for a failed draw.
    ``unit`` ('m', 'deg', '1': dimensionless) goes into the parquet metadata of its column."""

    init: Callable
    accumulate: Callable
    finish: Callable
    unit: str | None = None


EXTRA: dict = {}  # name -> Metric, in registration order


def register(name: str, metric: Metric) -> Metric:
    """Add a metric column computed by every rollout compiled from now on."""
    if name in EXTRA or name in WHOLE_FLIGHT or name in ("status", "kappa", "flown_time", "fail_time"):
        raise ValueError(f"a metric named {name!r} already exists")
    if not all(callable(f) for f in metric[:3]):
        raise ValueError(f"metric {name!r}: init, accumulate and finish must be functions")
    EXTRA[name] = metric
    from . import compiled

    compiled.clear()  # compiled rollouts do not carry the new metric
    return metric


def acc_init(nu, dtype):
    z = jnp.zeros((), dtype)
    v = (z,) * len(SUMS) + (jnp.zeros(nu, dtype),)
    return Acc(v, v, z, z, z, z, z, z, z, z, z, z, tuple(m.init(dtype) for m in EXTRA.values()))


def accumulate(acc: Acc, step: Step) -> Acc:
    """acc with every registered metric's state advanced by one control step (none: unchanged)."""
    if not EXTRA:
        return acc
    return acc._replace(extra=tuple(m.accumulate(s, step) for m, s in zip(EXTRA.values(), acc.extra)))


def count_limits(acc: Acc, alive, range_active, rate_active) -> Acc:
    """acc with this control step's allocation activity counted (``alive``: 1.0 while flying)."""
    return acc._replace(lim_range=acc.lim_range + alive * range_active.astype(alive.dtype),
                        lim_rate=acc.lim_rate + alive * rate_active.astype(alive.dtype))


def add(acc: Acc, tv=None, **terms) -> Acc:
    """acc with the block sums of ``terms`` (names in SUMS) and of ``tv`` (nu,) increased. One array
    per sum: under vmap each is its own (B,) or (B, nu) array, so an add is an elementwise add, not
    an update of a column of a (B, len(SUMS) + nu) array (docs/performance.md, "The carry's sums and
    state")."""
    lo = list(acc.lo)
    for name, x in terms.items():
        i = SUMS.index(name)
        lo[i] = lo[i] + x
    if tv is not None:
        lo[-1] = lo[-1] + tv
    return acc._replace(lo=tuple(lo))


def fold(acc: Acc, now) -> Acc:
    """Fold the block sums into the totals when ``now`` (every BLOCK control steps)."""
    return acc._replace(hi=tuple(jnp.where(now, h + lo, h) for h, lo in zip(acc.hi, acc.lo)),
                        lo=tuple(jnp.where(now, 0.0, lo) for lo in acc.lo))


def total(acc: Acc, name):
    """The value of sum ``name`` (or 'tv')."""
    i = len(SUMS) if name == "tv" else SUMS.index(name)
    return acc.hi[i] + acc.lo[i]


def pcf_integrand(omega):
    """(omega_1^4 + ... + omega_N^4)^(1/2) = ||omega^2|| (eq. normv: ||v|| for the paper's four)."""
    w2 = omega * omega
    return jnp.sqrt(jnp.sum(w2 * w2))


def npcf_from_pcf(pcf, p):
    """NPCF = 2 k_f / (m g) PCF (eq. NPCF)."""
    return 2.0 * p.k_f / (p.m * p.g) * pcf


def cf(npcf_1, npcf_2):
    """Comparison factor, % (eq. CF)."""
    return 200.0 * abs(npcf_1 - npcf_2) / (npcf_1 + npcf_2)


def finish(acc: Acc, p_plant, duration, window, status, fail_time, n_rotors=4):
    """Scalars of one run from its accumulators. ``p_plant`` normalises NPCF (the cell's nominal
    m, g, k_f); a failed draw's whole-flight metrics are NaN. The total variation per input is
    laid out as u: ``n_rotors`` speeds, then n_rotors beta (chatter_beta) and gamma (chatter_gamma)
    where the airframe has those servos."""
    n = jnp.maximum(acc.n_eval, 1.0)
    # Times the reciprocal, as XLA computes a division by a constant: the same values whether the
    # duration and window are constants or traced (``rollout.Span``).
    pcf = total(acc, "power") * (1.0 / duration)
    tv = total(acc, "tv") * (1.0 / window)
    rad2deg = 180.0 / jnp.pi
    out = dict(
        rms_pos=jnp.sqrt(total(acc, "pos_sq") / n), max_pos=acc.pos_max,
        rms_att_deg=jnp.sqrt(total(acc, "att_sq") / n) * rad2deg, max_att_deg=acc.att_max * rad2deg,
        settling_time=acc.last_out, pcf=pcf, npcf=npcf_from_pcf(pcf, p_plant),
        chatter_omega=tv[:n_rotors].mean(),
        sat_omega_frac=acc.sat_omega / jnp.maximum(acc.n_plant, 1.0),
        sat_angle_frac=acc.sat_angle / jnp.maximum(acc.n_plant, 1.0),
    )
    for i, name in enumerate(("chatter_beta", "chatter_gamma")[: tv.shape[0] // n_rotors - 1]):
        out[name] = tv[(i + 1) * n_rotors:(i + 2) * n_rotors].mean() * rad2deg
    for (name, m), s in zip(EXTRA.items(), acc.extra):
        out[name] = jnp.asarray(m.finish(s, acc.n_eval), pcf.dtype)
    ok = status == OK
    nan = jnp.asarray(jnp.nan, pcf.dtype)
    out = {k: jnp.where(ok, out[k], nan) for k in WHOLE_FLIGHT + tuple(EXTRA) if k in out}
    flown = jnp.where(ok, jnp.asarray(duration, pcf.dtype), fail_time)
    n_all = jnp.maximum(acc.n_all, 1.0)
    out.update(
        flown_time=flown,
        rms_pos_flown=jnp.sqrt(total(acc, "pos_sq_all") / n_all),
        rms_att_deg_flown=jnp.sqrt(total(acc, "att_sq_all") / n_all) * rad2deg,
        npcf_flown=npcf_from_pcf(total(acc, "power") / jnp.maximum(flown, 1e-9), p_plant),
        fail_time=jnp.where(ok, nan, fail_time),
        # Allocation activity (PX4-style, range and rate apart), over the control steps flown: how often
        # the min-norm command left a range / the rate box; the bounded allocations then act there.
        range_limited_frac=acc.lim_range / n_all, rate_limited_frac=acc.lim_rate / n_all,
    )
    return out


def lower_bounds(acc: Acc, p_plant, duration, window, n_eval, n_plant, n_rotors=4) -> jnp.ndarray:
    """(len(DECIDABLE),) lower bounds, mid-flight, on the final values of the DECIDABLE columns of
    a draw that stays ok: ``finish`` on the sums so far, divided by the final counts ``n_eval``
    (control steps in the window) and ``n_plant`` (plant steps). The sums and maxima only grow
    (non-negative terms: float rounding is monotone), as does the last time out of the band. A column
    the airframe does not have (chatter_beta without servos) bounds nothing: -inf."""
    done = acc._replace(n_eval=jnp.asarray(n_eval, acc.n_eval.dtype), n_plant=jnp.asarray(n_plant, acc.n_plant.dtype))
    out = finish(done, p_plant, duration, window, jnp.int32(OK), jnp.asarray(jnp.inf, acc.n_eval.dtype), n_rotors)
    none = jnp.asarray(-jnp.inf, acc.n_eval.dtype)
    return jnp.stack([out.get(k, none) for k in DECIDABLE])
