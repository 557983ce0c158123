"""From a normalized sweep to cells: the grid's cartesian product, crossed with the zipped lists.

Each cell is a JSON-able dict, the dict form of ``omnijax.cell.Cell``, with a
stable ``cell_id`` (``c0000``, its index in expansion order) and ``labels``: the cell's
coordinates as table columns (cell_id, config, controller, maneuver, perturbation, one
column per overridden parameter, gains). Expansion order: grid axes in the order of
``axes.AXES`` (the last varies fastest), then the zipped lists, fastest of all.

A perturbation label names its kinds and, in parentheses, every magnitude or option that is
not the kind's default: ``mass+bldc_error(U(0.02,0.05),sign=positive)``, so two cells that
differ in a magnitude never share a label.
"""
from __future__ import annotations

import itertools
import json
import warnings

from .. import cell as core
from .axes import AXES
from .modes import MODES
from .schema import AXIS_DEFAULTS, SweepError, SweepWarning


def coordinates(sweep: dict) -> list[dict]:
    """Per cell, {axis: (value, path)}; path is e.g. 'grid.config[1]' or None for a default."""
    grid = [[(axis, v, f"grid.{axis}[{i}]") for i, v in enumerate(sweep["grid"][axis])]
            for axis in AXES if axis in sweep["grid"]]
    zipped = sweep["zip"]
    n_zip = len(next(iter(zipped.values()))) if zipped else 1
    zip_points = [[(axis, zipped[axis][i], f"zip.{axis}[{i}]") for axis in AXES if axis in zipped]
                  for i in range(n_zip)]
    out = []
    for gpoint, zpoint in itertools.product(itertools.product(*grid), zip_points):
        coord = {axis: (v, path) for axis, v, path in (*gpoint, *zpoint)}
        for axis in AXES:
            if axis not in coord and axis in AXIS_DEFAULTS:
                coord[axis] = (AXIS_DEFAULTS[axis], None)
        out.append(coord)
    return out


def maneuver_label(m) -> str:
    """'m3' for a named maneuver, 'helix(radius=1.0,period=10)' for a mapping."""
    if isinstance(m, str):
        return m
    args = ",".join(f"{k}={json.dumps(v)}" for k, v in m.items() if k != "kind")
    return f"{m.get('kind')}({args})"


def gains_label(g: dict) -> str:
    return ",".join(f"{k}={json.dumps(v)}" for k, v in g.items()) or "default"


def _number(v) -> str:
    return str(v) if isinstance(v, int) and not isinstance(v, bool) else repr(float(v))


def magnitude_label(mag) -> str:
    """'0.05', 'U(0.02,0.05)' (uniform) or 'N(0.0,0.01)' (normal)."""
    if isinstance(mag, dict):
        (name, args), = mag.items()
        short = {"uniform": "U", "normal": "N"}.get(name, name)
        return f"{short}({','.join(_number(a) for a in args)})"
    return _number(mag)


def perturbation_label(specs, e_nominal: float | None = None) -> str:
    """'none', 'mass+inertia', or with the non-default settings of a kind in parentheses:
    'mass(U(-0.1,0.1))+bldc_error(sign=positive)' (see the module docstring); ``e_nominal`` (m):
    the cell's eccentricity (None: the paper's)."""
    parts = []
    for full in core.perturbation_set(specs, "perturbations", e_nominal):
        default = core.perturbation_set([full["kind"]], "perturbations", e_nominal)[0]
        diff = [magnitude_label(full["magnitude"])] if full["magnitude"] != default["magnitude"] else []
        diff += [f"{k}={v if isinstance(v, str) else _number(v)}" for k, v in full.items()
                 if k not in ("kind", "magnitude") and v != default[k]]
        parts.append(full["kind"] + (f"({','.join(diff)})" if diff else ""))
    return "+".join(parts) or "none"


def label_columns(sweep: dict) -> list[str]:
    """The columns that identify a cell in the rows (labels, plus kappa when it is swept):
    group by these (``df.groupby(labels, observed=True)``) to get one group per cell."""
    cells_ = cells(sweep)
    cols = list(cells_[0]["labels"]) if cells_ else []
    if "kappa" in sweep["grid"] or "kappa" in sweep["zip"]:
        cols.append("kappa")  # a result column already; a label would duplicate it
    return cols


def categories(cells_: list[dict]) -> dict[str, list[str]]:
    """{label column: its values in cell order} for the string labels (stored as categoricals)."""
    out: dict[str, list] = {}
    for c in cells_:
        for k, v in c["labels"].items():
            if isinstance(v, str):
                out.setdefault(k, [])
                if v not in out[k]:
                    out[k].append(v)
    return out


def cells(sweep: dict) -> list[dict]:
    """The cell dicts of a normalized sweep (``omnijax.cell.Cell.from_dict`` reads them), in
    expansion order."""
    paper = core.param_values()
    coords = coordinates(sweep)
    width = max(4, len(str(len(coords) - 1)))
    param_keys = list(dict.fromkeys(k for c in coords for k in c["params"][0]))
    scalar = {k: all(isinstance(c["params"][0].get(k, paper[k]), (int, float)) for c in coords) for k in param_keys}
    with_gains = any(c["gains"][0] for c in coords)
    out = []
    for i, c in enumerate(coords):
        v = {axis: val for axis, (val, _) in c.items()}
        cell_id = f"c{i:0{width}d}"
        labels = dict(cell_id=cell_id, config=v["config"], controller=v["controller"],
                      maneuver=maneuver_label(v["maneuver"]),
                      perturbation=perturbation_label(v["perturbations"], v["params"].get("e", paper["e"])))
        for k in param_keys:
            val = v["params"].get(k, paper[k])
            labels[k] = float(val) if scalar[k] else json.dumps(val)
        if with_gains:
            labels["gains"] = gains_label(v["gains"])
        cell = dict(cell_id=cell_id, config=v["config"], controller=v["controller"], maneuver=v["maneuver"],
                    params=v["params"], gains=v["gains"], perturbations=v["perturbations"],
                    limits=sweep["limits"], sim=sweep["sim"], criteria=sweep["criteria"], mode=sweep["mode"],
                    seed=sweep["seed"], labels=labels)
        if sweep.get("plugins"):
            cell["plugins"] = sweep["plugins"]
        mode = MODES[sweep["mode"]]
        if mode.kappa:
            cell["kappa"] = v["kappa"]
        cell.update({key: sweep[key] for key in mode.sections})
        out.append(cell)
    return out


def check_cells(sweep: dict, source: str, cells_: list[dict] | None = None) -> dict:
    """Build every cell (``omnijax.cell.check``: no compilation); returns {cell_id: its static
    part}. Raises SweepError naming the file, the cell and its grid coordinates; warns
    (``SweepWarning``, once per reason, naming the cells) about cells that are valid but physically
    unsound (``omnijax.cell.physics_warnings``)."""
    cells_ = cells(sweep) if cells_ is None else cells_
    coords = coordinates(sweep)
    seen, sims, unsound = {}, {}, {}
    for cell, coord in zip(cells_, coords):
        key = json.dumps({k: v for k, v in cell.items() if k not in ("labels", "cell_id")}, sort_keys=True)
        if key not in seen:
            try:
                seen[key] = (core.check(cell), core.physics_warnings(cell))
            except (ValueError, TypeError) as err:
                where = ", ".join(f"{path}={val!r}" for val, path in coord.values() if path)
                raise SweepError(f"{source}: cell {cell['cell_id']} ({where}): {err}") from None
        sims[cell["cell_id"]] = seen[key][0]
        for reason in seen[key][1]:
            unsound.setdefault(reason, []).append(cell["cell_id"])
    for reason, ids in unsound.items():
        warnings.warn(f"{source}: cell{'s' * (len(ids) > 1)} {', '.join(ids)}: {reason}", SweepWarning, stacklevel=2)
    return sims


def summary(sweep: dict, cells_: list[dict], sims: dict) -> str:
    """A few lines on what a sweep will run (``omnijax validate``)."""
    import pandas as pd

    n, d, ch = len(cells_), sweep["draws"], sweep["chunk"]
    parts = n * -(-d // ch)
    axes = lambda sec: " x ".join(f"{a} ({len(v)})" for a, v in sweep[sec].items()) or "-"  # noqa: E731
    groups = len(set(sims.values()))
    lines = [f"sweep {sweep['name']!r}, mode {sweep['mode']}: {n} cells x {d} draws = {n * d} draws "
             f"in {parts} parts of <= {min(ch, d)} draws (seed {sweep['seed']})",
             f"grid: {axes('grid')}", f"zip: {axes('zip')}",
             f"compiled groups: {groups} (distinct configuration, controller and sim)",
             f"output: {sweep['output']}"]
    swept_kappa = "kappa" in sweep["grid"] or "kappa" in sweep["zip"]
    table = pd.DataFrame([{**c["labels"], **({"kappa": c["kappa"]} if swept_kappa else {})} for c in cells_])
    shown = table if n <= 40 else pd.concat([table.head(20), table.tail(5)])
    lines.append(shown.to_string(index=False))
    if n > 40:
        lines.append(f"... ({n - 25} more cells not shown)")
    dup = table.drop(columns="cell_id").duplicated(keep=False)
    if dup.any():
        lines.append(f"note: cells {', '.join(table.cell_id[dup])} share the same labels; tables keep them apart "
                     "by cell_id")
    return "\n".join(lines)


__all__ = ["categories", "cells", "check_cells", "coordinates", "label_columns", "perturbation_label", "summary",
           "SweepError"]
