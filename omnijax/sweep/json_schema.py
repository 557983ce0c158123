"""The JSON Schema of sweep files (``omnijax schema``), built from the live schema constants.

Editors that speak the YAML language server complete and check a sweep file with it:

    omnijax schema > sweep.schema.json
    # first line of the sweep file:
    # yaml-language-server: $schema=sweep.schema.json

The schema checks shapes (keys, types, choices); the full checks (cell by cell, with the
core's own messages) stay with ``omnijax validate``. Keys the schema does not describe in
detail (new sections of other modes) are accepted as mappings.
"""
from __future__ import annotations

import inspect

NUMBER = {"type": "number"}
NUMBER_OR_NULL = {"type": ["number", "null"]}


def _value_schema(default):
    if isinstance(default, bool):
        return {"type": "boolean", "default": default}
    if isinstance(default, int):
        return {"type": "integer", "default": default}
    if isinstance(default, float):
        return {"type": "number", "default": default}
    if isinstance(default, str):
        return {"type": "string", "default": default}
    return {}


def _obj(props: dict, desc: str = "", extra=False) -> dict:
    out = {"type": "object", "properties": props, "additionalProperties": extra}
    if desc:
        out["description"] = desc
    return out


def _magnitude() -> dict:
    pair = {"type": "array", "items": NUMBER, "minItems": 2, "maxItems": 2}
    return {"description": "a number, {uniform: [lo, hi]} or {normal: [mean, std]}",
            "anyOf": [NUMBER, _obj({"uniform": pair}) | {"required": ["uniform"]},
                      _obj({"normal": pair}) | {"required": ["normal"]}]}


def _perturbation_spec() -> dict:
    from .. import perturbations

    specs = []
    for name, kind in perturbations.KINDS.items():
        props = {"kind": {"const": name, "description": kind.doc}, "magnitude": _magnitude()}
        for opt, default in kind.options.items():
            choices = {"sign": perturbations.SIGNS}.get(opt)
            for table_name in ("DIRECTIONS", "SERVO_ERROR_READINGS", "BLDC_ERROR_ON", "SERVO_DELAY_READINGS"):
                table = getattr(perturbations, table_name, None)
                if isinstance(default, str) and table and default in table and choices is None:
                    choices = table
            numeric = isinstance(default, (int, float)) and not isinstance(default, bool)
            props[opt] = {"enum": list(choices)} if choices else (NUMBER if numeric else _value_schema(default))
        specs.append(_obj(props, f"{name} ({kind.unit})") | {"required": ["kind"]})
    return {"anyOf": [{"enum": list(perturbations.KINDS)}, *specs]}


def _axes() -> dict:
    from .. import configs, trajectories
    from ..params import Params

    maneuver = {"anyOf": [{"enum": sorted(trajectories.MANEUVERS)},
                          {"type": "object", "properties": {"kind": {"enum": ["sinusoid", "hover", "helix"]}},
                           "required": ["kind"], "additionalProperties": True}]}
    params = _obj({k: {"anyOf": [NUMBER, {"type": "array", "items": NUMBER, "minItems": 3, "maxItems": 3}]}
                   for k in Params._fields}, "overrides of the physical parameters (SI units)")
    values = {"config": {"enum": sorted(configs.CONFIGS)}, "controller": {"enum": ["smc", "pid"]},
              "maneuver": maneuver, "params": params,
              "gains": {"type": "object", "additionalProperties": {"anyOf": [NUMBER, {"type": "array"}]}},
              "kappa": {"type": "number", "minimum": 0}}
    axes = {a: {"anyOf": [v, {"type": "array", "items": v, "minItems": 1}]} for a, v in values.items()}
    pset = {"type": "array", "items": _perturbation_spec()}
    axes["perturbations"] = {"type": "array", "items": pset, "minItems": 1,
                             "description": "perturbation sets: each a list of kinds or specs; [] = nominal"}
    return axes


def schema() -> dict:
    """The JSON Schema (draft 2020-12) of a sweep file."""
    from .. import engine, rollout
    from . import schema as sw

    sim = {k: _value_schema(v) for k, v in engine.SIM_DEFAULTS.items()}
    sim["dtype"] = {"enum": ["float32", "float64"], "default": "float32"}
    if "initial" in sim:
        sim["initial"] = {"enum": ["reference", "rest"], "default": engine.SIM_DEFAULTS["initial"]}
    if "allocation" in sim:
        from ..control.bounded import ALLOCATIONS

        sim["allocation"] = {"enum": list(ALLOCATIONS), "default": engine.SIM_DEFAULTS["allocation"],
                             "description": "min_norm: the paper's G_b^+ w; bounded: within the actuator ranges; "
                                            "bounded_rate: also within the rate limits over one control period"}
    sim["control_dt"] = {"type": "number", "exclusiveMinimum": 0, "description": "s, a whole multiple of dt"}
    crit = {k: {"type": "number", "exclusiveMinimum": 0, "default": p.default}
            for k, p in inspect.signature(rollout.default_criteria).parameters.items() if k != "dtype"}
    limits = {k: NUMBER_OR_NULL | {"default": v} for k, v in engine.LIMIT_DEFAULTS.items()}
    try:
        from .. import bisect

        pass_props = {k: NUMBER_OR_NULL for k in bisect.PassCriterion.__dataclass_fields__}
        search = getattr(bisect, "SEARCH_DEFAULTS", None) or {}
        bisect_props = {k: _value_schema(v) for k, v in search.items()}
        if "reading" in bisect_props and hasattr(bisect, "READINGS"):
            bisect_props["reading"] = {"enum": list(bisect.READINGS), "default": search["reading"]}
    except ImportError:
        pass_props, bisect_props = {}, {}
    axes = _axes()
    grid = _obj(axes, "crossed axes: every combination is a cell") | {"required": ["config"]}
    props = {
        "name": {"type": "string", "pattern": sw.NAME_RE.pattern, "description": "names the sweep and its folder"},
        "description": {"type": "string"},
        "seed": {"type": "integer", "minimum": 0, "default": 0},
        "draws": {"type": "integer", "minimum": 1, "default": 1, "description": "Monte Carlo draws per cell"},
        "chunk": {"type": "integer", "minimum": 1, "default": 256, "description": "draws per part file"},
        "mode": {"enum": list(sw.MODES), "default": "simulate"},
        "sim": _obj(sim, "time settings, shared by all cells"),
        "limits": _obj(limits, "actuator limits (null: unbounded)"),
        "criteria": _obj(crit, "settling bands and failure thresholds"),
        "pass": _obj(pass_props, "when a run passes (bisect, sensitivity)", extra=True),
        "bisect": _obj(bisect_props, "the gain search (bisect mode)", extra=not bisect_props),
        "grid": grid,
        "zip": _obj(axes, "zipped axes: lists of equal length, element i with element i"),
        "output": {"type": "string", "description": "results folder inside the working directory (--out: anywhere)"},
        "report": _obj({"table": {"enum": list(sw.TABLES)}}),
    }
    for key in sw.TOP:  # sections this module does not know in detail
        props.setdefault(key, {"type": "object"})
    return {"$schema": "https://json-schema.org/draft/2020-12/schema", "title": "omnijax sweep file",
            "description": "A grid of cells (configuration x controller x maneuver x parameters x perturbation sets "
                           "x gains x kappa) and Monte Carlo draws per cell; see sweeps/README.md.",
            "type": "object", "properties": {k: props[k] for k in sw.TOP}, "required": ["name", "grid"],
            "additionalProperties": False}
