"""The building blocks of the sweep file's models (``omnijax.settings``, ``omnijax.sweep.model``):
``Section``, a mapping of known keys, and the kinds of value its fields hold: bounded numbers
(``number``), choices (``Choice``), flags, and values the core checks (``Checked``).

Each one checks its value itself and refuses it with the words the user reads ("expected an
integer >= 0, got -1", "unknown key (did you mean 'dt'?); expected one of [...]"), raised as a
pydantic error whose context carries them; ``omnijax.sweep.schema`` adds the file and the
field's path. Each also gives its JSON Schema (``omnijax schema``). Plain pydantic: importing this
module does not start jax.
"""
from __future__ import annotations

import difflib
import math
from collections.abc import Callable
from typing import Annotated, Any, ClassVar

from pydantic import BaseModel, BeforeValidator, ConfigDict, Field, model_validator
from pydantic_core import PydanticCustomError, core_schema

HERE = "\x1f"  # stands for the field's path in a core message ("\x1f[1].kind: ..."); schema.py fills it in


def kind(v) -> str:
    """'a mapping', 'a list', 'a string', 'a boolean', 'null' or the type's name."""
    return {dict: "a mapping", list: "a list", str: "a string", bool: "a boolean", type(None): "null"}.get(
        type(v), type(v).__name__)


def refuse(msg: str, *, key=None, path: str | None = None):
    """Refuse a value: ``msg`` says what was expected; ``key``: a key inside the value (an unknown
    one) that the path goes on to; ``path``: the whole path, for a rule of the whole sweep."""
    ctx = {"msg": msg, **({"key": key} if key is not None else {}), **({"path": path} if path is not None else {})}
    raise PydanticCustomError("omnijax", "{msg}", ctx)


def _shown(key) -> str:
    return key if isinstance(key, str) and key.isprintable() and key.strip() else repr(key)


class Section(BaseModel):
    """A mapping of known keys (null: every default): an unknown key is refused with a close
    match and the keys expected; ``REPLACED`` names keys of former versions and what replaced
    them."""

    model_config = ConfigDict(extra="forbid", frozen=True, populate_by_name=True)
    REPLACED: ClassVar[dict[str, str]] = {}

    @classmethod
    def keys(cls) -> list[str]:
        """The keys of the section, in the file's spelling."""
        return [f.alias or name for name, f in cls.model_fields.items()]

    @model_validator(mode="before")
    @classmethod
    def _known_keys(cls, v):
        if v is None:
            return {}
        if isinstance(v, BaseModel):
            return v
        if not isinstance(v, dict):
            refuse(f"expected a mapping, got {kind(v)} {v!r}")
        allowed = cls.keys()
        for key in v:
            if key in cls.REPLACED:
                refuse(cls.REPLACED[key], key=key)
            if key not in allowed:
                near = difflib.get_close_matches(str(key), allowed, n=1)
                hint = f" (did you mean {near[0]!r}?)" if near else ""
                refuse(f"unknown key{hint}; expected one of {allowed}", key=_shown(key))
        return v


class Checked:
    """A value checked (and put in canonical form) by ``check(v)``, which raises ValueError or
    TypeError with the core's own message; ``json_schema()`` describes it (both are called when
    used, so the names that plug-ins register count)."""

    def __init__(self, check: Callable[[Any], Any], json_schema: Callable[[], dict]):
        self.check, self.json_schema = check, json_schema

    def _validate(self, v):
        try:
            return self.check(v)
        except (ValueError, TypeError) as err:
            if isinstance(err, PydanticCustomError):
                raise
            refuse(str(err))

    def __get_pydantic_core_schema__(self, source, handler):
        return core_schema.no_info_before_validator_function(self._validate, handler(source))

    def __get_pydantic_json_schema__(self, schema, handler):
        return self.json_schema()


class Choice(Checked):
    """One of ``values`` (a tuple, or a function that returns them)."""

    def __init__(self, values):
        self.values = values if callable(values) else (lambda: tuple(values))
        super().__init__(self._choose, lambda: {"enum": list(self.values())})

    def _choose(self, v):
        choices = self.values()
        if v not in choices:
            refuse(f"expected one of {list(choices)}, got {v!r}")
        return v


def number(*, gt=None, ge=None, lt=None, integer=False, null=False):
    """A finite number (an int if ``integer``; a float otherwise, ints converted) > gt, >= ge,
    in (gt, lt) if ``lt``; also None if ``null``."""
    assert lt is None or gt is not None, "an upper bound comes with a lower one: in (gt, lt)"
    want = "an integer" if integer else "a number"

    def check(v):
        if v is None and null:
            return None
        ok = isinstance(v, int) if integer else isinstance(v, (int, float))
        if isinstance(v, bool) or not ok or not (isinstance(v, int) or math.isfinite(v)):
            refuse(f"expected {want}{' or null' if null else ''}, got {kind(v)} {v!r}")
        if lt is not None and not gt < v < lt:
            refuse(f"expected {want} in ({gt}, {lt}), got {v!r}")
        if gt is not None and not v > gt:
            refuse(f"expected {want} > {gt}, got {v!r}")
        if ge is not None and not v >= ge:
            refuse(f"expected {want} >= {ge}, got {v!r}")
        if integer:
            return v
        try:
            return float(v)
        except OverflowError:
            refuse(f"expected a finite number, got an int of {len(str(v))} digits")

    if integer:  # an integer > n is one >= n + 1: the JSON Schema says so
        bounds = Field(ge=ge if gt is None else gt + 1)
    else:
        bounds = Field(gt=gt, ge=ge, lt=lt)
    base = Annotated[int if integer else float, bounds]
    return Annotated[base | None if null else base, BeforeValidator(check)]


def _flag(v):
    if not isinstance(v, bool):
        refuse(f"expected true or false, got {kind(v)} {v!r}")
    return v


Positive = number(gt=0)
NonNegative = number(ge=0)
PositiveOrNone = number(gt=0, null=True)
Flag = Annotated[bool, BeforeValidator(_flag)]
