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

from .. import cell as core
from . import schema as sw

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
    kinds = core.perturbation_kinds()
    specs = []
    for name, (doc, unit, options) in kinds.items():
        props = {"kind": {"const": name, "description": doc}, "magnitude": _magnitude()}
        for opt, (default, choices) in options.items():
            numeric = isinstance(default, (int, float)) and not isinstance(default, bool)
            props[opt] = {"enum": list(choices)} if choices else (NUMBER if numeric else _value_schema(default))
        specs.append(_obj(props, f"{name} ({unit})") | {"required": ["kind"]})
    return {"anyOf": [{"enum": list(kinds)}, *specs]}


def _axes() -> dict:
    maneuver = {"anyOf": [{"enum": core.maneuvers()},
                          {"type": "object", "properties": {"kind": {"enum": core.maneuver_kinds()}},
                           "required": ["kind"], "additionalProperties": True}]}
    params = _obj({k: {"anyOf": [NUMBER, {"type": "array", "items": NUMBER, "minItems": 3, "maxItems": 3}]}
                   for k in core.param_names()}, "overrides of the physical parameters (SI units)")
    values = {"config": {"enum": core.configurations()}, "controller": {"enum": core.controllers()},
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
    sim = {k: _value_schema(v) for k, v in core.SIM.items()}
    sim["dtype"] = {"enum": list(core.dtypes()), "default": core.SIM["dtype"]}
    sim["initial"] = {"enum": list(core.initial_states()), "default": core.SIM["initial"]}
    sim["allocation"] = {"enum": list(core.allocations()), "default": core.SIM["allocation"],
                         "description": "min_norm: the paper's G_b^+ w; bounded: within the actuator ranges; "
                                        "bounded_rate: also within the rate limits over one control period"}
    sim["attitude"] = {"enum": list(core.attitudes()), "default": core.SIM["attitude"],
                       "description": "euler: the paper's Z-Y-X angles (singular at theta = +-90 deg); so3: unit "
                                      "quaternion state and SO(3) attitude errors (docs/SO3.md)"}
    sim["control_dt"] = {"type": "number", "exclusiveMinimum": 0, "description": "s, a whole multiple of dt"}
    crit = {k: {"type": "number", "exclusiveMinimum": 0, "default": v} for k, v in core.CRITERIA.items()}
    limits = {k: NUMBER_OR_NULL | {"default": v} for k, v in core.LIMITS.items()}
    pass_props = {k: NUMBER_OR_NULL for k in core.PASS}
    bisect_props = {k: _value_schema(v) for k, v in core.BISECT.items()}
    bisect_props["reading"] = {"enum": list(core.readings()), "default": core.BISECT["reading"]}
    axes = _axes()
    grid = _obj(axes, "crossed axes: every combination is a cell") | {"required": ["config"]}
    props = {
        "name": {"type": "string", "pattern": sw.NAME_RE.pattern, "description": "names the sweep and its folder"},
        "description": {"type": "string"},
        "plugins": {"type": "array", "items": {"type": "string", "pattern": core.PLUGIN_MODULE_RE.pattern},
                    "description": "modules to import first: they register airframes, controllers, perturbation "
                                   "kinds or metrics (installed plug-ins are imported without this)"},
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
