"""The paper's uncertainty types ("Robustness Study" a-d, table of uncertainty types) as
perturbation kinds, and their per-draw sampling.

The plant sees the perturbed system; the controller keeps its nominal model. Every kind is
always present in the traced data, switched by a 0/1 flag, so one compiled rollout serves
any combination of kinds and magnitudes (no recompilation across cells that differ only in
perturbations). A magnitude is a fixed value, ``{uniform: [lo, hi]}`` or ``{normal: [mean, std]}``.

Randomness: draw ``i`` of a run with ``seed`` uses ``fold_in(PRNGKey(seed), i)`` and, for
kind ``j``, ``fold_in(that, j)``; results do not depend on batch size, chunking or devices.
The short kinds are drawn in one vmap over the kinds (``_short``: the same values, fewer random
calls to compile), and the two sequences (random disturbance, Dryden gusts) only when their kind
is on.
"""
from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from . import fusion, precision, threefry, turbulence
from .actuators import ActuatorParams
from .params import Params


@dataclass(frozen=True)
class Kind:
    """A perturbation kind. The paper's kinds are sampled inside ``sample``; a kind added by
    ``register_kind`` (one file, docs/EXTENDING.md) declares where it acts and how:
    ``apply(draw, value) -> Draw``, with ``value`` its sampled magnitude of shape ``shape``
    (signed by the ``sign`` option). Only the fields ``acts_on`` names may change, and a kind that
    is off leaves the draw exactly as it was (``sample`` selects with the on flag)."""

    doc: str
    unit: str
    default: object  # magnitude: number, {uniform: [lo, hi]} or {normal: [mu, sd]}; None: see doc
    options: dict = field(default_factory=dict)
    acts_on: str | None = None  # registered kinds: a key of ACTS_ON
    apply: Callable | None = None
    shape: tuple = ()


ACTS_ON = {"parameters": ("plant",), "controller_model": ("nominal",), "actuators": ("act",),
           "disturbance": ("a_const", "a_seq", "M_d")}
"""Where a registered kind may act: the Draw fields it may change (the plant's parameters, the
controller's nominal model, the actuator settings, the disturbance accelerations and torque)."""


SIGNS = {"random": 0.0, "positive": 1.0, "negative": -1.0}
DIRECTIONS = {"axes": 0.0, "random": 1.0}
SERVO_ERROR_READINGS = {"gain": 0.0, "offset": 1.0}
BLDC_ERROR_ON = {"speed": 0.0, "thrust": 1.0}
SERVO_DELAY_READINGS = {"slew_rate": 0.0, "lag": 1.0, "transport": 2.0}
SERVO_OFFSET_SCALE = math.pi / 2  # rad: a servo offset error eps is eps times the servo's half range (90 deg)

KINDS = {
    "random_disturbance": Kind(
        "disturbance accelerations xi_X g, xi_Y g redrawn at sim.disturbance_rate_hz (item d); direction "
        "'random': the vector (xi_X, xi_Y) turned to a random horizontal direction at each redraw (its "
        "resultant, 5-10 % of g, kept); 'axes': along +-X and +-Y with the sign option",
        "fraction of g, per axis", {"uniform": [0.0353, 0.0707]}, {"direction": "random", "sign": "positive"}),
    "constant_disturbance": Kind(
        "constant disturbance accelerations xi_X g, xi_Y g, drawn once per draw (direction as for "
        "random_disturbance, drawn once)",
        "fraction of g, per axis", {"uniform": [0.0353, 0.0707]}, {"direction": "axes", "sign": "positive"}),
    "servo_error": Kind("servo angle error, eps per servo (item b): reading 'gain' applies beta (1 + eps), "
                        "'offset' applies beta + eps * 90 deg", "relative",
                        {"uniform": [0.01, 0.05]}, {"sign": "random", "reading": "gain"}),
    "bldc_error": Kind("BLDC error, eps per motor (item b): on 'speed' applies omega (1 + eps) (a thrust error "
                       "of ~2 eps), on 'thrust' applies k_f omega^2 (1 + eps)", "relative",
                       {"uniform": [0.04, 0.10]}, {"sign": "random", "on": "speed"}),
    "servo_delay": Kind("servo dynamics (item a, NOTES 4): reading 'slew_rate' is a datasheet speed, this many "
                        "seconds per 60 deg (0.4: 150 deg/s); 'lag' a first-order lag with this time constant "
                        "(s); 'transport' a pure delay of this many seconds. transport_delay (s) and rate_limit "
                        "(rad/s) add to any reading", "s (per 60 deg for slew_rate)", 0.4,
                        {"reading": "slew_rate", "transport_delay": 0.0, "rate_limit": math.inf}),
    "bldc_delay": Kind("first-order BLDC lag with this time constant (item a)", "s", 100e-6,
                       {"transport_delay": 0.0, "rate_limit": math.inf}),
    "mass": Kind("plant mass m (1 + delta) (item c)", "relative", 0.05),
    "prop_coeffs": Kind("plant k_f and k_m times (1 + delta) (item c)", "relative", -0.10),
    "inertia": Kind("plant J times (1 + delta) (item c)", "relative", 0.20),
    "gyroscopic": Kind("plant has the propellers' full gyroscopic reaction -(omega_B x h + dh/dt), J_r times "
                       "this; the controller never models it", "scale of J_r", 1.0),
    "unmodeled_eccentricity": Kind("plant has CoG eccentricity of this value, the controller's model e = 0 "
                                   "(default: the cell's e)", "m", None),
    "eccentricity_error": Kind("plant e (1 + delta), controller keeps e (item c)", "relative", 0.20),
    "torque_disturbance": Kind("constant external torque on the body, per body axis, drawn once per draw",
                               "N m, per axis", {"uniform": [0.005, 0.01]}, {"sign": "random"}),
    "dryden_turbulence": Kind(
        "MIL-F-8785C Dryden gusts (low altitude) u, v, w along inertial X, Y, Z, felt as a linear drag "
        "acceleration drag * gust; magnitude scales the intensity's W20 (light 15, moderate 30, severe 45 kt); "
        "airspeed (m/s) is the convection speed of the frozen turbulence, floored at turbulence.V_MIN",
        "scale of W20", 1.0, {"intensity": "light", "altitude": 10.0, "airspeed": 5.0, "drag": 0.3}),
}
CHOICES = {"sign": SIGNS, "direction": DIRECTIONS, "reading": None, "on": BLDC_ERROR_ON, "intensity": None}
NAMES = tuple(KINDS)
INDEX = {n: i for i, n in enumerate(NAMES)}
BUILT_IN = NAMES  # sampled inside ``sample``; the others are registered


def register_kind(name: str, kind: Kind) -> Kind:
    """Add a perturbation kind (appended: the paper's kinds keep their indices, so their draws do
    not change). Its options may only be ``sign`` (random, positive, negative)."""
    global NAMES
    if name in KINDS:
        raise ValueError(f"a perturbation kind named {name!r} already exists")
    if kind.acts_on not in ACTS_ON or not callable(kind.apply):
        raise ValueError(f"kind {name!r}: acts_on must be one of {list(ACTS_ON)} and apply a function "
                         f"(draw, value) -> Draw, got {kind.acts_on!r}, {kind.apply!r}")
    if set(kind.options) - {"sign"}:
        raise ValueError(f"kind {name!r}: a registered kind's only option is 'sign', got {sorted(kind.options)}")
    _dist(kind.default, name)
    KINDS[name] = kind
    NAMES = tuple(KINDS)
    INDEX[name] = len(NAMES) - 1
    from . import compiled

    compiled.clear()  # compiled rollouts know the old set of kinds
    return kind


def _choices(kind: str, key: str) -> dict | None:
    """The allowed values of a choice option, or None for a number option."""
    if key == "reading":
        return SERVO_ERROR_READINGS if kind == "servo_error" else SERVO_DELAY_READINGS
    if key == "intensity":
        return turbulence.INTENSITY_W20
    return CHOICES.get(key)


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
    rd_direction: jnp.ndarray  # random_disturbance: 0 axes, 1 random
    cd_direction: jnp.ndarray  # constant_disturbance
    servo_offset: jnp.ndarray  # servo_error: 0 gain, 1 offset
    bldc_thrust: jnp.ndarray  # bldc_error: 0 on speed, 1 on thrust
    servo_reading: jnp.ndarray  # servo_delay: 0 slew_rate, 1 lag, 2 transport
    dryden_w20: jnp.ndarray  # m/s, the intensity's wind speed at 20 ft
    dryden_altitude: jnp.ndarray  # m
    dryden_airspeed: jnp.ndarray  # m/s
    dryden_drag: jnp.ndarray  # 1/s, drag acceleration per unit gust speed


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


READING_DEFAULTS = {("servo_delay", "lag"): 0.01, ("servo_delay", "transport"): 0.01}
"""Default magnitudes of readings whose unit differs from the kind's default reading."""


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
        opts = {}
        for key, default in kind.options.items():
            val = spec.get(key, default)
            choices = _choices(name, key)
            if choices is not None:
                if not isinstance(val, str) or val not in choices:
                    raise ValueError(f"{w}.{key}: expected one of {list(choices)}, got {val!r}")
            elif isinstance(val, bool) or not isinstance(val, (int, float)) or not val >= 0:
                raise ValueError(f"{w}.{key}: expected a non-negative number, got {val!r}")
            elif key == "airspeed" and not val > 0:
                raise ValueError(f"{w}.airspeed: expected a positive speed in m/s, got {val!r}")
            opts[key] = val
        if opts.get("direction") == "random":
            if "sign" in spec:
                raise ValueError(f"{w}.sign: has no meaning with direction: random (the direction is drawn); "
                                 "use direction: axes to fix the signs")
            opts.pop("sign")
        default_mag = READING_DEFAULTS.get((name, opts.get("reading")), kind.default)
        mag = spec.get("magnitude", default_mag if default_mag is not None else e_nominal)
        lo, hi, _, sd, normal = _dist(mag, f"{w}.magnitude")
        if name in ("servo_delay", "bldc_delay", "dryden_turbulence") and (normal or lo < 0):
            raise ValueError(f"{w}.magnitude: {name} needs a fixed or uniform non-negative magnitude, got {mag!r}")
        if name == "servo_delay" and opts["reading"] == "slew_rate" and not lo > 0:
            raise ValueError(f"{w}.magnitude: the slew_rate reading needs seconds per 60 deg > 0, got {mag!r}")
        out.append({"kind": name, "magnitude": mag, **opts})
    return out


def label(specs) -> str:
    """A short name for a perturbation set, e.g. 'mass+inertia' or 'none'."""
    return "+".join(s["kind"] if isinstance(s, dict) else s for s in specs) or "none"


def build(specs, dtype=jnp.float32) -> PerturbationSet:
    """The traced PerturbationSet of normalized specs."""
    K = len(NAMES)
    a = {k: np.zeros(K) for k in ("on", "lo", "hi", "mu", "sd", "normal", "sign")}
    opt = dict(servo_transport=0.0, servo_rate=math.inf, bldc_transport=0.0, bldc_rate=math.inf,
               rd_direction=0.0, cd_direction=0.0, servo_offset=0.0, bldc_thrust=0.0, servo_reading=0.0,
               dryden_w20=0.0, dryden_altitude=10.0, dryden_airspeed=5.0, dryden_drag=0.0)
    for s in normalize(specs):
        name = s["kind"]
        i = INDEX[name]
        a["on"][i] = 1.0
        a["lo"][i], a["hi"][i], a["mu"][i], a["sd"][i], a["normal"][i] = _dist(s["magnitude"], name)
        a["sign"][i] = SIGNS[s.get("sign", "positive")]
        prefix = {"servo_delay": "servo", "bldc_delay": "bldc"}.get(name)
        if prefix:
            opt[f"{prefix}_transport"] = float(s["transport_delay"])
            opt[f"{prefix}_rate"] = float(s["rate_limit"])
        if name == "random_disturbance":
            opt["rd_direction"] = DIRECTIONS[s["direction"]]
        elif name == "constant_disturbance":
            opt["cd_direction"] = DIRECTIONS[s["direction"]]
        elif name == "servo_error":
            opt["servo_offset"] = SERVO_ERROR_READINGS[s["reading"]]
        elif name == "bldc_error":
            opt["bldc_thrust"] = BLDC_ERROR_ON[s["on"]]
        elif name == "servo_delay":
            opt["servo_reading"] = SERVO_DELAY_READINGS[s["reading"]]
        elif name == "dryden_turbulence":
            opt.update(dryden_w20=turbulence.INTENSITY_W20[s["intensity"]], dryden_altitude=float(s["altitude"]),
                       dryden_airspeed=float(s["airspeed"]), dryden_drag=float(s["drag"]))
    return PerturbationSet(**{k: precision.array(v, dtype) for k, v in a.items()},
                           **{k: precision.array(v, dtype) for k, v in opt.items()})


LAGGED = ("servo_delay", "bldc_delay")
"""The built-in kinds that give the actuators a time constant or a rate limit."""


def actuator_dynamics(specs) -> bool:
    """Whether these specs can give an actuator a lag or a rate limit (a static property of a cell:
    without, the rollout passes the delayed command through, ``rollout.actuator_stage``). A
    registered kind that acts on the actuators counts, whatever it changes."""
    return any(s["kind"] in LAGGED or KINDS[s["kind"]].acts_on == "actuators" for s in normalize(specs))


SEQUENCES = ("random_disturbance", "dryden_turbulence")
"""The built-in kinds that draw a disturbance sequence (``Draw.a_seq``)."""


def has_sequences(specs) -> bool:
    """Whether these specs can give a draw a disturbance sequence (static: without, a draw carries
    one zero value, ``setup.make_sim``). A registered kind that acts on the disturbance counts."""
    return any(s["kind"] in SEQUENCES or KINDS[s["kind"]].acts_on == "disturbance" for s in normalize(specs))


GYRO_FIX = ("give the actuators their bandwidth, e.g. {kind: bldc_delay, magnitude: 0.02} (a BLDC motor, ESC and "
            "propeller: 20-50 ms) and {kind: servo_delay, reading: lag, magnitude: 0.02, rate_limit: 10.47} (a "
            "hobby servo: 0.1 s per 60 deg), as sweeps/montecarlo.yaml does")


def unsound(specs, control_dt: float, servos: bool = True) -> list[str]:
    """Why these specs are physically unsound, if they are (an empty list if not): the gyroscopic
    reaction -(omega_B x h + dh/dt) with instantaneous actuators. A rotor whose speed, or a servo
    whose angle, changes within one control period hands the body the angular impulse
    J_r Delta(omega_n a_n), which real motors and servos spread over their time constant; the
    controller does not model it, and at high gain the loop diverges (docs/montecarlo.md).
    Instantaneous: no lag (bldc_delay off, or its smallest time constant below ``control_dt``) and
    no finite rate limit; for servos, a slew_rate reading or a rate_limit bounds the rate."""
    specs = normalize(specs)
    on = {s["kind"]: s for s in specs}
    if "gyroscopic" not in on:
        return []
    lo, hi, mu, sd, normal = _dist(on["gyroscopic"]["magnitude"], "gyroscopic")
    if not (mu != 0 or sd > 0 if normal else lo != 0 or hi != 0):  # a J_r scale that is never nonzero
        return []

    def tau(name):
        s = on.get(name)
        if s is None:
            return 0.0, math.inf
        lo = _dist(s["magnitude"], name)[0]
        if name == "servo_delay":
            if s["reading"] == "slew_rate":
                return 0.0, (math.pi / 3) / lo
            lo = lo if s["reading"] == "lag" else 0.0
        return lo, s["rate_limit"]

    jumps = []
    for name, what in (("bldc_delay", "rotor speeds"), ("servo_delay", "servo angles")):
        t, rate = tau(name)
        if (servos or name == "bldc_delay") and t < control_dt and math.isinf(rate):
            jumps.append(f"{what} ({name} {'off' if name not in on else f'time constant {t:g} s'})")
    if not jumps:
        return []
    return [f"the gyroscopic reaction with instantaneous {' and '.join(jumps)}: a change within one control "
            f"period ({control_dt:g} s) hands the body an angular impulse J_r Delta(omega a) that real actuators "
            f"spread over their time constant; the controller does not model it, and at high gain the loop "
            f"diverges. To fly real actuators, {GYRO_FIX}"]


def max_delay_steps(specs, dt: float) -> int:
    """Static length of the transport-delay line for these specs."""
    steps = [0]
    for s in normalize(specs):
        steps.append(round(s.get("transport_delay", 0.0) / dt))
        if s["kind"] == "servo_delay" and s["reading"] == "transport":
            steps[-1] += round(_dist(s["magnitude"], s["kind"])[1] / dt)
    return int(max(steps))


def draw_key(seed, index):
    """The key of draw ``index`` of a run with ``seed``."""
    return jax.random.fold_in(jax.random.PRNGKey(seed), index)


def no_quantiles(dtype=jnp.float32):
    """(K,) NaN: every magnitude drawn at random (see ``sample``)."""
    return jnp.full(len(NAMES), jnp.nan, dtype)


def _draw(ps: PerturbationSet, i, key, shape, q=None):
    """(magnitude, sign) of kind i: the magnitude from its distribution, the sign from its sign
    option (random: +-1 with equal odds). ``q`` (scalar, NaN: random) fixes the magnitude at that
    quantile of the kind's distribution (sensitivity analysis). ``i`` may be traced (``_short``).
    Every element's value depends only on the key, the kind and its flat index (JAX's partitionable
    threefry), so the first n elements of a longer draw are the draw of n elements."""
    k1, k2, k3 = jax.random.split(jax.random.fold_in(key, i), 3)
    dt = ps.lo.dtype
    u = jax.random.uniform(k1, shape, dt)
    z = jax.random.normal(k2, shape, dt)
    if q is not None:
        qc = jnp.clip(q, 1e-7, 1 - 1e-7)
        u = jnp.where(jnp.isnan(q), u, jnp.broadcast_to(q, shape).astype(dt))
        z = jnp.where(jnp.isnan(q), z, jnp.broadcast_to(jax.scipy.special.ndtri(qc), shape).astype(dt))
    mag = jnp.where(ps.normal[i] > 0, ps.mu[i] + ps.sd[i] * z, ps.lo[i] + (ps.hi[i] - ps.lo[i]) * u)
    one = jnp.ones((), dt)  # dt throughout: no float64 in a float32 cell under x64
    rsign = jnp.where(jax.random.bernoulli(k3, 0.5 * one, shape), one, -one)
    return mag, jnp.where(ps.sign[i] == 0, rsign, ps.sign[i])


def _sample(ps: PerturbationSet, i: int, key, shape, q=None, signed=True):
    """Magnitudes of kind i (``_draw``), signed as its sign option says, or unsigned."""
    mag, sign = _draw(ps, i, key, shape, q)
    return mag * sign if signed else mag


def _direction(key, i: int, n: int, dtype):
    """(n,) random horizontal directions, rad, of disturbance kind i."""
    return jax.random.uniform(jax.random.fold_in(jax.random.fold_in(key, i), 7), (n,), dtype, 0.0, 2 * jnp.pi)


def _horizontal(mag, sign, ang, random_direction):
    """(n, 2) horizontal disturbance, fraction of g, from a kind's (n, 2) magnitudes and signs: per
    axis with signs, or the resultant of the two per-axis magnitudes turned to the direction ang (n,)."""
    r = jnp.sqrt(jnp.sum(mag * mag, axis=1))
    turned = r[:, None] * jnp.stack([jnp.cos(ang), jnp.sin(ang)], axis=1)
    return jnp.where(random_direction > 0, turned, mag * sign)


SHORT = tuple(n for n in BUILT_IN if n != "random_disturbance")
"""The built-in kinds of at most a few values per draw, drawn together by ``_short``."""


def _short(ps: PerturbationSet, key, q, length: int) -> tuple[dict, jnp.ndarray]:
    """({kind: (magnitude, sign)}, each (length,), of every ``SHORT`` kind, and the constant
    disturbance's direction (1,), rad): the values of ``_draw`` and ``_direction`` (a kind's first
    n elements are its draw of n values), in three threefry hashes instead of one per random call
    (``omnijax.threefry``: XLA:CPU compiles each call into a loop of its own, a tenth of a second
    each). They are kept (``fusion.kept``): XLA:CPU would otherwise fuse a copy of the normal
    sample's inverse error function into each of their ~20 readers (docs/performance.md, "The
    prelude's compile"). The long sequences keep jax.random's calls: their keys broadcast to every
    counter of one hash cost a 4096-draw prelude 40 ms more (12 % of a 0.7 s flight)."""
    idx = np.array([INDEX[n] for n in SHORT])
    cd = SHORT.index("constant_disturbance")

    def draws(k, qs):
        dt = ps.lo.dtype
        ki = threefry.as_key(threefry.hash_many((k[None], idx))[0])  # fold_in(key, i) of each kind
        sub, dk = (threefry.as_key(h) for h in threefry.hash_many(
            (ki[:, None], np.arange(3)), (ki[cd][None], np.array([7]))))  # split(., 3); the direction's fold_in(., 7)
        bits, dbits = threefry.hash_many((sub[:, :, None], np.arange(length)), (dk[:, None], np.arange(1)))
        u, heads = (threefry.uniform((bits[0][:, j], bits[1][:, j]), dt) for j in (0, 2))
        z = threefry.normal((bits[0][:, 1], bits[1][:, 1]), dt)
        qk = qs[:, None]  # as ``_draw``, per kind
        u = jnp.where(jnp.isnan(qk), u, jnp.broadcast_to(qk, u.shape).astype(dt))
        z = jnp.where(jnp.isnan(qk), z, jnp.broadcast_to(jax.scipy.special.ndtri(jnp.clip(qk, 1e-7, 1 - 1e-7)),
                                                         z.shape).astype(dt))
        pick = lambda a: a[idx][:, None]  # noqa: E731
        mag = jnp.where(pick(ps.normal) > 0, pick(ps.mu) + pick(ps.sd) * z,
                        pick(ps.lo) + (pick(ps.hi) - pick(ps.lo)) * u)
        one = jnp.ones((), dt)
        rsign = jnp.where(heads < 0.5 * one, one, -one)
        return mag, jnp.where(pick(ps.sign) == 0, rsign, pick(ps.sign)), threefry.uniform(dbits, dt, 0.0, 2 * jnp.pi)[0]

    mag, sign, direction = fusion.kept(draws, key, q[idx])
    return {n: (mag[j], sign[j]) for j, n in enumerate(SHORT)}, direction


class Draw(NamedTuple):
    plant: Params  # what the plant is
    nominal: Params  # what the controller believes
    act: ActuatorParams
    a_const: jnp.ndarray  # (6,) constant disturbance acceleration, m/s^2 and rad/s^2
    a_seq: jnp.ndarray  # (n_dist, 3) disturbance acceleration sequence (winds, gusts), inertial, m/s^2
    M_d: jnp.ndarray  # (3,) external torque on the body, body axes, N m


def sample(ps: PerturbationSet, nominal: Params, limits, key, nu: int, dt, n_dist: int, dist_dt=None,
           q=None, n_rotors: int = 4, n_used=None, sequences: bool = True):
    """One draw: (Draw, dict of the sampled physical values). ``limits`` = (lo, hi) (nu,), the
    first ``n_rotors`` inputs rotor speeds and the rest servo angles; ``q`` (K,) quantiles of the
    magnitudes (NaN: random), see ``_sample``. ``dt`` (s): the plant step, a float or a traced scalar
    (``rollout.Span.dt``). ``n_dist`` is the sequences' length (a
    capacity, static); ``n_used`` (traced; None: ``n_dist``) how many of their values the flight reads,
    over which the sampled means are taken. ``sequences`` (static) False: no kind of the cell draws
    a sequence (``has_sequences``), so none is built (zeros, as an off kind gives): their code is
    not compiled, about a fifth of a small program's compile time."""
    on = lambda name: ps.on[INDEX[name]]  # noqa: E731
    f = nominal.m.dtype
    q = no_quantiles(f) if q is None else q
    nr, ns = n_rotors, nu - n_rotors
    short, cd_direction = _short(ps, key, q, max(nr, ns, 3, 2))

    def parts(name, shape=()):  # (magnitude, sign) of kind ``name``'s first prod(shape) values
        return tuple(a[:math.prod(shape)].reshape(shape) for a in short[name])

    def val(name, shape=(), signed=True):
        mag, sign = parts(name, shape)
        return mag * sign if signed else mag

    one = jnp.ones((), f)
    dist_dt = dt if dist_dt is None else dist_dt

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

    inf = jnp.asarray(jnp.inf, f)
    sd_on, sd_val = on("servo_delay"), val("servo_delay", signed=False)
    reading = ps.servo_reading
    servo_tau = sd_on * jnp.where(reading == 1, sd_val, 0.0)
    servo_transport = sd_on * (ps.servo_transport + jnp.where(reading == 2, sd_val, 0.0))
    slew = jnp.where((reading == 0) & (sd_on > 0), (jnp.pi / 3) / jnp.maximum(sd_val, 1e-12), inf)  # rad/s
    servo_rate = jnp.minimum(jnp.where(sd_on > 0, ps.servo_rate, inf), slew)
    tau = jnp.concatenate([jnp.full(nr, on("bldc_delay") * val("bldc_delay", signed=False), f),
                           jnp.full(ns, servo_tau, f)])
    delay = jnp.concatenate([
        jnp.full(nr, jnp.round(on("bldc_delay") * ps.bldc_transport / dt), f),
        jnp.full(ns, jnp.round(servo_transport / dt), f)]).astype(jnp.int32)
    rate = jnp.concatenate([jnp.full(nr, jnp.where(on("bldc_delay") > 0, ps.bldc_rate, inf), f),
                            jnp.full(ns, servo_rate, f)])
    eps_b = on("bldc_error") * val("bldc_error", (nr,))
    gain_b = jnp.where(ps.bldc_thrust > 0, jnp.sqrt(jnp.maximum(1 + eps_b, 0.0)), 1 + eps_b)
    eps_s = on("servo_error") * val("servo_error", (ns,))
    gain_s = jnp.where(ps.servo_offset > 0, 1.0, 1 + eps_s)
    offset_s = jnp.where(ps.servo_offset > 0, eps_s * SERVO_OFFSET_SCALE, 0.0)
    act = ActuatorParams(tau, delay, rate, jnp.concatenate([gain_b, gain_s]),
                         jnp.concatenate([jnp.zeros(nr, f), offset_s]), limits[0], limits[1])

    xi_c = on("constant_disturbance") * _horizontal(*parts("constant_disturbance", (1, 2)), cd_direction,
                                                     ps.cd_direction)[0]
    a_const = jnp.concatenate([xi_c * nominal.g, jnp.zeros(4, f)])
    # The two sequences (n_dist values per draw) are computed only when their kind is on: ``ps`` is
    # the cell's, the same for every draw, so under vmap the conditional stays one (off: zeros).
    def when_on(name, fn, shape):
        if not sequences:
            return jnp.zeros(shape, f)
        return jax.lax.cond(on(name) > 0, fn, lambda: jnp.zeros(shape, f))

    i_rd = INDEX["random_disturbance"]
    xi = when_on("random_disturbance",
                 lambda: on("random_disturbance") * _horizontal(*_draw(ps, i_rd, key, (n_dist, 2), q[i_rd]),
                                                                _direction(key, i_rd, n_dist, f), ps.rd_direction),
                 (n_dist, 2))
    if n_used is not None:  # the values past the flight's are never read: zero, so that sums are the flight's
        xi = jnp.where((jnp.arange(n_dist) < n_used)[:, None], xi, 0.0)
    a_seq = jnp.concatenate([xi * nominal.g, jnp.zeros((n_dist, 1), f)], axis=1)

    def gusts():  # Dryden gusts, generated once per draw at the disturbance rate, by a scan of their own
        filt = turbulence.make_filter(ps.dryden_w20 * val("dryden_turbulence", signed=False), ps.dryden_altitude,
                                      ps.dryden_airspeed, dist_dt, f)
        gust = turbulence.gust_sequence(filt, jax.random.fold_in(key, 1000 + INDEX["dryden_turbulence"]), n_dist)
        return on("dryden_turbulence") * ps.dryden_drag * gust.astype(f)

    a_seq = a_seq + when_on("dryden_turbulence", gusts, (n_dist, 3))
    M_d = on("torque_disturbance") * val("torque_disturbance", (3,))

    draw = Draw(plant, ctrl, act, a_const, a_seq, M_d)
    registered = {}
    for name in NAMES[len(BUILT_IN):]:
        kind, flag = KINDS[name], on(name)
        value = flag * _sample(ps, INDEX[name], key, tuple(kind.shape), q[INDEX[name]], signed="sign" in kind.options)
        new = kind.apply(draw, value)
        draw = draw._replace(**{fld: jax.tree.map(lambda a, b, f=flag: jnp.where(f > 0, a, b).astype(b.dtype),
                                                  getattr(new, fld), getattr(draw, fld))
                                for fld in ACTS_ON[kind.acts_on]})
        registered[f"{name}_value"] = value if value.ndim == 0 else value[0]
    plant = draw.plant

    def mean(seq):  # over the values the flight reads (the others are zero), times 1/n as XLA divides by a constant
        if n_used is None:
            return seq.mean()
        return jnp.sum(seq) * (jnp.ones((), seq.dtype) / jnp.asarray(n_used, seq.dtype))

    def servo(arr):  # the first servo's setting (all servos share it); without servos NaN (0 steps of delay)
        return arr[nr] if ns else jnp.zeros((), arr.dtype) if arr.dtype == jnp.int32 else jnp.asarray(jnp.nan, f)

    values = dict(m_plant=plant.m, Jxx_plant=plant.J[0], Jyy_plant=plant.J[1], Jzz_plant=plant.J[2],
                  k_f_plant=plant.k_f, k_m_plant=plant.k_m, J_r_plant=plant.J_r, e_plant=plant.e, e_ctrl=ctrl.e,
                  tau_bldc=tau[0], tau_servo=servo(tau), delay_steps_bldc=delay[0], delay_steps_servo=servo(delay),
                  rate_servo=servo(rate), xi_const_x=xi_c[0], xi_const_y=xi_c[1],
                  xi_rand_mean_x=mean(xi[:, 0]), xi_rand_mean_y=mean(xi[:, 1]),
                  M_d_x=M_d[0], M_d_y=M_d[1], M_d_z=M_d[2])
    values.update({f"bldc_gain_{i + 1}": act.gain[i] for i in range(nr)})
    values.update({f"servo_gain_{i + 1}": act.gain[nr + i] for i in range(ns)})
    values.update({f"servo_offset_{i + 1}": act.offset[nr + i] for i in range(ns)})
    values.update(registered)
    return draw, values


def is_deterministic(specs) -> bool:
    """True when no enabled kind draws anything at random: every draw is then the same run."""
    for s in normalize(specs):
        lo, hi, _, sd, normal = _dist(s["magnitude"], s["kind"])
        if s["kind"] in ("random_disturbance", "dryden_turbulence") and not (lo == hi == 0 and not normal):
            return False
        if s.get("direction") == "random":
            return False
        if (normal and sd > 0) or lo != hi or s.get("sign") == "random":
            return False
    return True
