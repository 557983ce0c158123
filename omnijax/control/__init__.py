"""Controllers: one interface, two feedback laws, one allocation.

Each controller module provides ``init(model) -> cstate`` and
``wrench(model, cstate, x, ref, dt_c, saturated) -> (cstate, body wrench (6,))`` (``saturated``:
an actuator was clamped during the last control period, for anti-windup); the allocation
v = G_b^+ wrench and the inverse map v -> u are shared (``step``). The allocation is an option of
both controllers (``bounded.ALLOCATIONS``): 'min_norm' (the paper's, default), 'bounded' (within
the actuator ranges) or 'bounded_rate' (also within the rate limits over one control period)."""
from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from .. import configs, defaults as D
from ..params import Params, default_params
from . import allocation, bounded, pid, smc
from .bounded import ALLOCATIONS as ALLOCATIONS, get_allocation as get_allocation

CONTROLLERS = {"smc": smc, "pid": pid}
GAINS = {"smc": smc.SMCGains, "pid": pid.PIDGains}


class ControlModel(NamedTuple):
    """What the controller knows: its nominal model, G_b^+ of that model, its gains."""

    nominal: Params
    Gb_pinv: jnp.ndarray  # (nv, 6)
    gains: NamedTuple
    bounded: bounded.BoundedModel | None = None  # the bounds the allocation knows (None: min-norm only)


def get_controller(kind: str):
    key = str(kind).strip().lower().replace("-", "_")
    key = {"pid_based": "pid", "sliding_mode": "smc"}.get(key, key)
    if key not in CONTROLLERS:
        raise ValueError(f"unknown controller {kind!r}; expected one of {sorted(CONTROLLERS)}")
    return key


def make_gains(kind: str, overrides: dict | None = None, dtype=jnp.float32, robust: bool = True):
    """Gains of controller ``kind`` (defaults filled, validated). ``robust=False`` sets the SMC's k to 0."""
    kind = get_controller(kind)
    mod = CONTROLLERS[kind]
    overrides = dict(overrides or {})
    unknown = set(overrides) - set(GAINS[kind]._fields)
    if unknown:
        raise ValueError(f"unknown {kind} gain(s) {sorted(unknown)}; expected some of {list(GAINS[kind]._fields)}")
    vals = {}
    for name in GAINS[kind]._fields:
        raw = overrides.get(name, mod.DEFAULT_GAINS[name])
        a = np.asarray(raw, dtype=float)
        a = np.broadcast_to(a, (6,)).copy() if a.ndim == 0 else a
        if a.shape != (6,) or not np.all(np.isfinite(a)):
            raise ValueError(f"{kind} gain {name!r} must be a finite number or 6 numbers, got {raw!r}")
        if name in getattr(mod, "SWITCHES", ()) and not np.all((a == 0) | (a == 1)):
            raise ValueError(f"{kind} gain {name!r} is a switch: true/false or 1/0 per channel, got {raw!r}")
        if name in mod.POSITIVE and not np.all(a > 0):
            raise ValueError(f"{kind} gain {name!r} must be positive, got {a.tolist()}")
        if not np.all(a >= 0):
            raise ValueError(f"{kind} gain {name!r} must be non-negative, got {a.tolist()}")
        vals[name] = jnp.asarray(a, dtype=dtype)
    if kind == "smc" and not robust:
        vals["k"] = jnp.zeros(6, dtype=dtype)
    return GAINS[kind](**vals)


def control_model(cfg, nominal: Params, gains, limits=None, du=None) -> ControlModel:
    """Precompute G_b^+ of the nominal model (once per draw, outside the time loop). ``limits``
    = (lo, hi) (nu,) actuator ranges and ``du`` (nu,) the largest change per control period
    (rate x dt_c; None: unknown) are what the bounded allocation knows."""
    Gb = configs.G_b(cfg, nominal)
    pinv = allocation.pinv_rows(Gb, scale=nominal.k_f)
    bm = None if limits is None else bounded.make_model(Gb, pinv, nominal.k_f, limits, du)
    return ControlModel(nominal, pinv, gains, bm)


def step_limited(cfg, kind: str, model: ControlModel, cstate, x, ref, dt_c, saturated=False, alloc="min_norm",
                 u_prev=None):
    """One control update: (cstate, u_cmd, bounded.Activity or None). ``alloc`` (static): 'min_norm'
    gives u = inverse(G_b^+ w_b) (eq. psudo2, ucomp); 'bounded' / 'bounded_rate' the bound-aware
    allocation (``bounded.allocate``), which needs ``model.bounded`` and ``u_prev`` (the last command).
    The activity flags say whether the min-norm command left a range or the rate box."""
    cstate, wb = CONTROLLERS[kind].wrench(model, cstate, x, ref, dt_c, jnp.asarray(saturated))
    v_star = model.Gb_pinv @ wb
    u_mn = configs.inverse(cfg, v_star)
    bm = model.bounded
    if alloc == "min_norm":
        act = None if bm is None or u_prev is None else bounded.activity(cfg, bm, u_mn, u_prev)
        return cstate, u_mn, act
    if bm is None:
        raise ValueError(f"allocation {alloc!r} needs the actuator limits: build the model with "
                         f"control_model(cfg, nominal, gains, limits)")
    u_prev = u_mn if u_prev is None else u_prev
    u, act = bounded.allocate(cfg, bm, v_star, wb / model.nominal.k_f, u_prev, alloc == "bounded_rate")
    return cstate, u, act


def step(cfg, kind: str, model: ControlModel, cstate, x, ref, dt_c, saturated=False, alloc="min_norm", u_prev=None):
    """One control update: (cstate, u_cmd). u = inverse(G_b^+ w_b), or the bounded allocation."""
    cstate, u, _ = step_limited(cfg, kind, model, cstate, x, ref, dt_c, saturated, alloc, u_prev)
    return cstate, u


class Controller:
    """A bound controller for use outside omnijax's rollout (external plants, MuJoCo)."""

    def __init__(self, kind, cfg, nominal=None, gains=None, robust=True, dt_c=1e-3, allocation=D.ALLOCATION,
                 limits=None, rates=None):
        self.kind = get_controller(kind)
        self.allocation = get_allocation(allocation)
        self.cfg = configs.get_config(cfg) if isinstance(cfg, str) else cfg
        configs.require_full_rank(self.cfg, f"the {self.kind} controller")
        nominal = default_params(jax.dtypes.canonicalize_dtype(jnp.float64)) if nominal is None else nominal
        g = gains if isinstance(gains, GAINS[self.kind]) else make_gains(self.kind, gains, nominal.m.dtype, robust)
        if self.allocation != "min_norm" and limits is None:
            from ..setup import default_limits

            limits = default_limits(self.cfg, dtype=nominal.m.dtype)
        du = None if rates is None else jnp.asarray(rates, nominal.m.dtype) * dt_c
        self.model = control_model(self.cfg, nominal, g, limits, du)
        self.dt_c = dt_c

    def init(self):
        return CONTROLLERS[self.kind].init(self.model)

    def step(self, cstate, x, ref, saturated=False, u_prev=None):
        """(cstate, u_cmd); ``u_prev`` (the last command) is used by the bounded allocations."""
        return step(self.cfg, self.kind, self.model, cstate, x, ref, self.dt_c, saturated, self.allocation, u_prev)


def make_controller(kind, cfg, nominal=None, gains=None, robust=True, dt_c=1e-3, allocation=D.ALLOCATION,
                    limits=None, rates=None) -> Controller:
    """Controller ``kind`` ('smc' or 'pid') for configuration ``cfg`` with its nominal model;
    ``allocation`` 'min_norm' (default), 'bounded' or 'bounded_rate' with ``limits`` (lo, hi) (default
    ``setup.default_limits``) and servo/rotor ``rates`` (nu,) per second (bounded_rate)."""
    return Controller(kind, cfg, nominal, gains, robust, dt_c, allocation, limits, rates)
