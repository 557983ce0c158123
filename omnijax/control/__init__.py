"""Controllers: one interface, two feedback laws, one allocation.

Each controller module provides ``init(model) -> cstate`` and
``wrench(model, cstate, x, ref, dt_c, saturated) -> (cstate, body wrench (6,))`` (``saturated``:
an actuator was clamped during the last control period, for anti-windup); the allocation
v = G_b^+ wrench and the inverse map v -> u are shared (``step``)."""
from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from .. import configs
from ..params import Params, default_params
from . import allocation, pid, smc

CONTROLLERS = {"smc": smc, "pid": pid}
GAINS = {"smc": smc.SMCGains, "pid": pid.PIDGains}


class ControlModel(NamedTuple):
    """What the controller knows: its nominal model, G_b^+ of that model, its gains."""

    nominal: Params
    Gb_pinv: jnp.ndarray  # (nv, 6)
    gains: NamedTuple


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


def control_model(cfg, nominal: Params, gains) -> ControlModel:
    """Precompute G_b^+ of the nominal model (once per draw, outside the time loop)."""
    Gb = configs.G_b(cfg, nominal)
    return ControlModel(nominal, allocation.pinv_rows(Gb, scale=nominal.k_f), gains)


def step(cfg, kind: str, model: ControlModel, cstate, x, ref, dt_c, saturated=False):
    """One control update: (cstate, u_cmd). u = inverse(G_b^+ w_b)."""
    cstate, wb = CONTROLLERS[kind].wrench(model, cstate, x, ref, dt_c, jnp.asarray(saturated))
    return cstate, configs.inverse(cfg, model.Gb_pinv @ wb)


class Controller:
    """A bound controller for use outside omnijax's rollout (external plants, MuJoCo)."""

    def __init__(self, kind, cfg, nominal=None, gains=None, robust=True, dt_c=1e-3):
        self.kind = get_controller(kind)
        self.cfg = configs.get_config(cfg) if isinstance(cfg, str) else cfg
        configs.require_full_rank(self.cfg, f"the {self.kind} controller")
        nominal = default_params(jax.dtypes.canonicalize_dtype(jnp.float64)) if nominal is None else nominal
        g = gains if isinstance(gains, GAINS[self.kind]) else make_gains(self.kind, gains, nominal.m.dtype, robust)
        self.model = control_model(self.cfg, nominal, g)
        self.dt_c = dt_c

    def init(self):
        return CONTROLLERS[self.kind].init(self.model)

    def step(self, cstate, x, ref, saturated=False):
        return step(self.cfg, self.kind, self.model, cstate, x, ref, self.dt_c, saturated)


def make_controller(kind, cfg, nominal=None, gains=None, robust=True, dt_c=1e-3) -> Controller:
    """Controller ``kind`` ('smc' or 'pid') for configuration ``cfg`` with its nominal model."""
    return Controller(kind, cfg, nominal, gains, robust, dt_c)
