"""The sweep file: read it (``yaml.safe_load`` only), check every key, fill defaults.

``load(path)`` returns the normalized sweep, a plain JSON-able dict whose every section is
present with its defaults filled; ``check(raw, source)`` does the same for a dict already in
memory. The file's keys, defaults and checks are declared once, in the models of ``model.Sweep``;
here their first error becomes a ``SweepError`` whose message names the file, the path of the
field (``grid.perturbations[2].kind``) and what was expected. Nothing here runs a simulation; the
deep checks of each expanded cell are in ``expand.check_cells``. The schema is documented in
``sweeps/README.md``.
"""
from __future__ import annotations

import re

import yaml
from pydantic import ValidationError

from .. import cell as core
from ..cell import HERE, kind as _kind
from .model import Sweep

AXIS_DEFAULTS = core.AXES
# PyYAML (YAML 1.1) reads 1e-3 as a string; such strings are taken as numbers.
_SCI_RE = re.compile(r"^[-+]?(\d+\.?\d*|\.\d+)[eE][-+]?\d+$")


class SweepError(ValueError):
    """A sweep file that cannot run; the message says where and why."""


class SweepWarning(UserWarning):
    """A sweep file that runs, but one of whose cells is physically unsound; the message says
    which cells, why, and the fix."""


def _fail(source, path, msg):
    raise SweepError(f"{source}: {path}: {msg}" if path else f"{source}: {msg}")


def _path(loc) -> str:
    """'grid.perturbations[2]' of the location ('grid', 'perturbations', 2)."""
    return "".join(f"[{k}]" if isinstance(k, int) else f".{k}" for k in loc).lstrip(".")


def message(err: ValidationError, source: str) -> str:
    """The one line of a refused sweep: the file, the field's path, what was expected (the first
    of pydantic's errors, in the order of the model's fields)."""
    e = err.errors(include_url=False)[0]
    ctx = e.get("ctx") or {}
    path = ctx.get("path") or _path((*e["loc"], *([ctx["key"]] if "key" in ctx else [])))
    msg = ctx["msg"].replace(HERE, path) if "msg" in ctx else f"{e['msg']}, got {_kind(e['input'])} {e['input']!r}"
    if not path or re.match(re.escape(path) + r"[:.\[]", msg):  # the core's message names the path itself
        return f"{source}: {msg}"
    return f"{source}: {path}: {msg}"


def _sci(v):
    """Numbers that YAML 1.1 left as strings ('1e-3') become floats, recursively."""
    if isinstance(v, str) and _SCI_RE.match(v.strip()):
        return float(v)
    if isinstance(v, dict):
        return {k: _sci(x) for k, x in v.items()}
    if isinstance(v, list):
        return [_sci(x) for x in v]
    return v


def read(path) -> dict:
    """The raw mapping of a sweep file, parsed with ``yaml.safe_load``."""
    source = str(path)
    try:
        with open(path, encoding="utf-8") as fh:
            text = fh.read()
    except UnicodeDecodeError:
        _fail(source, "", "cannot read: not a UTF-8 text file (expected a YAML sweep file)")
    except OSError as err:
        _fail(source, "", f"cannot read: {err.strerror or err}")
    try:
        raw = yaml.safe_load(text)
    except yaml.constructor.ConstructorError as err:
        mark = err.problem_mark
        where = f"line {mark.line + 1}" if mark else ""
        tag = re.search(r"tag '([^']*)'", str(err.problem))
        _fail(source, where, f"YAML tag {tag.group(1) if tag else ''!r} is not allowed; sweep files hold plain "
                             "YAML only (mappings, lists, strings, numbers; no object tags)")
    except yaml.reader.ReaderError as err:  # a character YAML does not allow (its message spans lines)
        char = f"#x{err.character:04x}" if isinstance(err.character, int) else repr(err.character)
        _fail(source, f"character {err.position + 1}", f"not valid YAML: {err.reason} ({char})")
    except yaml.YAMLError as err:
        mark = getattr(err, "problem_mark", None)
        where = f"line {mark.line + 1}, column {mark.column + 1}" if mark else ""
        _fail(source, where, f"not valid YAML: {getattr(err, 'problem', None) or err}")
    if raw is None:
        _fail(source, "", "empty file; expected a mapping with at least 'name' and 'grid'")
    if not isinstance(raw, dict):
        _fail(source, "", f"expected a mapping of sweep settings at the top level, got {_kind(raw)}")
    return _sci(raw)


def load(path) -> dict:
    """Read and check a sweep file; returns the normalized sweep."""
    return check(read(path), str(path))


def check(raw: dict, source: str = "<sweep>") -> dict:
    """The normalized sweep of a raw mapping (see the module docstring)."""
    try:
        return Sweep.model_validate(raw).normalized()
    except ValidationError as err:
        raise SweepError(message(err, source)) from None
