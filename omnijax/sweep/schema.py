"""The sweep file: read it (``yaml.safe_load`` only), check every key, fill defaults.

``load(path)`` returns the normalized sweep, a plain JSON-able dict whose every section is
present with its defaults filled; ``check(raw, source)`` does the same for a dict already in
memory. Nothing here runs a simulation; the deep checks of each expanded cell are in
``expand.check_cells``. Every error is a ``SweepError`` whose message names the file, the
path of the field (``grid.perturbations[2].kind``) and what was expected. The schema is
documented in ``sweeps/README.md``.
"""
from __future__ import annotations

import difflib
import math
import re

import yaml

from .. import cell as core

AXES = ("config", "controller", "maneuver", "params", "perturbations", "gains", "kappa")
AXIS_DEFAULTS = core.AXES
MODES = core.MODES
TABLES = ("metrics", "npcf", "uif", "sensitivity")
NAME_RE = re.compile(r"^[A-Za-z0-9_-]+$")
# PyYAML (YAML 1.1) reads 1e-3 as a string; such strings are taken as numbers.
_SCI_RE = re.compile(r"^[-+]?(\d+\.?\d*|\.\d+)[eE][-+]?\d+$")


class SweepError(ValueError):
    """A sweep file that cannot run; the message says where and why."""


class SweepWarning(UserWarning):
    """A sweep file that runs, but one of whose cells is physically unsound; the message says
    which cells, why, and the fix."""


def _fail(source, path, msg):
    raise SweepError(f"{source}: {path}: {msg}" if path else f"{source}: {msg}")


def _kind(v) -> str:
    return {dict: "a mapping", list: "a list", str: "a string", bool: "a boolean", type(None): "null"}.get(
        type(v), type(v).__name__)


def _number(source, path, v, *, lo=None, strict=False, integer=False, null=False):
    """A finite number (int if ``integer``), >= lo (> lo if ``strict``); None if ``null``."""
    if v is None and null:
        return None
    want = "an integer" if integer else "a number"
    ok = isinstance(v, int) if integer else isinstance(v, (int, float))
    if isinstance(v, bool) or not ok or not math.isfinite(v):
        _fail(source, path, f"expected {want}{' or null' if null else ''}, got {_kind(v)} {v!r}")
    if lo is not None and (v <= lo if strict else v < lo):
        _fail(source, path, f"expected {want} {'>' if strict else '>='} {lo}, got {v!r}")
    return v if integer else float(v)


def _mapping(source, path, v, allowed=None):
    if not isinstance(v, dict):
        _fail(source, path, f"expected a mapping, got {_kind(v)} {v!r}")
    if allowed is not None:
        for key in v:
            if key not in allowed:
                near = difflib.get_close_matches(str(key), list(allowed), n=1)
                hint = f" (did you mean {near[0]!r}?)" if near else ""
                shown = key if isinstance(key, str) and key.isprintable() and key.strip() else repr(key)
                _fail(source, f"{path}.{shown}" if path else shown,
                      f"unknown key{hint}; expected one of {list(allowed)}")
    return v


def _choice(source, path, v, choices):
    if v not in choices:
        _fail(source, path, f"expected one of {list(choices)}, got {v!r}")
    return v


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


def _section(source, raw, key, defaults, check_value):
    """A flat mapping of numbers, defaults filled; ``check_value(path, key, value)`` checks one."""
    given = _mapping(source, key, raw.get(key) or {}, list(defaults))
    return {k: check_value(f"{key}.{k}", k, given[k]) if k in given else v for k, v in defaults.items()}


def _check_sim(source, raw, sim_defaults):
    def value(path, key, v):
        if key == "dtype":
            return _choice(source, path, v, core.dtypes())
        if key == "initial":
            return _choice(source, path, v, core.initial_states())
        if key == "allocation":
            return _choice(source, path, v, core.allocations())
        if key == "attitude":
            return _choice(source, path, v, core.attitudes())
        return _number(source, path, v, lo=0, strict=key != "eval_start")

    sim = _section(source, raw, "sim", sim_defaults, value)
    if sim["control_dt"] is None:  # default: one control update per plant step
        sim["control_dt"] = sim["dt"]
    return sim


def _check_axis_values(source, path, axis, values):
    """One grid or zip axis: a list of values, each checked alone."""
    if axis not in ("perturbations",) and not isinstance(values, list):
        values = [values]  # a single value is a one-point axis
    if not isinstance(values, list):
        _fail(source, path, f"expected a list of perturbation sets (each a list of perturbation specs, [] for "
                            f"nominal), got {_kind(values)} {values!r}")
    if not values:
        _fail(source, path, "empty list; an axis needs at least one value")
    out = []
    for i, v in enumerate(values):
        w = f"{path}[{i}]"
        try:
            out.append(_axis_value(source, w, axis, v))
        except SweepError:
            raise
        except (ValueError, TypeError) as err:
            msg = str(err)
            _fail(source, "" if msg.startswith(w) else w, msg)
    return out


def _axis_value(source, w, axis, v):
    """One value of an axis, checked by the core's own lookups, in canonical form."""
    if axis in ("config", "controller") and not isinstance(v, str):
        _fail(source, w, f"expected a {'configuration' if axis == 'config' else 'controller'} name, "
                         f"got {_kind(v)} {v!r}")
    if axis == "config":
        return core.configuration(v)
    if axis == "controller":
        return core.controller(v)
    if axis == "maneuver":
        if not isinstance(v, (str, dict)):
            _fail(source, w, f"expected a maneuver name or a mapping with 'kind', got {_kind(v)} {v!r}")
        return core.maneuver(v)
    if axis in ("params", "gains"):
        _mapping(source, w, v)
        return core.params(v) if axis == "params" else v
    if axis == "perturbations":
        if not isinstance(v, list):
            _fail(source, w, f"expected a perturbation set: a list of perturbation specs ([] for nominal), "
                             f"got {_kind(v)} {v!r}")
        core.perturbation_set(v, w)
        return v
    return _number(source, w, v, lo=0)  # kappa


def _check_axes(source, raw, key):
    given = _mapping(source, key, raw.get(key) or {}, list(AXES))
    # Fixed axis order (not the file's): cell ids must follow from the content alone.
    return {axis: _check_axis_values(source, f"{key}.{axis}", axis, given[axis]) for axis in AXES if axis in given}


def _check_pass(source, raw):
    """The pass criterion of bisect and sensitivity modes, with its defaults filled."""
    crit = _mapping(source, "pass", raw.get("pass") or {})
    try:
        return core.pass_criterion(crit)
    except (ValueError, TypeError) as err:
        _fail(source, "" if str(err).startswith("pass") else "pass", str(err))


BISECT = dict(kappa_o=(0, True, False), kappa_hi=(0, True, False), iterations=(1, False, True),
              scan_points=(2, False, True), criterion_draws=(0, False, True))  # key: (lower bound, strict, integer)


def _check_bisect(source, raw):
    """bisect: the designed gain kappa_o, the bracket's top, the search's resolution, the vector
    reading, the criterion-sensitivity subset, the held-out batch and beta; defaults filled."""
    given = raw.get("bisect") or {}
    if isinstance(given, dict) and "kappa_lo" in given:
        _fail(source, "bisect.kappa_lo", "replaced by bisect.kappa_o, the designed gain scale (default 1): the "
                                         "search starts there, so UIF = kappa*_n / kappa_o >= 1")
    b = _mapping(source, "bisect", given, list(core.BISECT))
    out = {}
    for k, v in b.items():
        path = f"bisect.{k}"
        if k == "reading":
            out[k] = _choice(source, path, v, core.readings())
        elif k == "holdout":
            if not isinstance(v, bool):
                _fail(source, path, f"expected true or false, got {_kind(v)} {v!r}")
            out[k] = v
        elif k == "beta":
            out[k] = _number(source, path, v, lo=0, strict=True)
            if not out[k] < 1:
                _fail(source, path, f"expected a number in (0, 1), got {v!r}")
        else:
            out[k] = _number(source, path, v, lo=BISECT[k][0], strict=BISECT[k][1], integer=BISECT[k][2])
    out = {**core.BISECT, **out}
    if not out["kappa_o"] < out["kappa_hi"]:
        _fail(source, "bisect.kappa_hi", f"expected a number > bisect.kappa_o = {out['kappa_o']}, "
                                         f"got {out['kappa_hi']!r}")
    return out


def _check_sensitivity(source, raw):
    """sensitivity: Saltelli base samples N (a power of 2), the draw whose key fixes signs and
    structure, bootstrap resamples and confidence level; defaults filled."""
    given = _mapping(source, "sensitivity", raw.get("sensitivity") or {}, list(core.SENSITIVITY))
    out = dict(core.SENSITIVITY)
    for k, v in given.items():
        path = f"sensitivity.{k}"
        if k == "confidence":
            out[k] = _number(source, path, v, lo=0, strict=True)
            if not out[k] < 1:
                _fail(source, path, f"expected a number in (0, 1), got {v!r}")
            continue
        out[k] = _number(source, path, v, lo={"samples": 2, "draw": 0, "bootstrap": 1}[k], integer=True)
        if k == "samples" and out[k] & (out[k] - 1):
            _fail(source, path, f"expected a power of 2 (Saltelli's Sobol' sequence), got {v!r}")
    return out


def _check_modes(source, raw, sweep):
    """What each mode requires of the grid, once the axes are checked."""
    mode = sweep["mode"]
    sections = [(sec, sweep[sec]) for sec in ("grid", "zip")]
    if mode == "bisect":
        for sec, axes in sections:
            if "kappa" in axes:
                _fail(source, f"{sec}.kappa", "not used with mode: bisect (the search finds kappa); set "
                                              "bisect.kappa_o (the designed gain) and bisect.kappa_hi instead")
            for i, c in enumerate(axes.get("controller", [])):
                try:
                    core.require_robust_gain(c)
                except ValueError as err:
                    _fail(source, f"{sec}.controller[{i}]", f"mode bisect: {err}")
        if sweep["chunk"] < sweep["draws"]:
            _fail(source, "chunk", f"mode bisect needs every draw of a cell in one part (the certificate and the "
                                   f"held-out check are statements about all of them): expected chunk >= draws = "
                                   f"{sweep['draws']}, got {sweep['chunk']}")
    for sec, axes in sections:  # a kappa axis scales the robust gain: a controller without one would ignore it
        kappas, ctrls = axes.get("kappa", []), axes.get("controller", [])
        pairs = zip(ctrls, kappas) if sec == "zip" else ((c, k) for c in ctrls for k in kappas)
        for c, k in pairs:
            if k != 1 and not core.has_robust_gain(c):
                _fail(source, f"{sec}.kappa", f"controller {c!r} has no robust gain, so kappa = {k!r} would be "
                                              "ignored; drop the kappa axis for it or fly controller 'smc'")
    if mode != "sensitivity":
        return
    sets = [(f"{sec}.perturbations[{i}]", v) for sec, axes in sections
            for i, v in enumerate(axes.get("perturbations", []))] or [("grid.perturbations", [])]
    n_factors = set()
    for path, specs in sets:
        if not specs:
            _fail(source, path, "mode sensitivity needs a perturbation set with at least one kind (the factors); "
                                "the nominal set [] has none")
        for j, spec in enumerate(core.perturbation_set(specs, path)):
            mag = spec["magnitude"]
            ranged = isinstance(mag, dict) and (("uniform" in mag and mag["uniform"][0] < mag["uniform"][1])
                                                or ("normal" in mag and mag["normal"][1] > 0))
            if not ranged:
                _fail(source, f"{path}[{j}].magnitude", f"mode sensitivity varies every factor over its range: "
                                                        f"expected {{uniform: [lo, hi]}} with lo < hi or "
                                                        f"{{normal: [mean, std]}} with std > 0, got {mag!r}")
        n_factors.add(len(specs))
    if len(n_factors) > 1:
        _fail(source, "grid.perturbations", f"mode sensitivity: every perturbation set needs the same number of "
                                            f"kinds (one Saltelli design per sweep), got {sorted(n_factors)}")
    rows = core.sensitivity_rows(n_factors.pop(), sweep["sensitivity"]["samples"])
    if "draws" in raw and raw["draws"] != rows:
        _fail(source, "draws", f"set by sensitivity.samples in mode sensitivity: N (D + 2) = {rows} rows per "
                               f"cell; remove it (got {raw['draws']!r})")
    sweep["draws"] = rows


TOP = ("name", "description", "plugins", "seed", "draws", "chunk", "mode", "sim", "limits", "criteria", "pass",
       "bisect", "sensitivity", "grid", "zip", "output", "report")


def check(raw: dict, source: str = "<sweep>") -> dict:
    """The normalized sweep of a raw mapping (see the module docstring)."""
    _mapping(source, "", raw, list(TOP))
    if "name" not in raw:
        _fail(source, "name", "missing; every sweep needs a name ([A-Za-z0-9_-]+)")
    name = raw["name"]
    if not isinstance(name, str) or not NAME_RE.match(name):
        _fail(source, "name", f"expected a name of letters, digits, '_' or '-', got {name!r}")
    desc = raw.get("description", "")
    if not isinstance(desc, str):
        _fail(source, "description", f"expected a string, got {_kind(desc)}")
    try:  # first: the names below may come from a plug-in
        plugins = core.plugins(raw.get("plugins", []))
    except ValueError as err:
        _fail(source, "", str(err))
    mode = _choice(source, "mode", raw.get("mode", core.MODE), MODES)
    out = dict(name=name, description=desc, mode=mode,
               seed=_number(source, "seed", raw.get("seed", core.SEED), lo=0, integer=True),
               draws=_number(source, "draws", raw.get("draws", core.DRAWS), lo=0, strict=True, integer=True),
               chunk=_number(source, "chunk", raw.get("chunk", core.CHUNK), lo=0, strict=True, integer=True))
    out["sim"] = _check_sim(source, raw, core.SIM)
    out["limits"] = _section(source, raw, "limits", core.LIMITS,
                             lambda p, k, v: _number(source, p, v, lo=0, strict=True, null=True))
    out["criteria"] = _section(source, raw, "criteria", core.CRITERIA,
                               lambda p, k, v: _number(source, p, v, lo=0, strict=True))
    for key, modes, check_section in (("pass", ("bisect", "sensitivity"), _check_pass),
                                      ("bisect", ("bisect",), _check_bisect),
                                      ("sensitivity", ("sensitivity",), _check_sensitivity)):
        if mode in modes:
            out[key] = check_section(source, raw)
        elif key in raw:
            _fail(source, key, f"only used with mode: {' or '.join(modes)} (this sweep has mode: {mode})")
    if "grid" not in raw:
        _fail(source, "grid", "missing; a sweep needs a grid with at least 'config'")
    out["grid"] = _check_axes(source, raw, "grid")
    out["zip"] = _check_axes(source, raw, "zip")
    _check_zip(source, out)
    _check_modes(source, raw, out)
    output = raw.get("output", f"results/{name}")
    if not isinstance(output, str) or not output.strip():
        _fail(source, "output", f"expected a folder path, got {_kind(output)} {output!r}")
    out["output"] = output
    rep = _mapping(source, "report", raw.get("report") or {}, ["table"])
    default_table = {"bisect": "uif", "sensitivity": "sensitivity"}.get(mode, "metrics")
    out["report"] = {"table": _choice(source, "report.table", rep.get("table", default_table), TABLES)}
    if plugins:  # absent when none: the hashes of sweeps without plug-ins stay as they were
        out["plugins"] = plugins
    return out


def _check_zip(source, sweep):
    grid, zipped = sweep["grid"], sweep["zip"]
    for axis in zipped:
        if axis in grid:
            _fail(source, f"zip.{axis}", "also in grid; an axis is either crossed (grid) or zipped (zip)")
    lengths = {axis: len(v) for axis, v in zipped.items()}
    if len(set(lengths.values())) > 1:
        _fail(source, "zip", f"zipped lists must have equal lengths, got {lengths}")
    if "config" not in grid and "config" not in zipped:
        _fail(source, "grid.config", "missing; list at least one configuration (e.g. [hedral])")
