"""Controllers: one interface, two feedback laws, one allocation.

Each controller is one module of this package that declares ``INTERFACE`` (below; it is
registered under its module name at import, docs/EXTENDING.md): its gains, its robust gain (or
None), ``init(model) -> cstate`` and
``wrench(model, cstate, x, ref, dt_c, saturated) -> (cstate, body wrench (6,))`` (``saturated``:
an actuator was clamped during the last control period, for anti-windup); the allocation
v = G_b^+ wrench and the inverse map v -> u are shared (``step``). The allocation is an option of
both controllers (``bounded.ALLOCATIONS``): 'min_norm' (the paper's, default), 'bounded' (within
the actuator ranges) or 'bounded_rate' (also within the rate limits over one control period)."""
from __future__ import annotations

import importlib
import pkgutil
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from .. import actuators, configs, defaults as D, frames, precision
from ..params import Params, default_params
from . import allocation, bounded
from .bounded import ALLOCATIONS as ALLOCATIONS, get_allocation as get_allocation

CONTROLLERS: dict = {}  # name -> controller module (``register``)
ALIASES = {"pid_based": "pid", "sliding_mode": "smc"}
INTERFACE = ("Gains", "DEFAULT_GAINS", "ROBUST_GAIN", "init", "wrench")
"""What a controller module declares (docs/EXTENDING.md): ``Gains``, a NamedTuple of gain arrays of
any shape; ``DEFAULT_GAINS`` {name: value} (the value's shape is the gain's); ``ROBUST_GAIN``, the
name of the (6,) gain that bisection scales by kappa (the UIF is its ratio), or None;
``init(model) -> cstate``; ``wrench(model, cstate, x, ref, dt_c, saturated) -> (cstate, w_b (6,))``.
Optional: ``POSITIVE`` and ``SWITCHES``, names of gains that must be > 0 or 0/1, and
``wrench_so3`` (same signature, on the quaternion state of ``attitude: so3``; ``omnijax.attitude``)."""


def register(name: str, module, aliases=()):
    """Add controller ``module`` under ``name`` (one file per controller: it calls this at import)."""
    missing = [a for a in INTERFACE if not hasattr(module, a)]
    if missing:
        raise ValueError(f"controller {name!r} does not declare {missing} (see control.INTERFACE)")
    rg = module.ROBUST_GAIN
    if rg is not None and (rg not in module.Gains._fields or np.shape(module.DEFAULT_GAINS[rg]) not in ((), (6,))):
        raise ValueError(f"controller {name!r}: ROBUST_GAIN {rg!r} must name a gain of 6 channels (or None)")
    CONTROLLERS[name] = module
    ALIASES.update({a: name for a in aliases})
    return module


class ControlModel(NamedTuple):
    """What the controller knows: its nominal model, G_b^+ of that model, its gains."""

    nominal: Params
    Gb_pinv: jnp.ndarray  # (nv, 6)
    gains: NamedTuple
    bounded: bounded.BoundedModel | None = None  # the bounds the allocation knows (None: min-norm only)


for _info in pkgutil.iter_modules(__path__):  # every module of this package that declares ROBUST_GAIN
    _mod = importlib.import_module(f"{__name__}.{_info.name}")
    if hasattr(_mod, "ROBUST_GAIN"):
        register(_info.name, _mod)
BUILT_IN = dict(CONTROLLERS)  # this package's own (``runner.own_code``: a registered one is someone else's code)


def get_controller(kind: str):
    key = str(kind).strip().lower().replace("-", "_")
    key = ALIASES.get(key, key)
    if key not in CONTROLLERS:
        raise ValueError(f"unknown controller {kind!r}; expected one of {sorted(CONTROLLERS)}")
    return key


def require_attitude(kind: str, attitude: str) -> None:
    """Refuse a controller that has no law for the attitude representation (ValueError)."""
    if attitude == "so3" and not hasattr(CONTROLLERS[get_controller(kind)], "wrench_so3"):
        raise ValueError(f"controller {kind!r} has no SO(3) law (wrench_so3), so it cannot fly attitude 'so3'; "
                         f"use attitude 'euler'")


def robust_gain(kind: str):
    """The name of controller ``kind``'s robust gain (scaled by kappa in bisection), or None."""
    return CONTROLLERS[get_controller(kind)].ROBUST_GAIN


def make_gains(kind: str, overrides: dict | None = None, dtype=jnp.float32, robust: bool = True):
    """Gains of controller ``kind`` (defaults filled, validated; each gain has its default's shape,
    and a single number fills it). ``robust=False`` sets the robust gain (``ROBUST_GAIN``) to 0."""
    kind = get_controller(kind)
    mod = CONTROLLERS[kind]
    fields = mod.Gains._fields
    overrides = dict(overrides or {})
    unknown = set(overrides) - set(fields)
    if unknown:
        raise ValueError(f"unknown {kind} gain(s) {sorted(unknown)}; expected some of {list(fields)}")
    vals = {}
    for name in fields:
        raw = overrides.get(name, mod.DEFAULT_GAINS[name])
        shape = np.shape(mod.DEFAULT_GAINS[name])
        a = np.asarray(raw, dtype=float)
        a = np.broadcast_to(a, shape).copy() if a.ndim == 0 else a
        if a.shape != shape or not np.all(np.isfinite(a)):
            raise ValueError(f"{kind} gain {name!r} must be a finite number or {int(np.prod(shape))} numbers, "
                             f"got {raw!r}")
        if name in getattr(mod, "SWITCHES", ()) and not np.all((a == 0) | (a == 1)):
            raise ValueError(f"{kind} gain {name!r} is a switch: true/false or 1/0 per channel, got {raw!r}")
        if name in getattr(mod, "POSITIVE", ()) and not np.all(a > 0):
            raise ValueError(f"{kind} gain {name!r} must be positive, got {a.tolist()}")
        if not np.all(a >= 0):
            raise ValueError(f"{kind} gain {name!r} must be non-negative, got {a.tolist()}")
        vals[name] = precision.array(a, dtype)
    if mod.ROBUST_GAIN is not None and not robust:
        vals[mod.ROBUST_GAIN] = jnp.zeros_like(vals[mod.ROBUST_GAIN])
    return mod.Gains(**vals)


def control_model(cfg, nominal: Params, gains, limits=None, du=None) -> ControlModel:
    """Precompute G_b^+ of the nominal model (once per draw, outside the time loop). ``limits``
    = (lo, hi) (nu,) actuator ranges and ``du`` (nu,) the largest change per control period
    (rate x dt_c; None: unknown) are what the bounded allocation knows."""
    Gb = configs.G_b(cfg, nominal)
    pinv = allocation.pinv_rows(Gb, scale=nominal.k_f)
    bm = None if limits is None else bounded.make_model(Gb, pinv, nominal.k_f, limits, du)
    return ControlModel(nominal, pinv, gains, bm)


def step_limited(cfg, kind: str, model: ControlModel, cstate, x, ref, dt_c, saturated=False, alloc="min_norm",
                 u_prev=None, attitude=D.ATTITUDE):
    """One control update: (cstate, u_cmd, bounded.Activity or None). ``alloc`` (static): 'min_norm'
    gives u = inverse(G_b^+ w_b) (eq. psudo2, ucomp); 'bounded' / 'bounded_rate' the bound-aware
    allocation (``bounded.allocate``), which needs ``model.bounded`` and ``u_prev`` (the last command).
    The activity flags say whether the min-norm command left a range or the rate box. ``attitude``
    (static): 'euler' (x (12,), ``wrench``) or 'so3' (x (13,), ``wrench_so3``)."""
    law = CONTROLLERS[kind].wrench if attitude == "euler" else CONTROLLERS[kind].wrench_so3
    cstate, wb = law(model, cstate, x, ref, dt_c, jnp.asarray(saturated))
    v_star = frames.mv(model.Gb_pinv, wb)
    u_mn = configs.inverse(cfg, v_star)
    bm = model.bounded
    if alloc == "min_norm":
        act = None if bm is None or u_prev is None else bounded.activity(cfg, bm, u_mn, u_prev, v_star)
        return cstate, u_mn, act
    if bm is None:
        raise ValueError(f"allocation {alloc!r} needs the actuator limits: build the model with "
                         f"control_model(cfg, nominal, gains, limits)")
    u_prev = u_mn if u_prev is None else u_prev
    u, act = bounded.allocate(cfg, bm, v_star, wb / model.nominal.k_f, u_prev, alloc == "bounded_rate")
    return cstate, u, act


def step(cfg, kind: str, model: ControlModel, cstate, x, ref, dt_c, saturated=False, alloc="min_norm", u_prev=None,
         attitude=D.ATTITUDE):
    """One control update: (cstate, u_cmd). u = inverse(G_b^+ w_b), or the bounded allocation."""
    cstate, u, _ = step_limited(cfg, kind, model, cstate, x, ref, dt_c, saturated, alloc, u_prev, attitude)
    return cstate, u


class Controller:
    """A bound controller for use outside omnijax's rollout (external plants, MuJoCo)."""

    def __init__(self, kind, cfg, nominal=None, gains=None, robust=True, dt_c=1e-3, allocation=D.ALLOCATION,
                 limits=None, rates=None, attitude=D.ATTITUDE):
        self.kind = get_controller(kind)
        self.allocation = get_allocation(allocation)
        require_attitude(self.kind, attitude)
        self.attitude = attitude
        self.cfg = configs.get_config(cfg) if isinstance(cfg, str) else cfg
        configs.require_full_rank(self.cfg, f"the {self.kind} controller")
        nominal = default_params(jax.dtypes.canonicalize_dtype(jnp.float64)) if nominal is None else nominal
        mod = CONTROLLERS[self.kind]
        g = gains if isinstance(gains, mod.Gains) else make_gains(self.kind, gains, nominal.m.dtype, robust)
        if self.allocation != "min_norm" and limits is None:
            limits = actuators.default_limits(self.cfg, dtype=nominal.m.dtype)
        du = None if rates is None else jnp.asarray(rates, nominal.m.dtype) * dt_c
        self.model = control_model(self.cfg, nominal, g, limits, du)
        self.dt_c = dt_c

    def init(self):
        return CONTROLLERS[self.kind].init(self.model)

    def step(self, cstate, x, ref, saturated=False, u_prev=None):
        """(cstate, u_cmd); ``u_prev`` (the last command) is used by the bounded allocations."""
        return step(self.cfg, self.kind, self.model, cstate, x, ref, self.dt_c, saturated, self.allocation, u_prev,
                    self.attitude)


def make_controller(kind, cfg, nominal=None, gains=None, robust=True, dt_c=1e-3, allocation=D.ALLOCATION,
                    limits=None, rates=None, attitude=D.ATTITUDE) -> Controller:
    """Controller ``kind`` ('smc' or 'pid') for configuration ``cfg`` with its nominal model;
    ``allocation`` 'min_norm' (default), 'bounded' or 'bounded_rate' with ``limits`` (lo, hi) (default
    ``actuators.default_limits``) and servo/rotor ``rates`` (nu,) per second (bounded_rate); ``attitude``
    'euler' (x (12,)) or 'so3' (x = [p, q, p', omega_B] (13,), the controller's SO(3) law)."""
    return Controller(kind, cfg, nominal, gains, robust, dt_c, allocation, limits, rates, attitude)
