"""A results folder: the manifest, atomic parquet parts, and reading them back.

Layout of ``DIR``::

    _sweep.json                 manifest: normalized sweep, its hash, omnijax and jax versions
    parts/c0003-00002.parquet   rows of cell c0003, draws [2 chunk, 3 chunk)
    _report.md, _table.parquet, _figures/   written by ``omnijax report``

Everything but the rows starts with '_' (or '.', for temporaries), which pyarrow's dataset
discovery skips: ``pd.read_parquet(DIR)`` reads exactly the rows.

Every file is written to a hidden temporary name in its own folder, fsynced, then renamed
over its final name (``os.replace``), so a killed run leaves only whole files. The manifest
records the sha256 of every part written (``checksums``), so a part damaged on disk afterwards
is found (``check_part``) and flown again on ``--resume``, never merged; parquet's own page
checksums are written too. Each part
carries the sweep, its hash, the cell, the draws and the versions in its schema metadata,
the unit of every column in its field metadata (``units(path)``), the string labels as
dictionary (pandas categorical) columns with the whole sweep's categories in cell order, and
``{"labels": [...], "units": {...}}`` as pandas ``attrs`` (restored by pandas >= 2.1).
Floats that mean "did not happen" (``fail_time`` of an ok draw, metrics of a failed one) are
null, never inf.
"""
from __future__ import annotations

import contextlib
import fcntl
import hashlib
import json
import os
import re
from pathlib import Path

import pyarrow as pa
import pyarrow.parquet as pq

from .. import cell as core
from .schema import SweepError

MANIFEST = "_sweep.json"
PARTS = "parts"
REPORT, TABLE, FIGURES = "_report.md", "_table.parquet", "_figures"  # written by the report
UNHASHED = ("output", "description", "report")  # settings that do not change any row

# Units of the row columns ("1": dimensionless), stored in the parquet field metadata.
UNITS = {
    "draw": "1", "seed": "1", "status": "1", "kappa": "1", "kappa_star": "1", "kappa_lo": "1", "kappa_hi": "1",
    "resolution": "1", "rms_pos": "m", "max_pos": "m", "rms_att_deg": "deg", "max_att_deg": "deg",
    "settling_time": "s", "fail_time": "s", "pcf": "rad^2/s^2", "npcf": "1", "chatter_omega": "rad/s^2",
    "chatter_beta": "deg/s", "chatter_gamma": "deg/s", "sat_omega_frac": "1", "sat_angle_frac": "1",
    "m_plant": "kg", "Jxx_plant": "kg m^2", "Jyy_plant": "kg m^2", "Jzz_plant": "kg m^2", "k_f_plant": "N s^2",
    "k_m_plant": "N m s^2", "J_r_plant": "kg m^2", "e_plant": "m", "e_ctrl": "m", "tau_bldc": "s", "tau_servo": "s",
    "delay_steps_bldc": "plant steps", "delay_steps_servo": "plant steps", "xi_const_x": "g", "xi_const_y": "g",
    "xi_rand_mean_x": "g", "xi_rand_mean_y": "g", "M_d_x": "N m", "M_d_y": "N m", "M_d_z": "N m",
    "rate_servo": "rad/s", "flown_time": "s", "unreachable": "1", "at_lower_bound": "1", "margin": "1",
    "kappa_t": "1", "kappa_r": "1", "violation": "1", "median_npcf": "1", "confidence": "1",  # mode tune
    # parameter columns (omnijax.params.Params)
    "g": "m/s^2", "m": "kg", "l": "m", "e": "m", "J": "kg m^2", "k_f": "N s^2", "k_m": "N m s^2", "J_r": "kg m^2",
}
# What a derived column means, stored beside its unit (field metadata "meaning").
MEANINGS = {"margin": "the pass criterion's signed margin (bisect.PassCriterion.margin): the smallest, over the "
                      "checked columns, of (bound - value) / tolerance; >= 0 exactly where the draw passes, "
                      "-inf for a draw that failed",
            "violation": "mode tune: the candidate's required margin less the margin its training draws keep "
                         "(omnijax.tune.judge); <= 0 where the candidate is feasible",
            "median_npcf": "mode tune: the candidate's median NPCF over its training draws (the objective)"}
UNIT_PATTERNS = ((re.compile(r"(bldc|servo)_gain_\d+"), "1"), (re.compile(r"servo_offset_\d+"), "rad"))
NULL_IF_INF = ("fail_time",)  # inf there means "did not happen": stored as null


def unit(column: str, registered: dict | None = None) -> str | None:
    """The unit of a row column ('m', 'deg', '1' for dimensionless), None if unknown;
    ``registered``: the units of the registered kinds and metrics (``cell.column_units``)."""
    if column in UNITS:
        return UNITS[column]
    if registered and column in registered:
        return registered[column]
    if column.endswith("_flown"):  # the same metric over the part of the flight flown
        return UNITS.get(column[:-6])
    return next((u for pat, u in UNIT_PATTERNS if pat.fullmatch(column)), None)


def units(path) -> dict:
    """{column: unit} of a parquet part (from its field metadata)."""
    schema = pq.read_schema(path)
    return {f.name: f.metadata[b"unit"].decode() for f in schema if f.metadata and b"unit" in f.metadata}


def sweep_hash(sweep: dict) -> str:
    """sha256 (16 hex digits) of the normalized sweep, less the settings that change no row."""
    core = {k: v for k, v in sweep.items() if k not in UNHASHED}
    return hashlib.sha256(json.dumps(core, sort_keys=True, separators=(",", ":")).encode()).hexdigest()[:16]


def versions() -> dict:
    import jax

    from .. import __version__

    return {"omnijax": __version__, "jax": jax.__version__}


def part_name(cell_id: str, k: int) -> str:
    return f"{cell_id}-{k:05d}.parquet"


def _fsync_dir(folder: Path) -> None:
    try:
        fd = os.open(folder, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def atomic_write(path: Path, write) -> None:
    """``write(tmp_path)``, fsync, then rename over ``path``."""
    path = Path(path)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    try:
        write(tmp)
        with open(tmp, "rb+") as fh:
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    finally:
        if tmp.exists():
            tmp.unlink()
    _fsync_dir(path.parent)


def write_json(path: Path, obj) -> None:
    atomic_write(path, lambda tmp: Path(tmp).write_text(json.dumps(obj, indent=2, sort_keys=False) + "\n"))


def rows_table(df, meta: dict | None = None, categories: dict | None = None, labels: list | None = None) -> pa.Table:
    """The arrow table of a DataFrame of rows: string labels as categoricals (``categories``:
    {column: all values in order}), null for inf in ``NULL_IF_INF``, units in the field
    metadata, ``meta`` ({key: JSON-able}) in the schema metadata, labels and units as pandas attrs."""
    import numpy as np
    import pandas as pd

    df = df.copy()
    for col, cats in (categories or {}).items():
        if col in df.columns:
            df[col] = pd.Categorical(df[col], categories=cats)
    for col in NULL_IF_INF:
        if col in df.columns:
            df[col] = df[col].where(np.isfinite(df[col].to_numpy(dtype=float)))
    table = pa.Table.from_pandas(df, preserve_index=False)
    registered = core.column_units()
    col_units = {f.name: u for f in table.schema if (u := unit(f.name, registered))}
    fields = [f.with_metadata({"unit": col_units[f.name], **({"meaning": MEANINGS[f.name]} if f.name in MEANINGS
                                                            else {})}) if f.name in col_units else f
              for f in table.schema]
    table = table.cast(pa.schema(fields, metadata=table.schema.metadata))
    attrs = {"labels": list(labels or []), "units": col_units}
    extra = {f"omnijax.{k}".encode(): json.dumps(v).encode() for k, v in (meta or {}).items()}
    extra[b"PANDAS_ATTRS"] = json.dumps(attrs).encode()
    return table.replace_schema_metadata({**(table.schema.metadata or {}), **extra})


def write_table(path: Path, df, meta: dict | None = None, categories: dict | None = None,
                labels: list | None = None) -> None:
    """A DataFrame as parquet, atomically (see ``rows_table``)."""
    table = df if isinstance(df, pa.Table) else rows_table(df, meta, categories, labels)
    atomic_write(path, lambda tmp: pq.write_table(table, tmp, write_page_checksum=True))


def checksum(path) -> str:
    """sha256 (hex) of a file's bytes."""
    with open(path, "rb") as fh:
        return hashlib.file_digest(fh, "sha256").hexdigest()


def check_part(path, recorded: str | None, cell_id: str, draws: tuple[int, int]) -> str | None:
    """Why the part file ``path`` cannot be kept (None: it can): its sha256 differs from the one
    ``recorded`` in the manifest; without one (a run killed between writing the part and recording
    it, or a folder of an older omnijax), it is read whole (parquet page checksums verified) and its
    cell, draws and number of rows are checked."""
    if recorded is not None:
        return None if checksum(path) == recorded else "its sha256 differs from the one in the manifest"
    try:
        n = pq.read_table(path, page_checksum_verification=True).num_rows
        meta = part_metadata(path)
        found = (meta["cell"]["cell_id"], tuple(meta["draws"]), n)
    except (OSError, ValueError, KeyError, TypeError, pa.ArrowException) as err:
        return f"it cannot be read ({type(err).__name__}: {err})"
    want = (cell_id, tuple(draws), draws[1] - draws[0])
    return None if found == want else f"it holds (cell, draws, rows) {found}, expected {want}"


@contextlib.contextmanager
def _locked(folder: Path):
    """An exclusive lock (flock) on ``folder``, released when the block ends or the process dies."""
    fd = os.open(folder, os.O_RDONLY)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX)
        yield
    finally:
        os.close(fd)


def update_manifest(folder: Path, man: dict, add: dict | None = None, drop=(), complete: bool = False) -> dict:
    """Write the manifest ``man`` of ``folder`` with its part checksums: those already recorded for
    the same sweep, plus ``add`` ({part: sha256}), less ``drop``; under a lock on ``DIR/parts``, as
    the shards of one sweep write it concurrently. Returns what was written."""
    folder = Path(folder)
    with _locked(folder / PARTS):
        cur = read_manifest(folder)
        sums = dict(cur.get("checksums") or {}) if cur and cur["hash"] == man["hash"] else {}
        sums.update(add or {})
        for name in drop:
            sums.pop(name, None)
        new = {**man, "checksums": dict(sorted(sums.items())), "complete": bool(complete)}
        write_json(folder / MANIFEST, new)
    return new


def part_metadata(path) -> dict:
    """The omnijax entries of a part's schema metadata, decoded."""
    meta = pq.read_schema(path).metadata or {}
    return {k.decode()[8:]: json.loads(v) for k, v in meta.items() if k.startswith(b"omnijax.")}


def read_manifest(folder: Path) -> dict | None:
    path = Path(folder) / MANIFEST
    if not path.exists():
        return None
    try:
        man = json.loads(path.read_text())
        man["hash"], man["sweep"]  # noqa: B018
        return man
    except (OSError, ValueError, KeyError, TypeError) as err:
        raise SweepError(f"{path}: not a readable omnijax manifest ({err})") from None


def part_files(folder: Path) -> list[Path]:
    """Finished parts, in name order (cell, then chunk)."""
    parts = Path(folder) / PARTS
    return sorted(parts.glob("c*-[0-9][0-9][0-9][0-9][0-9].parquet")) if parts.is_dir() else []


def clean_temporaries(folder: Path, names=None) -> None:
    """Remove what a killed writer left (hidden .tmp files); only those of the parts ``names``
    when given (a shard leaves the other shards' files being written alone)."""
    for d in (Path(folder), Path(folder) / PARTS):
        if d.is_dir():
            for tmp in d.glob(".*.tmp"):
                if names is None or any(tmp.name.startswith(f".{n}.") for n in names):
                    tmp.unlink(missing_ok=True)


def _unify(schemas) -> pa.Schema:
    return pa.unify_schemas(list(schemas), promote_options="permissive")


def _unified(files) -> pa.Schema:
    return _unify(pq.read_schema(f) for f in files)


def _conform(table: pa.Table, unified: pa.Schema) -> pa.Table:
    """``table`` with the columns of ``unified`` (nulls where absent), in its order and types."""
    cols = [table[name].cast(field.type) if name in table.schema.names else pa.nulls(len(table), field.type)
            for name, field in zip(unified.names, unified)]
    return pa.Table.from_arrays(cols, schema=unified)


def harmonize(folder: Path) -> list[Path]:
    """Give every part the union of all parts' columns (nulls where absent), so a plain
    ``pd.read_parquet(DIR/parts)`` sees every column; returns the parts rewritten."""
    files = part_files(folder)
    if not files:
        return []
    unified = _unified(files).remove_metadata()
    out = []
    for f in files:
        schema = pq.read_schema(f)
        if set(schema.names) == set(unified.names):
            continue
        meta = {k: v for k, v in (schema.metadata or {}).items() if k != b"pandas"}
        t = _conform(pq.read_table(f), unified).replace_schema_metadata(meta)
        atomic_write(f, lambda tmp, t=t: pq.write_table(t, tmp, write_page_checksum=True))
        out.append(f)
    return out


def frame(tables, manifest: dict | None = None):
    """One DataFrame of the rows of arrow ``tables`` (parts), in cell and draw order, with
    ``attrs``: ``manifest``, ``labels`` (= ``label_columns``) and ``units``."""
    import pandas as pd

    tables = list(tables)
    unified = _unify(t.schema for t in tables).remove_metadata()  # field metadata (units) stays
    table = pa.concat_tables([_conform(t, unified) for t in tables])
    df = table.to_pandas()
    if "cell_id" in df.columns and "draw" in df.columns:
        df = df.sort_values(["cell_id", "draw"], kind="stable").reset_index(drop=True)
    man = manifest or {}
    for col, cats in (man.get("categories") or {}).items():  # every category of the sweep, in cell order
        if col in df.columns:
            df[col] = pd.Categorical(df[col], categories=list(cats))
    labels = man.get("labels") or man.get("label_columns") or guess_labels(df)
    df.attrs = {"manifest": man, "labels": list(labels), "label_columns": list(labels),
                "units": {f.name: f.metadata[b"unit"].decode() for f in unified
                          if f.metadata and b"unit" in f.metadata}}
    return df


def guess_labels(df) -> list[str]:
    """Label columns of rows without a manifest: the columns before ``draw``, and ``kappa``
    when it takes several values."""
    cols = list(df.columns)
    labels = cols[:cols.index("draw")] if "draw" in cols else ["cell_id"]
    labels = [c for c in labels if c != "seed"]
    if "kappa" in cols and "kappa" not in labels and df["kappa"].nunique() > 1:
        labels.append("kappa")
    return labels


def read(folder):
    """All rows of a results folder (``DIR`` or ``DIR/parts``) as one DataFrame, in cell and
    draw order; ``attrs`` holds the manifest, ``labels`` (the columns that identify a cell)
    and ``units``."""
    folder = Path(folder)
    if folder.name == PARTS and not (folder / PARTS).is_dir():
        folder = folder.parent
    files = part_files(folder)
    if not files:
        raise SweepError(f"{folder}: no results (expected parquet parts in {folder / PARTS})")
    return frame([pq.read_table(f) for f in files], read_manifest(folder) or {})
