"""The paper's uncertainty types ("Robustness Study" a-d, table of uncertainty types) as
perturbation kinds, and their per-draw sampling.

The plant sees the perturbed system; the controller keeps its nominal model. Every kind is
always present in the traced data, switched by a 0/1 flag, so one compiled rollout serves
any combination of kinds and magnitudes (no recompilation across cells that differ only in
perturbations). A magnitude is a fixed value, ``{uniform: [lo, hi]}`` or ``{normal: [mean, std]}``.

Randomness: draw ``i`` of a run with ``seed`` uses ``fold_in(PRNGKey(seed), i)`` and, for
kind ``j``, ``fold_in(that, j)``; results do not depend on batch size, chunking or devices.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from .actuators import ActuatorParams
from .params import Params


@dataclass(frozen=True)
class Kind:
    doc: str
    unit: str
    default: object  # magnitude: number, {uniform: [lo, hi]} or {normal: [mu, sd]}; None: see doc
    options: dict = field(default_factory=dict)


SIGNS = {"random": 0.0, "positive": 1.0, "negative": -1.0}

KINDS = {
    "random_disturbance": Kind(
        "disturbance accelerations xi_X g, xi_Y g redrawn at sim.disturbance_rate_hz (item d)",
        "fraction of g, per axis", {"uniform": [0.0353, 0.0707]}, {"sign": "positive"}),
    "constant_disturbance": Kind(
        "constant disturbance accelerations xi_X g, xi_Y g, drawn once per draw",
        "fraction of g, per axis", {"uniform": [0.0353, 0.0707]}, {"sign": "positive"}),
    "servo_error": Kind("servo angle applied as beta (1 + eps), eps per servo (item b)", "relative",
                        {"uniform": [0.01, 0.05]}, {"sign": "random"}),
    "bldc_error": Kind("rotor speed applied as omega (1 + eps), eps per motor (item b)", "relative",
                       {"uniform": [0.04, 0.10]}, {"sign": "random"}),
    "servo_delay": Kind("first-order servo lag with this time constant (item a, NOTES 4)", "s", 0.01,
                        {"transport_delay": 0.0, "rate_limit": math.inf}),
    "bldc_delay": Kind("first-order BLDC lag with this time constant (item a)", "s", 100e-6,
                       {"transport_delay": 0.0, "rate_limit": math.inf}),
    "mass": Kind("plant mass m (1 + delta) (item c)", "relative", 0.05),
    "prop_coeffs": Kind("plant k_f and k_m times (1 + delta) (item c)", "relative", -0.10),
    "inertia": Kind("plant J times (1 + delta) (item c)", "relative", 0.20),
    "gyroscopic": Kind("plant has the propellers' gyroscopic moment, J_r times this; the controller "
                       "never models it", "scale of J_r", 1.0),
    "unmodeled_eccentricity": Kind("plant has CoG eccentricity of this value, the controller's model e = 0 "
                                   "(default: the cell's e)", "m", None),
    "eccentricity_error": Kind("plant e (1 + delta), controller keeps e (item c)", "relative", 0.20),
}
NAMES = tuple(KINDS)
INDEX = {n: i for i, n in enumerate(NAMES)}


class PerturbationSet(NamedTuple):
    """Traced description of which kinds are on and their magnitude distributions, (K,) each."""

    on: jnp.ndarray
    lo: jnp.ndarray
    hi: jnp.ndarray
    mu: jnp.ndarray
    sd: jnp.ndarray
    normal: jnp.ndarray
    sign: jnp.ndarray  # 0 random, +1, -1
    servo_transport: jnp.ndarray  # s
    servo_rate: jnp.ndarray  # rad/s
    bldc_transport: jnp.ndarray  # s
    bldc_rate: jnp.ndarray  # rad/s^2


def _dist(mag, where):
    """(lo, hi, mu, sd, normal) from a magnitude spec."""
    if isinstance(mag, bool) or mag is None:
        raise ValueError(f"{where}: magnitude must be a number or a distribution, got {mag!r}")
    if isinstance(mag, (int, float)):
        v = float(mag)
        if not math.isfinite(v):
            raise ValueError(f"{where}: magnitude must be finite, got {mag!r}")
        return v, v, v, 0.0, 0.0
    if isinstance(mag, dict) and len(mag) == 1:
        (name, args), = mag.items()
        ok = isinstance(args, (list, tuple)) and len(args) == 2 and all(
            isinstance(a, (int, float)) and not isinstance(a, bool) and math.isfinite(a) for a in args)
        if name == "uniform" and ok and args[0] <= args[1]:
            return float(args[0]), float(args[1]), 0.0, 0.0, 0.0
        if name == "normal" and ok and args[1] >= 0:
            return 0.0, 0.0, float(args[0]), float(args[1]), 1.0
        raise ValueError(f"{where}: expected {{uniform: [lo, hi]}} with lo <= hi or {{normal: [mean, std]}} "
                         f"with std >= 0, got {mag!r}")
    raise ValueError(f"{where}: magnitude must be a number, {{uniform: [lo, hi]}} or {{normal: [mean, std]}}, "
                     f"got {mag!r}")


def normalize(specs, where: str = "perturbations", e_nominal: float = 0.05) -> list:
    """Validate a list of perturbation specs (names or dicts) and fill defaults."""
    if specs is None:
        return []
    if not isinstance(specs, (list, tuple)):
        raise ValueError(f"{where}: expected a list of perturbation kinds, got {type(specs).__name__}")
    out, seen = [], set()
    for i, spec in enumerate(specs):
        w = f"{where}[{i}]"
        if isinstance(spec, str):
            spec = {"kind": spec}
        if not isinstance(spec, dict) or "kind" not in spec:
            raise ValueError(f"{w}: expected a kind name or a mapping with 'kind', got {spec!r}")
        name = spec["kind"]
        if name not in KINDS:
            raise ValueError(f"{w}.kind: unknown perturbation kind {name!r}; expected one of {list(NAMES)}")
        if name in seen:
            raise ValueError(f"{w}.kind: perturbation kind {name!r} is listed twice")
        seen.add(name)
        kind = KINDS[name]
        extra = set(spec) - {"kind", "magnitude"} - set(kind.options)
        if extra:
            raise ValueError(f"{w}: unknown key(s) {sorted(extra)} for kind {name!r}; allowed: "
                             f"{['kind', 'magnitude'] + list(kind.options)}")
        mag = spec.get("magnitude", kind.default if kind.default is not None else e_nominal)
        _dist(mag, f"{w}.magnitude")
        opts = {}
        for key, default in kind.options.items():
            val = spec.get(key, default)
            if key == "sign":
                if val not in SIGNS:
                    raise ValueError(f"{w}.sign: expected one of {list(SIGNS)}, got {val!r}")
            elif isinstance(val, bool) or not isinstance(val, (int, float)) or not val >= 0:
                raise ValueError(f"{w}.{key}: expected a non-negative number, got {val!r}")
            opts[key] = val
        out.append({"kind": name, "magnitude": mag, **opts})
    return out


def label(specs) -> str:
    """A short name for a perturbation set, e.g. 'mass+inertia' or 'none'."""
    return "+".join(s["kind"] if isinstance(s, dict) else s for s in specs) or "none"


def build(specs, dtype=jnp.float32) -> PerturbationSet:
    """The traced PerturbationSet of normalized specs."""
    K = len(NAMES)
    a = {k: np.zeros(K) for k in ("on", "lo", "hi", "mu", "sd", "normal", "sign")}
    opt = dict(servo_transport=0.0, servo_rate=math.inf, bldc_transport=0.0, bldc_rate=math.inf)
    for s in normalize(specs):
        i = INDEX[s["kind"]]
        a["on"][i] = 1.0
        a["lo"][i], a["hi"][i], a["mu"][i], a["sd"][i], a["normal"][i] = _dist(s["magnitude"], s["kind"])
        a["sign"][i] = SIGNS[s.get("sign", "positive")]
        prefix = {"servo_delay": "servo", "bldc_delay": "bldc"}.get(s["kind"])
        if prefix:
            opt[f"{prefix}_transport"] = float(s["transport_delay"])
            opt[f"{prefix}_rate"] = float(s["rate_limit"])
    return PerturbationSet(**{k: jnp.asarray(v, dtype) for k, v in a.items()},
                           **{k: jnp.asarray(v, dtype) for k, v in opt.items()})


def max_delay_steps(specs, dt: float) -> int:
    """Static length of the transport-delay line for these specs."""
    steps = [round(s.get("transport_delay", 0.0) / dt) for s in normalize(specs)]
    return int(max(steps, default=0))


def draw_key(seed, index):
    """The key of draw ``index`` of a run with ``seed``."""
    return jax.random.fold_in(jax.random.PRNGKey(seed), index)


def _sample(ps: PerturbationSet, i: int, key, shape):
    """Magnitudes of kind i, signed as its sign option says."""
    k1, k2, k3 = jax.random.split(jax.random.fold_in(key, i), 3)
    dt = ps.lo.dtype
    u = jax.random.uniform(k1, shape, dt)
    z = jax.random.normal(k2, shape, dt)
    mag = jnp.where(ps.normal[i] > 0, ps.mu[i] + ps.sd[i] * z, ps.lo[i] + (ps.hi[i] - ps.lo[i]) * u)
    rsign = jnp.where(jax.random.bernoulli(k3, 0.5, shape), 1.0, -1.0).astype(dt)
    return mag * jnp.where(ps.sign[i] == 0, rsign, ps.sign[i])


class Draw(NamedTuple):
    plant: Params  # what the plant is
    nominal: Params  # what the controller believes
    act: ActuatorParams
    a_const: jnp.ndarray  # (6,) constant disturbance acceleration, m/s^2
    xi: jnp.ndarray  # (n_dist, 2) random disturbance sequence, fraction of g


def sample(ps: PerturbationSet, nominal: Params, limits, key, nu: int, dt: float, n_dist: int):
    """One draw: (Draw, dict of the sampled physical values). ``limits`` = (lo, hi) (nu,)."""
    on = lambda name: ps.on[INDEX[name]]  # noqa: E731
    val = lambda name, shape=(): _sample(ps, INDEX[name], key, shape)  # noqa: E731
    f = nominal.m.dtype
    one = jnp.ones((), f)

    d_m = on("mass") * val("mass")
    d_J = on("inertia") * val("inertia")
    d_kf = on("prop_coeffs") * val("prop_coeffs")
    gyro = on("gyroscopic") * val("gyroscopic")
    unm = on("unmodeled_eccentricity")
    e_base = jnp.where(unm > 0, val("unmodeled_eccentricity"), nominal.e)
    e_plant = e_base * (one + on("eccentricity_error") * val("eccentricity_error"))
    plant = nominal._replace(m=nominal.m * (1 + d_m), J=nominal.J * (1 + d_J), k_f=nominal.k_f * (1 + d_kf),
                             k_m=nominal.k_m * (1 + d_kf), J_r=nominal.J_r * gyro, e=e_plant)
    ctrl = nominal._replace(e=jnp.where(unm > 0, jnp.zeros((), f), nominal.e))

    ns = nu - 4
    tau = jnp.concatenate([jnp.full(4, on("bldc_delay") * val("bldc_delay"), f),
                           jnp.full(ns, on("servo_delay") * val("servo_delay"), f)])
    delay = jnp.concatenate([
        jnp.full(4, jnp.round(on("bldc_delay") * ps.bldc_transport / dt), f),
        jnp.full(ns, jnp.round(on("servo_delay") * ps.servo_transport / dt), f)]).astype(jnp.int32)
    inf = jnp.asarray(jnp.inf, f)
    rate = jnp.concatenate([jnp.full(4, jnp.where(on("bldc_delay") > 0, ps.bldc_rate, inf), f),
                            jnp.full(ns, jnp.where(on("servo_delay") > 0, ps.servo_rate, inf), f)])
    gain = jnp.concatenate([1 + on("bldc_error") * val("bldc_error", (4,)),
                            1 + on("servo_error") * val("servo_error", (ns,))])
    act = ActuatorParams(tau, delay, rate, gain, limits[0], limits[1])

    xi_c = on("constant_disturbance") * val("constant_disturbance", (2,))
    a_const = jnp.concatenate([xi_c * nominal.g, jnp.zeros(4, f)])
    xi = on("random_disturbance") * val("random_disturbance", (n_dist, 2))

    values = dict(m_plant=plant.m, Jxx_plant=plant.J[0], Jyy_plant=plant.J[1], Jzz_plant=plant.J[2],
                  k_f_plant=plant.k_f, k_m_plant=plant.k_m, J_r_plant=plant.J_r, e_plant=plant.e, e_ctrl=ctrl.e,
                  tau_bldc=tau[0], tau_servo=tau[4], delay_steps_bldc=delay[0], delay_steps_servo=delay[4],
                  xi_const_x=xi_c[0], xi_const_y=xi_c[1], xi_rand_mean_x=xi[:, 0].mean(), xi_rand_mean_y=xi[:, 1].mean())
    values.update({f"bldc_gain_{i + 1}": gain[i] for i in range(4)})
    values.update({f"servo_gain_{i + 1}": gain[4 + i] for i in range(ns)})
    return Draw(plant, ctrl, act, a_const, xi), values


def is_deterministic(specs) -> bool:
    """True when no enabled kind draws anything at random: every draw is then the same run."""
    for s in normalize(specs):
        lo, hi, _, sd, normal = _dist(s["magnitude"], s["kind"])
        if s["kind"] == "random_disturbance" and not (lo == hi and not normal):
            return False
        if (normal and sd > 0) or lo != hi or s.get("sign") == "random":
            return False
    return True
