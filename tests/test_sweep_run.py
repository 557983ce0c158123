"""Running a sweep into a folder: parts, manifest, metadata, atomic writes, the folder rules
(overwrite protection, resume) and a killed run resumed to the same rows."""
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pandas as pd
import pyarrow.parquet as pq
import pytest

from omnijax import sweep
from omnijax.sweep import io
from omnijax.sweep.executors import LocalExecutor
from omnijax.sweep.schema import SweepError
from sweep_files import ROOT, TINY, rows, write

def load(tmp_path, text=TINY, name="tiny.yaml"):
    path = write(tmp_path, text, name)
    return sweep.load(path), path


class Counting(LocalExecutor):
    def __init__(self):
        super().__init__()
        self.names = []

    def map(self, parts):
        for p, df in super().map(parts):
            self.names.append(p.name)
            yield p, df


@pytest.fixture(scope="module")
def done(tmp_path_factory):
    """One finished tiny sweep: (sweep, source, folder, rows)."""
    tmp = tmp_path_factory.mktemp("done")
    sw, src = load(tmp)
    folder = sweep.run(sw, src, out=tmp / "out", progress=False)
    return sw, src, folder, rows(folder)


def test_parts_manifest_and_metadata(done):
    sw, src, folder, df = done
    assert sorted(p.name for p in (folder / "parts").iterdir()) == [
        f"c000{c}-0000{k}.parquet" for c in range(2) for k in range(3)]
    assert len(df) == 10 and df.groupby("cell_id").draw.apply(list).tolist() == [list(range(5))] * 2
    assert set(df.perturbation) == {"none", "mass"} and (df.status_name == "ok").all()
    assert (df[df.perturbation == "none"].m_plant == 1.0).all()
    assert df[df.perturbation == "mass"].m_plant.between(0.9, 1.1).all() and df.m_plant.nunique() == 6
    man = json.loads((folder / "_sweep.json").read_text())
    import jax

    import omnijax

    assert man["hash"] == io.sweep_hash(sw) and man["sweep"] == sw and man["complete"] is True
    assert (man["omnijax_version"], man["jax_version"]) == (omnijax.__version__, jax.__version__)
    assert man["label_columns"] == ["cell_id", "config", "controller", "maneuver", "perturbation"]
    meta = io.part_metadata(folder / "parts" / "c0001-00002.parquet")
    assert meta["sweep_hash"] == man["hash"] and meta["sweep"] == sw and meta["version"] == omnijax.__version__
    assert meta["jax_version"] == jax.__version__ and meta["draws"] == [4, 5] and meta["cell"]["cell_id"] == "c0001"
    assert meta["cell"]["perturbations"] == [{"kind": "mass", "magnitude": {"uniform": [-0.1, 0.1]}}]
    assert len(sweep.read(folder)) == len(sweep.read(folder / "parts")) == 10


def test_padded_last_part_has_the_same_rows(done):
    sw, src, folder, df = done
    shifted = sweep.run_part(sweep.cells(sw)[1], 3, 5, 2)  # draws 3, 4 in one batch; the part held 4 + padding
    pd.testing.assert_frame_equal(shifted, df[(df.cell_id == "c0001") & (df.draw >= 3)].reset_index(drop=True))


def test_same_sweep_needs_resume_or_force(done):
    sw, src, folder, df = done
    with pytest.raises(SweepError, match=r"already holds 6 of 6 parts of this sweep; pass --resume to continue it, "
                                         r"or --force to start over"):
        sweep.run(sw, src, out=folder, progress=False)
    ex = Counting()
    sweep.run(sw, src, out=folder, resume=True, executor=ex, progress=False)
    assert ex.names == []  # nothing left to run


def test_resume_runs_only_missing_parts(done, tmp_path):
    sw, src, folder, df = done
    out = tmp_path / "copy"
    sweep.run(sw, src, out=out, progress=False)
    for name in ("c0000-00001.parquet", "c0001-00002.parquet"):
        (out / "parts" / name).unlink()
    (out / "parts" / ".c0001-00000.parquet.999.tmp").write_bytes(b"half a file")
    ex = Counting()
    sweep.run(sw, src, out=out, resume=True, executor=ex, progress=False)
    assert ex.names == ["c0000-00001.parquet", "c0001-00002.parquet"]
    assert not list((out / "parts").glob(".*"))
    pd.testing.assert_frame_equal(rows(out), df)


def test_another_sweeps_folder_is_not_overwritten(done, tmp_path):
    sw, src, folder, df = done
    other, osrc = load(tmp_path, TINY.replace("draws: 5", "draws: 4"), "other.yaml")
    before = {p.name: p.stat().st_mtime_ns for p in (folder / "parts").iterdir()}
    for resume in (False, True):
        with pytest.raises(SweepError, match=r"holds the results of another sweep \('tiny', hash [0-9a-f]{16}; this "
                                             r"sweep's hash is [0-9a-f]{16}\); choose another --out, or pass --force"):
            sweep.run(other, osrc, out=folder, resume=resume, progress=False)
    assert {p.name: p.stat().st_mtime_ns for p in (folder / "parts").iterdir()} == before
    out = tmp_path / "forced"
    sweep.run(sw, src, out=out, progress=False)
    (out / "notes.txt").write_text("mine")
    sweep.run(other, osrc, out=out, force=True, progress=False)
    assert len(rows(out)) == 8 and (out / "notes.txt").read_text() == "mine"
    assert json.loads((out / "_sweep.json").read_text())["hash"] == io.sweep_hash(other)


def test_output_paths_are_checked_first(done, tmp_path):
    sw, src, _, _ = done
    afile = tmp_path / "afile"
    afile.write_text("x")
    with pytest.raises(SweepError, match="output exists and is not a folder"):
        sweep.run(sw, src, out=afile, progress=False)
    with pytest.raises(SweepError, match="cannot create the output folder: .* is a file"):
        sweep.run(sw, src, out=afile / "sub", progress=False)
    foreign = tmp_path / "foreign"
    foreign.mkdir()
    (foreign / "data.csv").write_text("1,2")
    with pytest.raises(SweepError, match="exists, is not empty and holds no omnijax sweep"):
        sweep.run(sw, src, out=foreign, progress=False)
    assert sorted(p.name for p in foreign.iterdir()) == ["data.csv"]
    with pytest.raises(SweepError, match="--resume and --force exclude each other"):
        sweep.run(sw, src, out=tmp_path / "new", resume=True, force=True, progress=False)
    assert not (tmp_path / "new").exists()


def test_atomic_write_leaves_old_file_or_nothing(tmp_path, monkeypatch):
    target = tmp_path / "t.parquet"
    df = pd.DataFrame({"a": [1, 2]})
    io.write_table(target, df, {"k": 1})
    assert io.part_metadata(target) == {"k": 1}

    def crash(table, where, **kw):
        Path(where).write_bytes(b"PAR1 partial")
        raise OSError("disk full")

    monkeypatch.setattr(pq, "write_table", crash)
    with pytest.raises(OSError, match="disk full"):
        io.write_table(target, pd.DataFrame({"a": [9]}))
    with pytest.raises(OSError, match="disk full"):
        io.write_table(tmp_path / "new.parquet", df)
    monkeypatch.undo()
    assert pd.read_parquet(target).a.tolist() == [1, 2]  # the old file, whole
    assert sorted(p.name for p in tmp_path.iterdir()) == ["t.parquet"]  # no temporaries, no new file


KILL = """\
name: killme
draws: 40
chunk: 2
sim: {duration: 2.0, dt: 2.0e-3, eval_start: 0.0}
grid:
  config: [hedral]
  perturbations: [[mass, bldc_error]]
"""


def cli(*args, **kw):
    return subprocess.Popen([sys.executable, "-m", "omnijax.cli", *args], cwd=ROOT, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, **kw)


def test_killed_sweep_resumes_to_the_same_rows(tmp_path):
    src = tmp_path / "kill.yaml"
    src.write_text(KILL)
    killed, whole = tmp_path / "killed", tmp_path / "whole"
    ref = cli("sweep", str(src), "--out", str(whole), "--quiet")
    proc = cli("sweep", str(src), "--out", str(killed), "--quiet")
    t0 = time.monotonic()
    while not list((killed / "parts").glob("*.parquet")) and proc.poll() is None:
        assert time.monotonic() - t0 < 240, "no part appeared"
        time.sleep(0.005)
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    assert proc.returncode == -signal.SIGKILL
    parts = io.part_files(killed)
    assert 1 <= len(parts) < 20, f"{len(parts)} parts before the kill"
    for p in parts:
        pq.read_table(p)  # every part written is whole
    again = cli("sweep", str(src), "--out", str(killed), "--quiet")
    out, err = again.communicate(timeout=240)
    assert again.returncode == 2 and "--resume" in err and "Traceback" not in err, err
    again = cli("sweep", str(src), "--out", str(killed), "--resume", "--quiet")
    out, err = again.communicate(timeout=240)
    assert again.returncode == 0, err
    assert ref.wait(timeout=240) == 0, ref.stderr.read()
    assert len(io.part_files(killed)) == 20 and not list((killed / "parts").glob(".*"))
    pd.testing.assert_frame_equal(rows(killed), rows(whole))
    assert len(rows(whole)) == 40


def test_parts_get_one_schema(tmp_path):
    """Cells of different airframes have different columns (Tilt-Hedral's servo_gain_5..8);
    after harmonize a plain read of parts/ sees them all, null where absent."""
    parts = tmp_path / "parts"
    parts.mkdir()
    io.write_table(parts / "c0000-00000.parquet", pd.DataFrame({"cell_id": ["c0000"], "draw": [0], "x": [1.0]}),
                   {"sweep_hash": "h"})
    io.write_table(parts / "c0001-00000.parquet",
                   pd.DataFrame({"cell_id": ["c0001"], "draw": [0], "x": [2.0], "servo_gain_5": [1.5]}))
    assert io.harmonize(tmp_path) == 1 and io.harmonize(tmp_path) == 0
    df = pd.read_parquet(parts)
    assert list(df.columns) == ["cell_id", "draw", "x", "servo_gain_5"]
    assert df.servo_gain_5.isna().tolist() == [True, False] and df.x.tolist() == [1.0, 2.0]
    assert io.part_metadata(parts / "c0000-00000.parquet") == {"sweep_hash": "h"}  # metadata kept
