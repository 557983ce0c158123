"""Faults tried on purpose: a full disk and a read-only folder while a sweep writes (a clear error,
the finished parts kept, a resume completes the same rows), and parts damaged on disk (found by
their checksums in the manifest, flown again on resume, never merged)."""
import errno
import io as textio
import json
import os
import shutil

import pandas as pd
import pyarrow.parquet as pq
import pytest
from sweep_files import Counting, rows, write

from omnijax import cli, sweep
from omnijax.sweep import io
from omnijax.sweep.schema import SweepError

ALL = [f"c000{c}-0000{k}.parquet" for c in range(2) for k in range(3)]


@pytest.fixture(scope="module")
def done(tmp_path_factory):
    """One finished tiny sweep: (sweep, source, folder, rows)."""
    tmp = tmp_path_factory.mktemp("done")
    src = write(tmp)
    sw = sweep.load(src)
    folder = sweep.run(sw, src, out=tmp / "out", progress=False)
    return sw, src, folder, rows(folder)


def manifest(folder):
    return json.loads((folder / io.MANIFEST).read_text())


def assert_recorded(folder):
    """Every part's sha256 is in the manifest, and nothing else is."""
    sums = manifest(folder)["checksums"]
    assert sums == {p.name: io.checksum(p) for p in io.part_files(folder)}


def test_the_manifest_records_every_parts_checksum(done):
    sw, src, folder, df = done
    assert sorted(manifest(folder)["checksums"]) == ALL
    assert_recorded(folder)


def test_a_full_disk_is_a_clear_error_and_keeps_the_finished_parts(done, tmp_path, monkeypatch, capsys):
    sw, src, _, df = done
    out = tmp_path / "full"
    real, calls = pq.write_table, []

    def full_after_two(table, where, **kw):  # the third part fills the disk half-way through
        calls.append(where)
        if len(calls) == 3:
            with open(where, "wb") as fh:
                fh.write(b"PAR1 half a part")
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
        return real(table, where, **kw)

    monkeypatch.setattr(pq, "write_table", full_after_two)
    assert cli.main(["sweep", src, "--out", str(out), "--quiet"]) == 1
    err = capsys.readouterr().err.strip()
    assert "\n" not in err and "Traceback" not in err, err
    assert f"{out}: cannot write the part {ALL[2]}: No space left on device; the 2 of 6 parts written are kept" in err
    assert "run again with --resume" in err
    assert [p.name for p in io.part_files(out)] == ALL[:2] and not list((out / "parts").glob(".*"))
    assert_recorded(out)
    monkeypatch.undo()
    ex = Counting()
    sweep.run(sw, src, out=out, resume=True, executor=ex, progress=False)
    assert ex.names == ALL[2:]
    pd.testing.assert_frame_equal(rows(out), df)
    assert manifest(out)["complete"] is True
    assert_recorded(out)


@pytest.mark.parametrize("code", [errno.EROFS, errno.EACCES])
def test_a_read_only_folder_is_a_clear_error_and_keeps_the_parts(done, tmp_path, monkeypatch, code):
    """A resume into a folder that became read-only (a read-only mount, or permissions): the
    manifest cannot be written; nothing is removed."""
    sw, src, folder, df = done
    out = tmp_path / "ro"
    shutil.copytree(folder, out)
    for name in ALL[3:]:
        (out / "parts" / name).unlink()
    before = {p.name: p.read_bytes() for p in io.part_files(out)}

    def refuse(path, write):
        raise OSError(code, os.strerror(code), str(path))

    monkeypatch.setattr(io, "atomic_write", refuse)
    with pytest.raises(SweepError) as info:
        sweep.run(sw, src, out=out, resume=True, executor=Counting(), progress=False)
    assert str(info.value) == (f"{out}: cannot write the manifest: {os.strerror(code)}; the 3 of 6 parts written are "
                               "kept: make room (or make the folder writable) and run again with --resume")
    assert {p.name: p.read_bytes() for p in io.part_files(out)} == before


@pytest.mark.skipif(os.geteuid() == 0, reason="root writes into read-only folders")
def test_a_chmod_read_only_folder_is_a_clear_error(done, tmp_path):
    sw, src, folder, df = done
    out = tmp_path / "ro"
    shutil.copytree(folder, out)
    (out / "parts" / ALL[5]).unlink()
    for d in (out / "parts", out):
        d.chmod(0o555)
    try:
        with pytest.raises(SweepError, match=r"cannot write the manifest: Permission denied; the 5 of 6 parts"):
            sweep.run(sw, src, out=out, resume=True, progress=False)
        assert [p.name for p in io.part_files(out)] == ALL[:5]
    finally:
        for d in (out, out / "parts"):
            d.chmod(0o755)


def test_damaged_parts_are_found_and_flown_again_on_resume(done, tmp_path):
    sw, src, folder, df = done
    out = tmp_path / "damaged"
    shutil.copytree(folder, out)
    parts = out / "parts"
    flipped = bytearray((parts / ALL[4]).read_bytes())
    flipped[len(flipped) // 2] ^= 0xFF  # one byte in the middle (a data page)
    (parts / ALL[4]).write_bytes(bytes(flipped))
    whole = (parts / ALL[2]).read_bytes()
    (parts / ALL[2]).write_bytes(whole[: len(whole) // 2])  # truncated
    # a run killed between writing a part and recording it: unrecorded parts are read whole instead
    man = manifest(out)
    for name in (ALL[0], ALL[5]):
        del man["checksums"][name]
    (out / io.MANIFEST).write_text(json.dumps(man))
    half = (parts / ALL[5]).read_bytes()
    (parts / ALL[5]).write_bytes(half[: len(half) - 100])  # unrecorded and truncated: no footer
    with pytest.raises(SweepError, match="pass --resume"):  # never merged silently
        sweep.run(sw, src, out=out, progress=False)
    ex, log = Counting(), textio.StringIO()
    sweep.run(sw, src, out=out, resume=True, executor=ex, progress=False, stream=log)
    assert ex.names == [ALL[2], ALL[4], ALL[5]]  # the unrecorded whole part ALL[0] is kept
    text = log.getvalue()
    for name in (ALL[2], ALL[4]):
        assert f"{parts / name}: its sha256 differs from the one in the manifest; removed, flown again" in text
    assert f"{parts / ALL[5]}: it cannot be read (" in text and ALL[0] not in text
    pd.testing.assert_frame_equal(rows(out), df)
    assert manifest(out)["complete"] is True
    assert_recorded(out)


def test_a_part_of_another_cell_or_draws_is_not_kept(done, tmp_path):
    """An unrecorded part is checked for its cell, draws and number of rows, not only for being readable."""
    sw, src, folder, df = done
    part = folder / "parts" / ALL[1]
    assert io.check_part(part, None, "c0000", (2, 4)) is None
    assert io.check_part(part, None, "c0001", (2, 4)) == (
        "it holds (cell, draws, rows) ('c0000', (2, 4), 2), expected ('c0001', (2, 4), 2)")
    assert io.check_part(part, io.checksum(part), "c0001", (0, 0)) is None  # a recorded sha256 is the check


def test_checksums_are_recorded_in_batches(done, tmp_path, monkeypatch):
    """The manifest is rewritten at most every RECORD_EVERY_S, not once per part; what a batch
    holds is written when the run ends."""
    import importlib

    run_module = importlib.import_module("omnijax.sweep.run")  # omnijax.sweep.run is also the function
    sw, src, folder, df = done
    out = tmp_path / "batched"
    shutil.copytree(folder, out)
    for name in ALL[3:]:
        (out / "parts" / name).unlink()
    calls, real = [], io.update_manifest
    monkeypatch.setattr(io, "update_manifest", lambda f, man, add=None, **kw: calls.append(sorted(add or {}))
                        or real(f, man, add, **kw))
    monkeypatch.setattr(run_module, "RECORD_EVERY_S", 1e9)
    sweep.run(sw, src, out=out, resume=True, progress=False)
    assert calls == [[], ALL[3:], []]  # the start, the three new parts at once, the finished folder
    assert_recorded(out)
    pd.testing.assert_frame_equal(rows(out), df)
