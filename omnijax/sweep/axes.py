"""The axes of a sweep file (``grid``: crossed, ``zip``: zipped), declared once: each axis a list
of values (a single value is a one-point axis) that the core checks and puts in canonical form
(``omnijax.cell``), with its JSON Schema read from the core's registries.
"""
from __future__ import annotations

from typing import Annotated, Any

from pydantic import ConfigDict, Field
from pydantic_core import core_schema

from .. import cell as core
from ..cell import HERE, Checked, Section, kind, number, refuse

NUMBER = {"type": "number"}
MAGNITUDE = {"description": "a number, {uniform: [lo, hi]} or {normal: [mean, std]}",
             "anyOf": [NUMBER, *({"type": "object", "properties": {name: {"type": "array", "items": NUMBER,
                                                                          "minItems": 2, "maxItems": 2}},
                                  "required": [name], "additionalProperties": False}
                                 for name in ("uniform", "normal"))]}


def _typed(types, what: str, check):
    """A value of ``types`` ("expected a {what}, got ..."), then checked by ``check``."""
    def checked(v):
        if not isinstance(v, types):
            refuse(f"expected a {what}, got {kind(v)} {v!r}")
        return check(v)
    return checked


def _perturbation_set(v):
    core.perturbation_set(v, HERE)
    return v


def _value_schema(default) -> dict:
    names = {bool: "boolean", str: "string"}
    return {"type": names[type(default)], "default": default} if type(default) in names else {}


def _maneuver_schema() -> dict:
    return {"anyOf": [{"enum": core.maneuvers()},
                      {"type": "object", "properties": {"kind": {"enum": core.maneuver_kinds()}},
                       "required": ["kind"], "additionalProperties": True}]}


def _params_schema() -> dict:
    vector = {"type": "array", "items": NUMBER, "minItems": 3, "maxItems": 3}
    return {"type": "object", "properties": {k: {"anyOf": [NUMBER, vector]} for k in core.param_names()},
            "additionalProperties": False, "description": "overrides of the physical parameters (SI units)"}


def _perturbation_set_schema() -> dict:
    specs = []
    for name, (doc, unit, options) in core.perturbation_kinds().items():
        props = {"kind": {"const": name, "description": doc}, "magnitude": MAGNITUDE}
        for opt, (default, choices) in options.items():
            numeric = isinstance(default, (int, float)) and not isinstance(default, bool)
            props[opt] = {"enum": list(choices)} if choices else NUMBER if numeric else _value_schema(default)
        specs.append({"type": "object", "properties": props, "required": ["kind"], "additionalProperties": False,
                      "description": f"{name} ({unit})"})
    return {"type": "array", "items": {"anyOf": [{"enum": list(core.perturbation_kinds())}, *specs]}}


class _Axis:
    """A list of values, at least one; ``single``: a value alone is a one-point list."""

    def __init__(self, single: bool = True):
        self.single = single

    def _validate(self, values):
        if not isinstance(values, list):
            if not self.single:
                refuse(f"expected a list of perturbation sets (each a list of perturbation specs, [] for nominal), "
                       f"got {kind(values)} {values!r}")
            values = [values]
        if not values:
            refuse("empty list; an axis needs at least one value")
        return values

    def __get_pydantic_core_schema__(self, source, handler):
        return core_schema.no_info_before_validator_function(self._validate, handler(source))

    def __get_pydantic_json_schema__(self, schema, handler):
        many = handler(schema)
        return {"anyOf": [many["items"], many]} if self.single else many


def _axis(value, single: bool = True):
    return Annotated[list[value], Field(min_length=1), _Axis(single)]


Config = Annotated[str, Checked(_typed(str, "configuration name", core.configuration),
                                 lambda: {"enum": core.configurations()})]
Controller = Annotated[str, Checked(_typed(str, "controller name", core.controller),
                                    lambda: {"enum": core.controllers()})]
Maneuver = Annotated[Any, Checked(_typed((str, dict), "maneuver name or a mapping with 'kind'", core.maneuver),
                                  _maneuver_schema)]
Params = Annotated[dict, Checked(_typed(dict, "mapping", core.params), _params_schema)]
Gains = Annotated[dict, Checked(_typed(dict, "mapping", lambda v: v), lambda: {
    "type": "object", "additionalProperties": {"anyOf": [NUMBER, {"type": "array"}]}})]
PerturbationSet = Annotated[list, Checked(
    _typed(list, "perturbation set: a list of perturbation specs ([] for nominal)", _perturbation_set),
    _perturbation_set_schema)]


class Axes(Section):
    """The axes of a cell, in the fixed order of expansion (not the file's: cell ids follow from
    the content alone); an axis left out takes the default of ``omnijax.defaults.AXES``."""

    config: _axis(Config) = None
    controller: _axis(Controller) = None
    maneuver: _axis(Maneuver) = None
    params: _axis(Params) = None
    perturbations: _axis(PerturbationSet, single=False) = Field(
        None, description="perturbation sets: each a list of kinds or specs; [] = nominal")
    gains: _axis(Gains) = None
    kappa: _axis(number(ge=0)) = Field(None, description="scale of the robust gain (simulate, sensitivity)")

    def values(self) -> dict:
        """{axis: its values} of the axes given, in the order of expansion."""
        return {axis: list(getattr(self, axis)) for axis in AXES if getattr(self, axis) is not None}


class Grid(Axes):
    """Crossed axes: every combination is a cell."""

    model_config = ConfigDict(json_schema_extra={"required": ["config"]})


class Zip(Axes):
    """Zipped axes: lists of equal length, element i with element i."""


AXES = tuple(Axes.model_fields)
