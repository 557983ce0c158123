"""The Python API: run a sweep from a notebook or a script, load and validate results.

    import omnijax                       # before jax: sets one XLA CPU device per usable core
    df = omnijax.run("sweeps/quick.yaml", draws=16, sim={"duration": 5.0})   # in memory
    df.groupby(omnijax.labels(df), observed=True).rms_pos.median()
    omnijax.run("sweeps/quick.yaml", out="results/q")   # writes the folder, returns its rows
    df = omnijax.load("results/q")

A sweep is a path to a YAML file, YAML text, or a dict (the file's mapping). Overrides are
keyword arguments (``draws=16``) or dotted keys (``omnijax.run(s, **{"sim.duration": 5})``,
``sim__duration=5``); a mapping value merges into the mapping it replaces (``sim={...}``
keeps the other sim keys). Everything is validated exactly as ``omnijax validate`` does: the
CLI is a thin shell over these functions.
"""
from __future__ import annotations

import copy
import os
from pathlib import Path

import yaml

from .sweep import expand, io
from .sweep.executors import check_local_devices, make_executor
from .sweep.run import collect, parse_shard, run as run_folder
from .sweep.schema import SweepError, _sci, check, read

API_NAMES = {"out": "out=", "resume": "resume=True", "force": "force=True"}


def parse_set(items) -> dict:
    """``["sim.duration=5", "grid.config=[tilt]"]`` -> {dotted key: value parsed as YAML}."""
    out = {}
    for item in items or []:
        key, eq, text = item.partition("=")
        if not eq or not key.strip():
            raise SweepError(f"--set {item!r}: expected KEY=VALUE, e.g. --set sim.duration=5 or --set "
                             "'grid.config=[hedral, tilt]'")
        try:
            out[key.strip()] = yaml.safe_load(text) if text.strip() else None
        except yaml.YAMLError as err:
            raise SweepError(f"--set {item!r}: the value is not valid YAML ({getattr(err, 'problem', err)})") from None
    return out


def apply_overrides(raw: dict, overrides: dict) -> dict:
    """A copy of ``raw`` with each dotted key set (mappings merged into mappings)."""
    raw = copy.deepcopy(raw)
    for key, value in (overrides or {}).items():
        path = str(key).replace("__", ".").split(".")
        if any(not p for p in path):
            raise SweepError(f"override {key!r}: expected a dotted key such as sim.duration")
        node = raw
        for i, name in enumerate(path[:-1]):
            if node.get(name) is None:
                node[name] = {}
            if not isinstance(node[name], dict):
                raise SweepError(f"override {key!r}: {'.'.join(path[:i + 1])} is not a mapping")
            node = node[name]
        value = _sci(copy.deepcopy(value))
        if isinstance(value, dict) and isinstance(node.get(path[-1]), dict):
            node[path[-1]] = _merge(node[path[-1]], value)
        else:
            node[path[-1]] = value
    return raw


def _merge(a: dict, b: dict) -> dict:
    out = dict(a)
    for k, v in b.items():
        out[k] = _merge(out[k], v) if isinstance(v, dict) and isinstance(out.get(k), dict) else v
    return out


def raw_sweep(sweep) -> tuple[dict, str]:
    """(raw mapping, source name) of a path, YAML text or dict."""
    if isinstance(sweep, dict):
        return _sci(copy.deepcopy(sweep)), "<dict>"
    if isinstance(sweep, Path) or (isinstance(sweep, str) and "\n" not in sweep and (
            os.path.exists(sweep) or sweep.endswith((".yaml", ".yml")) or ":" not in sweep)):
        return read(sweep), str(sweep)
    if not isinstance(sweep, str):
        raise SweepError(f"expected a sweep file path, YAML text or a dict, got {type(sweep).__name__}")
    try:
        raw = yaml.safe_load(sweep)
    except yaml.YAMLError as err:
        mark = getattr(err, "problem_mark", None)
        where = f"line {mark.line + 1}: " if mark else ""
        raise SweepError(f"<yaml>: {where}not valid YAML (or no such sweep file): "
                         f"{getattr(err, 'problem', None) or err}") from None
    if not isinstance(raw, dict):
        raise SweepError(f"<yaml>: expected a sweep file path or YAML text of a mapping, got {sweep[:60]!r}")
    return _sci(raw), "<yaml>"


def normalize(sweep, overrides: dict | None = None) -> tuple[dict, str]:
    """(normalized sweep, source) of a path, YAML text or dict with dotted-key overrides."""
    raw, source = raw_sweep(sweep)
    if overrides:
        raw = apply_overrides(raw, overrides)
        source = f"{source} (overrides: {', '.join(f'{k}={v!r}' for k, v in overrides.items())})"
    return check(raw, source), source


def validate(sweep, **overrides) -> dict:
    """The normalized sweep, after checking it and building every cell (no simulation);
    raises ``SweepError`` naming the file, the field and what was expected."""
    sw, source = normalize(sweep, overrides)
    expand.check_cells(sw, source)
    return sw


def run(sweep, out=None, *, resume: bool = False, force: bool = False, shard=None, scheduler=None,
        scheduler_file=None, retries: int = 2, executor=None, progress: bool = True, **overrides):
    """Run a sweep and return its rows as a pandas DataFrame (one row per draw).

    ``out``: None runs in memory and writes nothing; a path writes that results folder
    (anywhere; the folder rules of ``omnijax sweep`` apply, with ``resume`` and ``force``);
    True writes the sweep's own ``output`` (which must lie inside the working directory).
    ``shard=(i, n)`` or ``"i/n"`` runs the i-th of n blocks of parts. ``scheduler`` /
    ``scheduler_file`` run the parts on a Dask cluster. The rows equal those that
    ``omnijax sweep`` writes; ``df.attrs`` holds ``labels``, ``units`` and the manifest."""
    sw, source = normalize(sweep, overrides)
    if shard is not None:
        shard = parse_shard(shard)
    own = executor is None
    if own:
        executor = make_executor(scheduler, scheduler_file=scheduler_file, retries=retries)
    try:
        if getattr(executor, "name", "") == "local":
            check_local_devices(stacklevel=3)
        if out is None:
            if resume or force:
                raise SweepError("resume and force concern a results folder: give out=PATH (or out=True)")
            return collect(sw, source, executor=executor, progress=progress, shard=shard)
        folder = run_folder(sw, source, out=None if out is True else out, resume=resume, force=force,
                          executor=executor, progress=progress, shard=shard, names=API_NAMES)
    finally:
        if own:
            executor.close()
    df = io.read(folder)
    df.attrs["folder"] = str(folder)
    return df


def load(folder):
    """All rows of a results folder, in cell and draw order, with ``attrs``: ``labels``,
    ``units``, ``manifest``."""
    return io.read(folder)


def labels(obj) -> list[str]:
    """The columns that identify a cell: of a DataFrame (its ``attrs``, else guessed from its
    columns), of a results folder (its manifest) or of a sweep (path, YAML text or dict)."""
    if hasattr(obj, "columns"):
        got = obj.attrs.get("labels") or obj.attrs.get("label_columns")
        return [c for c in got if c in obj.columns] if got else io.guess_labels(obj)
    if isinstance(obj, (str, Path)) and Path(obj).is_dir():
        man = io.read_manifest(Path(obj))
        if man is None:
            raise SweepError(f"{obj}: no {io.MANIFEST}; not a results folder")
        return list(man.get("labels") or man["label_columns"])
    return expand.label_columns(normalize(obj)[0])


__all__ = ["labels", "load", "run", "validate"]
