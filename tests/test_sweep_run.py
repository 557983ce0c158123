"""Running a sweep into a folder: parts, manifest, metadata, atomic writes, the folder rules
(overwrite protection, resume), where a sweep file may write, shards, and a killed run
resumed to the same rows."""
import io as io_text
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
from sweep_files import ROOT, TINY, Counting, rows, write

from omnijax import sweep
from omnijax.sweep import io
from omnijax.sweep.schema import SweepError


def load(tmp_path, text=TINY, name="tiny.yaml"):
    path = write(tmp_path, text, name)
    return sweep.load(path), path


PROGRESS: dict = {}  # what the ``done`` sweep's progress bar wrote, and its stats


@pytest.fixture(scope="module")
def done(tmp_path_factory):
    """One finished tiny sweep: (sweep, source, folder, rows); its progress bar's text and
    ``stats`` in ``PROGRESS``."""
    tmp = tmp_path_factory.mktemp("done")
    sw, src = load(tmp)
    stream, stats = io_text.StringIO(), {}
    folder = sweep.run(sw, src, out=tmp / "out", progress=True, stream=stream, stats=stats)
    PROGRESS.update(text=stream.getvalue(), stats=stats)
    return sw, src, folder, rows(folder)


def test_the_run_says_what_it_compiled_and_how_long_it_took(done):
    """Issue 36, "visible": the bar says "compiling" while the first part waits for its program; the
    manifest and the stats record the programs built and the seconds compiling, waiting and flying."""
    _, _, folder, _ = done
    timing = json.loads((folder / "_sweep.json").read_text())["timing"]
    assert timing == PROGRESS["stats"]["timing"]
    assert timing["programs"] == 1  # both cells (none, mass) share one structure
    assert timing["compile_s"] > 0 and timing["flying_s"] > 0 and 0 < timing["waiting_s"] <= timing["compile_s"] + 1
    assert "compiling" in PROGRESS["text"] and "6/6" in PROGRESS["text"]


def test_parts_manifest_and_metadata(done):
    sw, src, folder, df = done
    assert sorted(p.name for p in (folder / "parts").iterdir()) == [
        f"c000{c}-0000{k}.parquet" for c in range(2) for k in range(3)]
    assert len(df) == 10 and df.groupby("cell_id").draw.apply(list).tolist() == [list(range(5))] * 2
    assert set(df.perturbation) == {"none", "mass(U(-0.1,0.1))"} and (df.status_name == "ok").all()
    assert (df[df.perturbation == "none"].m_plant == 1.0).all()
    assert df[df.perturbation != "none"].m_plant.between(0.9, 1.1).all() and df.m_plant.nunique() == 6
    man = json.loads((folder / "_sweep.json").read_text())
    import jax

    import omnijax

    assert man["hash"] == io.sweep_hash(sw) and man["sweep"] == sw and man["complete"] is True
    assert (man["omnijax_version"], man["jax_version"]) == (omnijax.__version__, jax.__version__)
    assert man["labels"] == man["label_columns"] == ["cell_id", "config", "controller", "maneuver", "perturbation"]
    assert man["categories"]["perturbation"] == ["none", "mass(U(-0.1,0.1))"]
    meta = io.part_metadata(folder / "parts" / "c0001-00002.parquet")
    assert meta["sweep_hash"] == man["hash"] and meta["sweep"] == sw and meta["version"] == omnijax.__version__
    assert meta["jax_version"] == jax.__version__ and meta["draws"] == [4, 5] and meta["cell"]["cell_id"] == "c0001"
    assert meta["devices"] == jax.local_device_count()
    assert meta["cell"]["perturbations"] == [{"kind": "mass", "magnitude": {"uniform": [-0.1, 0.1]}}]
    assert len(sweep.read(folder)) == len(sweep.read(folder / "parts")) == 10


def test_padded_last_part_has_the_same_rows(done):
    sw, src, folder, df = done
    shifted = sweep.run_part(sweep.cells(sw)[1], 3, 5, 2)  # draws 3, 4 in one batch; the part held 4 + padding
    stored = df[(df.cell_id == "c0001") & (df.draw >= 3)].reset_index(drop=True)
    plain = lambda d: d.astype({c: str for c in d.select_dtypes(["category", "object", "string"]).columns})  # noqa: E731
    pd.testing.assert_frame_equal(plain(shifted), plain(stored))


def test_a_deterministic_cell_flies_once(done, monkeypatch):
    """A cell without random perturbations flies its one draw once in a process: its later parts repeat
    that run (the same program on the same inputs), and give the rows each part flown alone gives."""
    from omnijax import engine, runner

    sw, src, folder, df = done
    cell = sweep.cells(sw)[0]  # perturbation none: every draw is the same run
    calls, real = [], runner.run_draws
    monkeypatch.setattr(runner, "run_draws", lambda *a, **k: calls.append(a[3]) or real(*a, **k))
    engine._last_run.clear()
    parts = [sweep.run_part(cell, s, min(s + 2, 5), 2) for s in (0, 2, 4)]
    assert [list(d) for d in calls] == [[0]]  # the first part's first draw, once
    engine._last_run.clear()
    alone = sweep.run_part(cell, 4, 5, 2)
    assert [list(d) for d in calls] == [[0], [4]]
    plain = lambda d: d.astype({c: str for c in d.select_dtypes(["category", "object", "string"]).columns})  # noqa: E731
    pd.testing.assert_frame_equal(plain(parts[2]), plain(alone))
    stored = df[df.cell_id == "c0000"].reset_index(drop=True)
    pd.testing.assert_frame_equal(plain(pd.concat(parts, ignore_index=True)), plain(stored))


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
    ref = cli("sweep", str(src), "--out", str(whole), "--quiet")  # uninterrupted (its program from the cache)
    again = cli("sweep", str(src), "--out", str(killed), "--quiet")
    out, err = again.communicate(timeout=240)
    assert again.returncode == 1 and "--resume" in err and "Traceback" not in err, err  # refused: a runtime failure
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
    assert len(io.harmonize(tmp_path)) == 1 and io.harmonize(tmp_path) == []
    df = pd.read_parquet(parts)
    assert list(df.columns) == ["cell_id", "draw", "x", "servo_gain_5"]
    assert df.servo_gain_5.isna().tolist() == [True, False] and df.x.tolist() == [1.0, 2.0]
    assert io.part_metadata(parts / "c0000-00000.parquet") == {"sweep_hash": "h"}  # metadata kept


def test_rows_types_units_and_nulls(done):
    """Labels are categoricals with the sweep's categories, units sit in the field metadata,
    'did not happen' is null (never inf), kappa is the float64 the file gave."""
    sw, src, folder, _ = done
    df = sweep.read(folder)
    assert df.perturbation.dtype == "category" and list(df.perturbation.cat.categories) == ["none", "mass(U(-0.1,0.1))"]
    assert df.status_name.dtype == "category" and "diverged" in df.status_name.cat.categories
    assert df.kappa.dtype == "float64" and (df.kappa == 1.0).all()
    assert df.attrs["labels"] == ["cell_id", "config", "controller", "maneuver", "perturbation"]
    part = folder / "parts" / "c0000-00000.parquet"
    units = io.units(part)
    assert units["rms_pos"] == "m" and units["rms_att_deg"] == "deg" and units["fail_time"] == "s"
    assert units["m_plant"] == "kg" and units["kappa"] == "1" and df.attrs["units"]["settling_time"] == "s"
    table = pq.read_table(part)
    assert table["fail_time"].null_count == len(table)  # every draw flew: no failure time
    plain = pd.read_parquet(folder)  # pandas >= 2.1 restores labels and units as attrs
    assert plain.perturbation.dtype == "category"
    if plain.attrs:
        assert plain.attrs["labels"] == df.attrs["labels"] and plain.attrs["units"]["rms_pos"] == "m"


def test_labels_carry_non_default_magnitudes():
    from omnijax.sweep import expand

    raw = {"name": "m", "grid": {"config": ["hedral"], "perturbations": [
        [], ["mass"], [{"kind": "mass", "magnitude": 0.05}], [{"kind": "mass", "magnitude": 0.1}],
        [{"kind": "mass", "magnitude": {"uniform": [0.0, 0.1]}}], [{"kind": "bldc_error", "sign": "positive"}],
        [{"kind": "servo_delay", "magnitude": 0.02, "transport_delay": 0.002}, "inertia"]]}}
    labels = [c["labels"]["perturbation"] for c in sweep.cells(sweep.check(raw))]
    assert labels == ["none", "mass", "mass", "mass(0.1)", "mass(U(0.0,0.1))", "bldc_error(sign=positive)",
                      "servo_delay(0.02,transport_delay=0.002)+inertia"]
    assert expand.perturbation_label([{"kind": "mass", "magnitude": {"normal": [0.0, 0.01]}}]) == "mass(N(0.0,0.01))"


def test_a_sweep_file_cannot_write_outside_the_working_directory(done, tmp_path, monkeypatch):
    sw, src, _, _ = done
    work = tmp_path / "work"
    (work / "results").mkdir(parents=True)
    outside = tmp_path / "elsewhere"
    outside.mkdir()
    (work / "results" / "link").symlink_to(outside, target_is_directory=True)
    monkeypatch.chdir(work)
    for output in ("../../elsewhere", str(outside / "x"), "results/link/x", "results/../../elsewhere"):
        with pytest.raises(SweepError, match=r"outside the working directory .*--out "):
            sweep.run({**sw, "output": output}, src, progress=False)
    assert list(outside.iterdir()) == [] and not (work / "results" / "x").exists()
    # inside (after resolving ..) is fine, and --out may point anywhere
    folder = sweep.run({**sw, "output": "results/../results/tiny"}, src, progress=False)
    assert folder == (work / "results" / "tiny").resolve() and len(rows(folder)) == 10
    assert len(rows(sweep.run(sw, src, out=outside / "x", progress=False))) == 10


def test_shards_fill_one_folder_with_the_rows_of_one_run(done, tmp_path):
    sw, src, folder, df = done
    out = tmp_path / "sharded"
    ex = Counting()
    for i in (3, 1, 2):  # any order, as a job array runs them
        sweep.run(sw, src, out=out, shard=(i, 3), executor=ex, progress=False)
        assert json.loads((out / "_sweep.json").read_text())["complete"] is (i == 2)
    assert sorted(ex.names) == sorted(p.name for p in (folder / "parts").iterdir())  # disjoint, and all
    assert len(ex.names) == len(set(ex.names)) == 6
    pd.testing.assert_frame_equal(rows(out), df)
    ex2 = Counting()
    sweep.run(sw, src, out=out, shard="2/3", executor=ex2, progress=False)  # a rerun of a shard: nothing left
    assert ex2.names == []
    with pytest.raises(SweepError, match="with a shard would remove the parts of the other shards"):
        sweep.run(sw, src, out=out, shard=(1, 3), force=True, progress=False)
    from omnijax.sweep.run import parse_shard, plan, shard_parts

    parts = plan(sw, sweep.cells(sw))
    for n in (1, 2, 4, 7):
        blocks = [shard_parts(parts, (i, n)) for i in range(1, n + 1)]
        assert [p for b in blocks for p in b] == parts
    for bad in ("0/3", "4/3", "1-3", "a/b"):
        with pytest.raises(SweepError, match="expected i/N with 1 <= i <= N"):
            parse_shard(bad)
