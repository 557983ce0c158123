"""A results folder: the manifest, atomic parquet parts, and reading them back.

Layout of ``DIR``::

    _sweep.json                 manifest: normalized sweep, its hash, omnijax and jax versions
    parts/c0003-00002.parquet   rows of cell c0003, draws [2 chunk, 3 chunk)
    _report.md, _table.parquet, _figures/   written by ``omnijax report``

Everything but the rows starts with '_' (or '.', for temporaries), which pyarrow's dataset
discovery skips: ``pd.read_parquet(DIR)`` reads exactly the rows.

Every file is written to a hidden temporary name in its own folder, fsynced, then renamed
over its final name (``os.replace``), so a killed run leaves only whole files. Each part
carries the sweep, its hash, the cell, the draws and the versions in its schema metadata.
"""
from __future__ import annotations

import hashlib
import json
import os
from pathlib import Path

import pyarrow as pa
import pyarrow.parquet as pq

from .schema import SweepError

MANIFEST = "_sweep.json"
PARTS = "parts"
REPORT, TABLE, FIGURES = "_report.md", "_table.parquet", "_figures"  # written by the report
UNHASHED = ("output", "description", "report")  # settings that do not change any row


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


def write_table(path: Path, df, meta: dict | None = None) -> None:
    """A DataFrame as parquet, atomically, with ``meta`` ({key: JSON-able}) in the schema metadata."""
    table = pa.Table.from_pandas(df, preserve_index=False)
    extra = {f"omnijax.{k}".encode(): json.dumps(v).encode() for k, v in (meta or {}).items()}
    table = table.replace_schema_metadata({**(table.schema.metadata or {}), **extra})
    atomic_write(path, lambda tmp: pq.write_table(table, tmp))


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


def clean_temporaries(folder: Path) -> None:
    """Remove what a killed writer left (hidden .tmp files)."""
    for d in (Path(folder), Path(folder) / PARTS):
        if d.is_dir():
            for tmp in d.glob(".*.tmp"):
                tmp.unlink(missing_ok=True)


def _unified(files) -> pa.Schema:
    schemas = [pq.read_schema(f) for f in files]
    return pa.unify_schemas(schemas, promote_options="permissive")


def harmonize(folder: Path) -> int:
    """Give every part the union of all parts' columns (nulls where absent), so a plain
    ``pd.read_parquet(DIR/parts)`` sees every column; returns the number of parts rewritten."""
    files = part_files(folder)
    if not files:
        return 0
    unified = _unified(files).remove_metadata()
    n = 0
    for f in files:
        schema = pq.read_schema(f)
        if set(schema.names) == set(unified.names):
            continue
        table = pq.read_table(f)
        cols = [table[name].cast(field.type) if name in schema.names else pa.nulls(len(table), field.type)
                for name, field in zip(unified.names, unified)]
        meta = {k: v for k, v in (schema.metadata or {}).items() if k != b"pandas"}
        out = pa.Table.from_arrays(cols, schema=unified.with_metadata(meta))
        atomic_write(f, lambda tmp, out=out: pq.write_table(out, tmp))
        n += 1
    return n


def read(folder):
    """All rows of a results folder (``DIR`` or ``DIR/parts``) as one DataFrame, in cell and
    draw order; ``attrs`` holds the manifest and ``label_columns``."""
    import pyarrow.dataset as ds

    folder = Path(folder)
    if folder.name == PARTS and not (folder / PARTS).is_dir():
        folder = folder.parent
    files = part_files(folder)
    if not files:
        raise SweepError(f"{folder}: no results (expected parquet parts in {folder / PARTS})")
    unified = _unified(files).remove_metadata()
    df = ds.dataset([str(f) for f in files], schema=unified, format="parquet").to_table().to_pandas()
    man = read_manifest(folder) or {}
    df.attrs["manifest"] = man
    df.attrs["label_columns"] = man.get("label_columns") or list(df.columns[:list(df.columns).index("draw")])
    return df
