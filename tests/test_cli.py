"""The omnijax command line: validate, sweep, report, simulate; errors are one line, exit 2."""
import os
import shutil
import subprocess
import sys
import types

import numpy as np
import pandas as pd
import pytest

from omnijax import cli, report
from sweep_files import ROOT, TINY, write

TINY = TINY.replace("name: tiny", "name: tiny-cli\ndescription: Two cells of a tiny sweep.")


def tiny(tmp_path, text=TINY):
    return write(tmp_path, text)


def one_error_line(capsys, argv) -> str:
    assert cli.main(argv) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith("omnijax: error: ") and "Traceback" not in err, err
    return err


SHIPPED = {"quick": "8 cells x 64 draws = 512 draws", "maneuvers": "4 cells x 1 draws = 4 draws",
           "paper_npcf": "12 cells x 1 draws = 12 draws", "paper_uif": "36 cells x 256 draws = 9216 draws",
           "montecarlo": "2 cells x 4096 draws = 8192 draws"}


@pytest.mark.parametrize("name", sorted(SHIPPED))
def test_shipped_sweeps_validate(capsys, name):
    assert cli.main(["validate", str(ROOT / "sweeps" / f"{name}.yaml")]) == 0
    out = capsys.readouterr().out
    assert SHIPPED[name] in out and "c0001" in out
    assert "share the same labels" not in out  # every cell is told apart by its labels (kappa too)


def test_validate_errors(tmp_path, capsys):
    err = one_error_line(capsys, ["validate", tiny(tmp_path, TINY + "colour: blue\n")])
    assert "tiny.yaml: colour: unknown key; expected one of" in err
    assert "No such file" in one_error_line(capsys, ["validate", str(tmp_path / "missing.yaml")])
    err = one_error_line(capsys, ["validate", tiny(tmp_path, "name: x\ngrid: !!python/object/apply:os.system [ls]\n")])
    assert "is not allowed" in err


def test_sweep_then_report_from_parquet_alone(tmp_path, capsys):
    out = tmp_path / "res"
    assert cli.main(["sweep", tiny(tmp_path), "--out", str(out)]) == 0
    cap = capsys.readouterr()
    assert "6/6 parts 100.0%" in cap.err and "ETA" in cap.err
    assert "| c0001 | hedral | smc | m3 | mass | 5 | 5 | 0 | 0 | 0 |" in cap.out
    (out / "_report.md").unlink()
    shutil.rmtree(out / "_figures")
    (out / "_table.parquet").unlink()
    assert cli.main(["report", str(out)]) == 0
    md = capsys.readouterr().out
    assert md.strip() == (out / "_report.md").read_text().strip()
    assert "Two cells of a tiny sweep." in md and "10 rows, 2 cells" in md
    assert (out / "_figures" / "rms_pos.png").stat().st_size > 1000
    # the printed numbers are the rows' own quantiles
    df = pd.read_parquet(out / "parts")
    whole = pd.read_parquet(out)  # the folder itself: exactly the rows (side files start with '_')
    assert len(whole) == len(df) == 10 and set(whole.columns) == set(df.columns)
    table = pd.read_parquet(out / "_table.parquet")
    for cell, grp in df.groupby("cell_id"):
        row = table[table.cell_id == cell].iloc[0]
        for m in ("rms_pos", "rms_att_deg", "npcf"):
            np.testing.assert_allclose(row[f"{m}_median"], grp[m].median(), rtol=1e-6)
            np.testing.assert_allclose(row[f"{m}_p95"], grp[m].quantile(0.95), rtol=1e-6)
            assert f"{row[f'{m}_median']:.4g}" in md
        assert row["draws"] == row["ok"] == 5
    assert table.groupby("perturbation").size().to_dict() == {"mass": 1, "none": 1}


def test_sweep_refusals_are_one_line(tmp_path, capsys):
    out = tmp_path / "res"
    assert cli.main(["sweep", tiny(tmp_path), "--out", str(out), "--quiet"]) == 0
    capsys.readouterr()
    assert "pass --resume to continue it, or --force" in one_error_line(capsys, ["sweep", tiny(tmp_path), "--out",
                                                                                  str(out)])
    other = tiny(tmp_path, TINY.replace("draws: 5", "draws: 3"))
    assert "holds the results of another sweep" in one_error_line(capsys, ["sweep", other, "--out", str(out)])
    assert "no results" in one_error_line(capsys, ["report", str(tmp_path)])
    with pytest.raises(SystemExit) as exc:
        cli.main(["sweep", other, "--resume", "--force"])
    assert exc.value.code == 2


def test_report_tables_and_hooks(tmp_path):
    assert set(report.TABLES) == {"metrics", "npcf", "uif"}
    md = report.to_markdown(pd.DataFrame({"a": ["x|y"], "b": [0.000123456], "c": [float("nan")]}))
    assert md.splitlines() == ["| a | b | c |", "|:---|---:|---:|", "| x\\|y | 0.0001235 | – |"]


def test_uif_table_of_a_bisect_sweep(tmp_path, capsys):
    pytest.importorskip("omnijax.bisect")
    text = TINY.replace("draws: 5", "draws: 2\nmode: bisect\nbisect: {kappa_lo: 0.1, kappa_hi: 10.0, scan_points: 2, "
                        "iterations: 2}\npass: {settle_by: null}")
    out = tmp_path / "res"
    assert cli.main(["sweep", tiny(tmp_path, text), "--out", str(out), "--quiet"]) == 0
    capsys.readouterr()
    df = pd.read_parquet(out / "parts")
    assert len(df) == 4 and {"kappa_star", "unreachable"} <= set(df.columns)
    assert cli.main(["report", str(out)]) == 0
    md = capsys.readouterr().out
    assert "uif table" in md and "uif_median" in md and (out / "_figures" / "uif.png").exists()
    table = pd.read_parquet(out / "_table.parquet")
    assert set(table.perturbation) == {"none", "mass"}
    nominal = table[table.perturbation == "none"].iloc[0]
    assert nominal.kappa_o == pytest.approx(df[df.perturbation == "none"].kappa_star.median())


def test_npcf_table_and_wrong_table(tmp_path, capsys):
    pytest.importorskip("omnijax.power")
    text = TINY.replace("draws: 5", "draws: 2") + "  params: [{e: 0.0}, {e: 0.05}]\n"
    out = tmp_path / "res"
    assert cli.main(["sweep", tiny(tmp_path, text), "--out", str(out), "--quiet"]) == 0
    capsys.readouterr()
    assert cli.main(["report", str(out), "--table", "npcf"]) == 0
    md = capsys.readouterr().out
    assert "npcf table" in md and "NPCF, maneuver 3:" in md
    assert "the uif table needs a sweep of mode bisect (this one is simulate)" in one_error_line(
        capsys, ["report", str(out), "--table", "uif"])


def test_simulate_is_delegated(monkeypatch):
    seen = []
    fake = types.ModuleType("omnijax.simulate")
    fake.main = lambda argv: seen.append(argv) or 0
    monkeypatch.setitem(sys.modules, "omnijax.simulate", fake)
    import omnijax

    monkeypatch.setattr(omnijax, "simulate", fake, raising=False)
    assert cli.main(["simulate", "--config", "hedral", "-h"]) == 0
    assert seen == [["--config", "hedral", "-h"]]


def test_console_script_sets_host_devices(tmp_path):
    exe = shutil.which("omnijax")
    if exe is None:
        pytest.skip("omnijax is not installed (pip install -e .)")
    env = {k: v for k, v in os.environ.items() if k != "XLA_FLAGS"}
    res = subprocess.run([exe, "validate", str(ROOT / "sweeps" / "quick.yaml")], capture_output=True, text=True,
                         env=env, timeout=120)
    assert res.returncode == 0 and "512 draws" in res.stdout, res.stderr
    code = ("from omnijax.sweep.executors import host_device_flags; host_device_flags()  # cli.main's first step\n"
            "import jax, os; print(jax.local_device_count(), os.cpu_count())")
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, timeout=120)
    n, cpus = res.stdout.split()
    assert n == cpus, res.stderr
