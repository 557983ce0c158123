"""Run a sweep: check it, claim the results folder, run the missing parts, write (or collect).

``run(sweep, source)`` validates every cell before anything is written, then applies the
folder rules: a new or empty folder is used; a folder of the same sweep (same hash) with
parts needs ``resume`` (skip the parts already written) or ``force`` (start over); a folder
of another sweep, or a non-empty folder that is no results folder, needs ``force``. With
``force`` only omnijax's own files are removed. A resumed run gives the same rows as an
uninterrupted one, because each draw's randomness depends only on (seed, draw index).

The manifest records every part's sha256 (every ``RECORD_EVERY_S`` and when the run ends,
however it ends); a resumed run keeps only the parts that pass ``io.check_part`` and flies the
others again. A write that fails (a full disk, a read-only folder) is one ``SweepError`` that
names the file and keeps the parts written.

Where a sweep may write: the folder named by the sweep's own ``output`` must lie inside the
working directory once ``..`` and symlinks are resolved (a sweep file received from someone
else cannot create folders elsewhere); an ``out`` given by the caller (``--out``) may point
anywhere.

``shard=(i, n)`` runs only the i-th (1-based) of n disjoint, contiguous blocks of the parts,
so n processes (a job array) fill one folder; n shards together give the rows of one
unsharded run. A shard joins a folder of the same sweep without ``resume`` and skips its
parts already written; the shard that finds every part written marks the folder complete.

``collect(sweep)`` runs the same parts and returns the rows in memory, writing nothing.
"""
from __future__ import annotations

import contextlib
import datetime as _dt
import os
import re
import shutil
import sys
import time
from pathlib import Path

from .. import cell as core
from . import expand, io
from .executors import LocalExecutor, Part, Timing
from .progress import Progress
from .schema import SweepError

OWN_FILES = (io.REPORT, io.TABLE)
OPTION_NAMES = {"out": "--out", "resume": "--resume", "force": "--force"}  # named in refusals (the API: its own)
RECORD_EVERY_S = 2.0  # the manifest records the new parts' checksums at most this often (and at the end)


def plan(sweep: dict, cells: list[dict]) -> list[Part]:
    """Every part of the sweep: per cell, chunks of ``chunk`` draws."""
    d, ch = sweep["draws"], sweep["chunk"]
    batch = min(ch, d)
    return [Part(c, k, s, min(s + ch, d), batch, io.part_name(c["cell_id"], k))
            for c in cells for k, s in enumerate(range(0, d, ch))]


def parse_shard(text) -> tuple[int, int]:
    """'i/N' (1 <= i <= N) -> (i, N); a tuple passes through, checked."""
    if isinstance(text, str):
        m = re.fullmatch(r"\s*(\d+)\s*/\s*(\d+)\s*", text)
        if not m:
            raise SweepError(f"--shard: expected i/N with 1 <= i <= N (e.g. 2/8), got {text!r}")
        text = (int(m.group(1)), int(m.group(2)))
    i, n = text
    if not (isinstance(i, int) and isinstance(n, int) and 1 <= i <= n):
        raise SweepError(f"--shard: expected i/N with 1 <= i <= N (e.g. 2/8), got {i}/{n}")
    return i, n


def shard_parts(parts: list[Part], shard) -> list[Part]:
    """The i-th of n contiguous blocks of ``parts`` (sizes differ by at most one)."""
    if shard is None:
        return parts
    i, n = parse_shard(shard)
    return parts[(i - 1) * len(parts) // n: i * len(parts) // n]


def confine(path, source: str = "<sweep>", cwd=None, names=OPTION_NAMES) -> Path:
    """The absolute folder of a sweep's own ``output``; refused unless it lies inside the
    working directory after resolving '..' and symlinks."""
    cwd = Path(os.getcwd() if cwd is None else cwd).resolve()
    folder = (cwd / Path(path).expanduser()).resolve()
    if folder != cwd and cwd not in folder.parents:
        raise SweepError(f"{source}: output: {str(path)!r} resolves to {folder}, outside the working directory "
                         f"{cwd}; a sweep file may only write inside the working directory. To write there, give "
                         f"the folder on the command line: --out {folder}"
                         + ("" if names["out"] == "--out" else f" (here: {names['out']}{str(folder)!r})"))
    return folder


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


def claim(folder: Path, sweep: dict, h: str, total: int, resume=False, force=False, shard=None,
          names=OPTION_NAMES) -> dict | None:
    """Apply the folder rules (module docstring); returns the old manifest of a resumed run."""
    if resume and force:
        raise SweepError(f"{names['resume']} and {names['force']} exclude each other: resume keeps parts, force "
                         "removes them")
    if shard is not None and force:
        raise SweepError(f"{names['force']} with a shard would remove the parts of the other shards; empty the "
                         f"folder once before starting the shards, or choose another {names['out']}")
    if not folder.exists():
        return None
    man = io.read_manifest(folder)
    parts = io.part_files(folder)
    if man is None:
        others = [p for p in folder.iterdir() if not p.name.startswith(".")]
        if others and not force:
            raise SweepError(f"{folder}: exists, is not empty and holds no omnijax sweep (no {io.MANIFEST}); "
                             f"choose another {names['out']}, or pass {names['force']} to write into it")
    elif man["hash"] != h:
        if not force:
            raise SweepError(f"{folder}: holds the results of another sweep ({man['sweep'].get('name')!r}, hash "
                             f"{man['hash']}; this sweep's hash is {h}); choose another {names['out']}, or pass "
                             f"{names['force']} to replace them")
    elif parts and not resume and not force and shard is None:
        raise SweepError(f"{folder}: already holds {len(parts)} of {total} parts of this sweep; pass "
                         f"{names['resume']} to continue it, or {names['force']} to start over")
    if force:
        _remove_own(folder)
        return None
    return man if (resume or shard is not None) else None


def manifest(sweep: dict, h: str, source: str, cells: list[dict], total: int, old: dict | None) -> dict:
    now = _dt.datetime.now(_dt.UTC).isoformat(timespec="seconds")
    v = io.versions()
    labels = expand.label_columns(sweep)
    return dict(format=1, name=sweep["name"], hash=h, source=source,
                created=(old or {}).get("created", now), updated=now, omnijax_version=v["omnijax"],
                jax_version=v["jax"], cells=len(cells), draws=sweep["draws"], parts=total, complete=False,
                labels=labels, label_columns=labels, categories=expand.categories(cells),
                units={**io.UNITS, **core.column_units()}, sweep=sweep)


class Prepared:
    """A checked sweep: its cells, its parts and what every written part shares."""

    def __init__(self, sweep: dict, source: str, shard=None):
        self.sweep, self.source = sweep, source
        self.cells = expand.cells(sweep)
        expand.check_cells(sweep, source, self.cells)
        self.hash = io.sweep_hash(sweep)
        self.parts = plan(sweep, self.cells)
        self.mine = shard_parts(self.parts, shard)
        self.categories = expand.categories(self.cells)
        self.labels = expand.label_columns(sweep)

    def table(self, part: Part, df, man: dict):
        meta = dict(sweep=self.sweep, sweep_hash=self.hash, version=man["omnijax_version"],
                    jax_version=man["jax_version"], cell=part.cell, draws=[part.start, part.stop],
                    devices=df.attrs.get("devices"))
        return io.rows_table(df, meta, self.categories, self.labels)


def run(sweep: dict, source: str = "<sweep>", out=None, resume=False, force=False, executor=None,
        progress=True, stream=None, shard=None, names=OPTION_NAMES, stats: dict | None = None) -> Path:
    """Run ``sweep`` (normalized) into ``out`` (default: its ``output``, confined to the
    working directory); returns the folder. ``stats`` (a dict) receives parts_total,
    parts_shard, parts_run, parts_present and, from a local executor, this run's ``timing``
    (``executors.Timing``: programs built, seconds compiling, waiting and flying), which the
    finished folder's manifest also records (None from Dask: its workers compile)."""
    stream = sys.stderr if stream is None else stream
    prep = Prepared(sweep, source, shard)
    folder = resolve_output(confine(sweep["output"], source, names=names) if out is None else out)
    old = claim(folder, sweep, prep.hash, len(prep.parts), resume, force, shard, names)
    try:
        (folder / io.PARTS).mkdir(parents=True, exist_ok=True)
    except OSError as err:
        raise SweepError(f"{folder}: cannot create the output folder: {err.strerror or err}") from None
    io.clean_temporaries(folder, None if shard is None else [p.name for p in prep.mine])
    man = manifest(sweep, prep.hash, source, prep.cells, len(prep.parts), old)
    if old and old.get("omnijax_version") != man["omnijax_version"]:
        stream.write(f"warning: resuming parts written by omnijax {old.get('omnijax_version')} with "
                     f"{man['omnijax_version']}\n")
    done, adopted, bad = _kept_parts(folder, prep.mine, old)
    writing = _writing(folder, prep.parts, names)
    with writing("the manifest"):
        for name, why in bad.items():
            stream.write(f"warning: {folder / io.PARTS / name}: {why}; removed, flown again\n")
            (folder / io.PARTS / name).unlink()
        io.update_manifest(folder, man, adopted, drop=bad)
    todo = [p for p in prep.mine if p.name not in done]
    executor = LocalExecutor() if executor is None else executor
    bar = Progress(len(prep.mine), done=len(prep.mine) - len(todo), enabled=progress, stream=stream)
    unrecorded, recorded_at = {}, time.monotonic()  # checksums not yet in the manifest
    try:
        for part, df in executor.map(todo, status=bar.status):
            path = folder / io.PARTS / part.name
            with writing(f"the part {part.name}"):
                io.write_table(path, prep.table(part, df, man))
                unrecorded[part.name] = io.checksum(path)
                if time.monotonic() - recorded_at >= RECORD_EVERY_S:
                    io.update_manifest(folder, man, unrecorded)
                    unrecorded, recorded_at = {}, time.monotonic()
            bar.update()
    finally:
        bar.close()
        if unrecorded:  # also when the run fails or is interrupted; a part left unrecorded is read whole on resume
            with contextlib.suppress(OSError, SweepError):
                io.update_manifest(folder, man, unrecorded)
    present = {p.name for p in io.part_files(folder)}
    timing = executor.timing.record() if isinstance(getattr(executor, "timing", None), Timing) else None
    if stats is not None:
        stats.update(parts_total=len(prep.parts), parts_shard=len(prep.mine), parts_run=len(todo),
                     parts_present=len(present & {p.name for p in prep.parts}), timing=timing)
    if present >= {p.name for p in prep.parts}:
        with writing("the finished folder"):
            rewritten = io.harmonize(folder)
            io.update_manifest(folder, {**man, "timing": timing}, {p.name: io.checksum(p) for p in rewritten},
                               complete=True)
    return folder


def _kept_parts(folder: Path, mine: list[Part], old: dict | None) -> tuple[set, dict, dict]:
    """Of this run's parts already in the folder: (the names of those kept, {name: sha256} of the
    kept ones the manifest did not record yet, {name: why} of those damaged on disk: ``io.check_part``)."""
    sums = (old or {}).get("checksums") or {}
    on_disk = {p.name: p for p in io.part_files(folder)}
    kept, adopted, bad = set(), {}, {}
    for part in (p for p in mine if p.name in on_disk):
        path, recorded = on_disk[part.name], sums.get(part.name)
        why = io.check_part(path, recorded, part.cell["cell_id"], (part.start, part.stop))
        if why is not None:
            bad[part.name] = why
            continue
        kept.add(part.name)
        if recorded is None:
            adopted[part.name] = io.checksum(path)
    return kept, adopted, bad


def _writing(folder: Path, parts: list[Part], names):
    """A context manager for one write: an OSError (a read-only or full disk) becomes a SweepError
    naming what was written and how many parts are kept."""
    every = {p.name for p in parts}

    @contextlib.contextmanager
    def writing(what: str):
        try:
            yield
        except OSError as err:
            n = len({p.name for p in io.part_files(folder)} & every)
            raise SweepError(f"{folder}: cannot write {what}: {err.strerror or err}; the {n} of {len(every)} parts "
                             f"written are kept: make room (or make the folder writable) and run again with "
                             f"{names['resume']}") from None

    return writing


def collect(sweep: dict, source: str = "<sweep>", executor=None, progress=True, stream=None, shard=None):
    """The rows of ``sweep`` (normalized) in memory: the DataFrame ``io.read`` would give of
    the folder that ``run`` writes (same rows, columns, types and attrs); nothing is written."""
    stream = sys.stderr if stream is None else stream
    prep = Prepared(sweep, source, shard)
    man = {**manifest(sweep, prep.hash, source, prep.cells, len(prep.parts), None), "complete": shard is None}
    executor = LocalExecutor() if executor is None else executor
    tables = {}
    bar = Progress(len(prep.mine), enabled=progress, stream=stream)
    try:
        for part, df in executor.map(prep.mine, status=bar.status):
            tables[part.name] = prep.table(part, df, man)
            bar.update()
    finally:
        bar.close()
    if not tables:
        raise SweepError(f"{source}: this shard has no parts to run")
    return io.frame([tables[k] for k in sorted(tables)], man)
