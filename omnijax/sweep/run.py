"""Run a sweep into a results folder: check, claim the folder, run the missing parts, write.

``run(sweep, source)`` validates every cell before anything is written, then applies the
folder rules: a new or empty folder is used; a folder of the same sweep (same hash) with
parts needs ``resume`` (skip the parts already written) or ``force`` (start over); a folder
of another sweep, or a non-empty folder that is no results folder, needs ``force``. With
``force`` only omnijax's own files are removed. A resumed run gives the same rows as an
uninterrupted one, because each draw's randomness depends only on (seed, draw index).
"""
from __future__ import annotations

import datetime as _dt
import shutil
import sys
from pathlib import Path

from . import expand, io
from .executors import LocalExecutor, Part
from .progress import Progress
from .schema import SweepError

OWN_FILES = (io.REPORT, io.TABLE)


def plan(sweep: dict, cells: list[dict]) -> list[Part]:
    """Every part of the sweep: per cell, chunks of ``chunk`` draws."""
    d, ch = sweep["draws"], sweep["chunk"]
    batch = min(ch, d)
    return [Part(c, k, s, min(s + ch, d), batch, io.part_name(c["cell_id"], k))
            for c in cells for k, s in enumerate(range(0, d, ch))]


def resolve_output(path) -> Path:
    """The absolute output folder; refuses a path that exists and is not a folder."""
    folder = Path(path).expanduser().resolve()
    if folder.exists() and not folder.is_dir():
        raise SweepError(f"{folder}: output exists and is not a folder")
    for parent in folder.parents:
        if parent.exists():
            if not parent.is_dir():
                raise SweepError(f"{folder}: cannot create the output folder: {parent} is a file")
            break
    return folder


def _remove_own(folder: Path) -> None:
    for f in io.part_files(folder):
        f.unlink()
    io.clean_temporaries(folder)
    for name in OWN_FILES + (io.MANIFEST,):
        (folder / name).unlink(missing_ok=True)
    if (folder / io.FIGURES).is_dir():
        shutil.rmtree(folder / io.FIGURES)


def claim(folder: Path, sweep: dict, h: str, total: int, resume=False, force=False) -> dict | None:
    """Apply the folder rules (module docstring); returns the old manifest of a resumed run."""
    if resume and force:
        raise SweepError("--resume and --force exclude each other: resume keeps parts, force removes them")
    if not folder.exists():
        return None
    man = io.read_manifest(folder)
    parts = io.part_files(folder)
    if man is None:
        others = [p for p in folder.iterdir() if not p.name.startswith(".")]
        if others and not force:
            raise SweepError(f"{folder}: exists, is not empty and holds no omnijax sweep (no {io.MANIFEST}); "
                             "choose another --out, or pass --force to write into it")
    elif man["hash"] != h:
        if not force:
            raise SweepError(f"{folder}: holds the results of another sweep ({man['sweep'].get('name')!r}, hash "
                             f"{man['hash']}; this sweep's hash is {h}); choose another --out, or pass --force to "
                             "replace them")
    elif parts and not resume and not force:
        raise SweepError(f"{folder}: already holds {len(parts)} of {total} parts of this sweep; pass --resume to "
                         "continue it, or --force to start over")
    if force:
        _remove_own(folder)
        return None
    return man if resume else None


def manifest(sweep: dict, h: str, source: str, cells: list[dict], total: int, old: dict | None) -> dict:
    now = _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds")
    v = io.versions()
    return dict(format=1, name=sweep["name"], hash=h, source=source,
                created=(old or {}).get("created", now), updated=now, omnijax_version=v["omnijax"],
                jax_version=v["jax"], cells=len(cells), draws=sweep["draws"], parts=total, complete=False,
                label_columns=expand.label_columns(sweep), sweep=sweep)


def run(sweep: dict, source: str = "<sweep>", out=None, resume=False, force=False, executor=None,
        progress=True, stream=None) -> Path:
    """Run ``sweep`` (normalized) into ``out`` (default: its ``output``); returns the folder."""
    stream = sys.stderr if stream is None else stream
    cells = expand.cells(sweep)
    expand.check_cells(sweep, source, cells)
    folder = resolve_output(out if out is not None else sweep["output"])
    h = io.sweep_hash(sweep)
    parts = plan(sweep, cells)
    old = claim(folder, sweep, h, len(parts), resume, force)
    try:
        (folder / io.PARTS).mkdir(parents=True, exist_ok=True)
    except OSError as err:
        raise SweepError(f"{folder}: cannot create the output folder: {err.strerror or err}") from None
    io.clean_temporaries(folder)
    man = manifest(sweep, h, source, cells, len(parts), old)
    if old and old.get("omnijax_version") != man["omnijax_version"]:
        stream.write(f"warning: resuming parts written by omnijax {old.get('omnijax_version')} with "
                     f"{man['omnijax_version']}\n")
    io.write_json(folder / io.MANIFEST, man)
    done = {p.name for p in io.part_files(folder)}
    todo = [p for p in parts if p.name not in done]
    executor = LocalExecutor() if executor is None else executor
    bar = Progress(len(parts), done=len(parts) - len(todo), enabled=progress, stream=stream)
    meta = dict(sweep=sweep, sweep_hash=h, version=man["omnijax_version"], jax_version=man["jax_version"])
    try:
        for part, df in executor.map(todo):
            io.write_table(folder / io.PARTS / part.name, df,
                           {**meta, "cell": part.cell, "draws": [part.start, part.stop]})
            bar.update()
    finally:
        bar.close()
    io.harmonize(folder)
    io.write_json(folder / io.MANIFEST, {**man, "complete": True})
    return folder
