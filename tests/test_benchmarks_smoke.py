"""Smoke tests of benchmarks/: the NumPy reference closed loop and the crazyflow peer bench."""
import importlib.util
import json
import subprocess
from pathlib import Path

import numpy as np
import pytest

BENCH = Path(__file__).resolve().parents[1] / "benchmarks"
CF_PYTHON = BENCH / ".venv-crazyflow" / "bin" / "python"


def _load_reference():
    spec = importlib.util.spec_from_file_location("numpy_reference", BENCH / "numpy_reference.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


ref = _load_reference()


def test_reference_gb_matches_paper_hedral_matrix():
    kf, km, l, e = ref.K_F, ref.K_M, ref.L_ARM, ref.ECC
    printed = np.array([
        [kf, kf, 0, 0, 0, 0, 0, 0],
        [0, 0, -kf, -kf, 0, 0, 0, 0],
        [0, 0, 0, 0, kf, kf, kf, kf],
        [-km, km, e * kf, e * kf, 0, 0, -l * kf, l * kf],
        [e * kf, e * kf, km, -km, -l * kf, l * kf, 0, 0],
        [0, 0, 0, 0, -km, km, -km, km]])
    np.testing.assert_allclose(ref.hedral_gb(), printed, rtol=0, atol=1e-15)


@pytest.mark.parametrize("dtype", [np.float64, np.float32])
def test_reference_tracks_maneuver3(dtype):
    out = ref.simulate(0.05, dtype=dtype)
    x, u = out["x"], out["u"]
    assert x.shape == (51, 12) and u.shape == (50, 8) and x.dtype == dtype
    assert np.isfinite(x).all() and np.isfinite(u).all()
    pos_ref = np.stack([ref.maneuver3(t)[0][:3] for t in out["t"].astype(float)])
    # starts at rest while the reference moves at 0.4 m/s: error stays below 0.4 m/s * 0.05 s
    assert np.abs(x[:, :3] - pos_ref).max() < 0.02
    assert ((u[:, :4] >= 0) & (u[:, :4] <= ref.OMEGA_MAX)).all()
    # about hover speed, a little more to catch up with the moving reference
    assert 1.0 < u[:, :4].mean() / np.sqrt(9.81 / (4 * ref.K_F)) < 1.25


@pytest.mark.skipif(not CF_PYTHON.exists(),
                    reason="crazyflow venv missing: run benchmarks/setup_crazyflow.sh (CI does)")
def test_crazyflow_bench_tiny(tmp_path):
    out = tmp_path / "cf.json"
    subprocess.run([str(CF_PYTHON), str(BENCH / "crazyflow_bench.py"), "--batches", "2",
                    "--steps", "10", "--min-time", "0", "--json", str(out)],
                   check=True, cwd=tmp_path, timeout=600, capture_output=True)
    (rec,) = json.loads(out.read_text())
    assert rec["batch"] == 2 and rec["finite"] and rec["steps_per_s"] > 0
    assert {"compile_s", "devices", "note", "crazyflow_version"} <= rec.keys()
