"""Rows of a sample of the shipped sweeps' cells, flown briefly: the regression reference of
``tests/test_fusion.py::test_metrics_agree_with_the_stored_reference_on_the_shipped_sweeps``.

One cell per file in ``sweeps/`` (picked with a fixed seed), turned into a simulate cell at its
own kappa (1 for search cells), flown for ``DURATION`` s (evaluation window from ``EVAL_START``)
with ``DRAWS`` draws in float32. The stored file was written by the engine as it stood before the
fusion barriers (commit be1931b): ``PYTHONPATH=<that checkout> python tests/metrics_reference.py``.
``STORED64`` holds the same cells flown in float64 (``python tests/metrics_reference.py --float64``,
written after ``omnijax.elementary``, whose float64 path is jnp's own): the yardstick of what float32
resolves at all.
"""
from __future__ import annotations

import copy
import json
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
STORED = ROOT / "tests" / "data" / "metrics_reference.json"
STORED64 = ROOT / "tests" / "data" / "metrics_reference_float64.json"
DURATION, EVAL_START, DRAWS, PICK_SEED = 1.0, 0.5, 4, 15
LABELS = ("cell_id", "config", "controller", "maneuver", "perturbation")


def sample_cells(dtype: str = "float32") -> list[dict]:
    """(sweep file name, cell dict) pairs: one simulate cell per shipped sweep, in ``dtype``."""
    from omnijax.sweep import expand, schema

    rng = np.random.default_rng(PICK_SEED)
    out = []
    for path in sorted((ROOT / "sweeps").glob("*.yaml")):
        cells = expand.cells(schema.load(path))
        cell = copy.deepcopy(cells[int(rng.integers(len(cells)))])
        cell["mode"] = "simulate"
        cell["kappa"] = float(cell.get("kappa") or 1.0)
        cell["sim"].update(duration=DURATION, eval_start=EVAL_START, dtype=dtype)
        out.append((path.name, cell))
    return out


def rows(dtype: str = "float32") -> list[dict]:
    """One record per (sweep, draw): its labels, status and every float metric; for float32, jax's
    x64 mode off, as in ``omnijax sweep`` (the test suite turns it on, which moves float32 cells' last
    bits)."""
    from omnijax import engine, precision

    records = []
    for name, cell in sample_cells(dtype):
        with precision.x64(dtype == "float64"):
            df = engine.run_chunk(cell, np.arange(DRAWS))
        for rec in df.to_dict("records"):
            out = {"sweep": name, "draw": int(rec["draw"]), "status": int(rec["status"])}
            out.update({k: rec[k] for k in LABELS if k in rec})
            out.update({k: float(v) for k, v in rec.items() if isinstance(v, (float, np.floating)) and k not in out})
            records.append(out)
    return records


if __name__ == "__main__":
    sys.path.insert(0, str(ROOT / "tests"))
    dtype = "float64" if "--float64" in sys.argv[1:] else "float32"
    out = STORED64 if dtype == "float64" else STORED
    recs = rows(dtype)
    out.write_text(json.dumps(recs, indent=0, allow_nan=True) + "\n")
    print(f"wrote {len(recs)} rows to {out}")
