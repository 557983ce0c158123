"""The omnijax command line: validate, sweep, report, simulate (and the replay of a row),
schema; exit codes 0/1/2/130, --version, --json, --set, --shard, completion; errors are one line."""
import json
import os
import re
import shutil
import subprocess
import sys

import numpy as np
import pandas as pd
import pytest
from sweep_files import ROOT, TINY, write

from omnijax import cli, report

TINY = TINY.replace("name: tiny", "name: tiny-cli\ndescription: Two cells of a tiny sweep.")
MASS = "mass(U(-0.1,0.1))"


def tiny(tmp_path, text=TINY):
    return write(tmp_path, text)


def one_error_line(capsys, argv, code=1) -> str:
    assert cli.main(argv) == code
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith("omnijax: error: ") and "Traceback" not in err, err
    return err


SHIPPED = {"quick": "8 cells x 64 draws = 512 draws", "maneuvers": "4 cells x 1 draws = 4 draws",
           "paper_npcf": "12 cells x 1 draws = 12 draws", "paper_uif": "36 cells x 256 draws = 9216 draws",
           "montecarlo": "2 cells x 4096 draws = 8192 draws", "sensitivity": "1 cells x 14336 draws = 14336 draws",
           "gyroscopic_lags": "9 cells x 1 draws = 9 draws", "falsify": "1 cells x 5120 draws = 5120 draws",
           "tune": "2 cells x 23552 draws = 47104 draws"}


@pytest.mark.parametrize("name", sorted(SHIPPED))
def test_shipped_sweeps_validate(capsys, name):
    assert cli.main(["validate", str(ROOT / "sweeps" / f"{name}.yaml")]) == 0
    out, err = capsys.readouterr()
    assert SHIPPED[name] in out and ("c0001" in out or name in ("sensitivity", "falsify"))  # they have one cell
    # the sweeps that measure the gyroscopic reaction on instantaneous actuators warn (sensitivity's factors
    # range from no lag); the showcase flies real actuator bandwidths and does not
    assert ("omnijax: warning:" in err) == (name in ("paper_uif", "gyroscopic_lags", "sensitivity")), err
    assert "share the same labels" not in out  # every cell is told apart by its labels (kappa too)


def test_validate_errors_and_exit_codes(tmp_path, capsys):
    err = one_error_line(capsys, ["validate", tiny(tmp_path, TINY + "colour: blue\n")])
    assert "tiny.yaml: colour: unknown key; expected one of" in err
    assert "No such file" in one_error_line(capsys, ["validate", str(tmp_path / "missing.yaml")])
    err = one_error_line(capsys, ["validate", tiny(tmp_path, "name: x\ngrid: !!python/object/apply:os.system [ls]\n")])
    assert "is not allowed" in err
    # usage errors exit 2: argparse's own, and malformed --set / --shard values
    with pytest.raises(SystemExit) as exc:
        cli.main(["validate"])
    assert exc.value.code == 2
    capsys.readouterr()
    assert "expected KEY=VALUE" in one_error_line(capsys, ["validate", tiny(tmp_path), "--set", "draws"], code=2)
    assert "--shard: expected i/N" in one_error_line(capsys, ["sweep", tiny(tmp_path), "--shard", "0/2"], code=2)
    # an override that the schema refuses is a failed command (1), named like a file error
    err = one_error_line(capsys, ["validate", tiny(tmp_path), "--set", "sim.duration=-1"])
    assert "(overrides: sim.duration=-1): sim.duration: expected a number > 0, got -1" in err


def test_version_json_and_set(tmp_path, capsys):
    with pytest.raises(SystemExit) as exc:
        cli.main(["--version"])
    assert exc.value.code == 0
    import jax

    import omnijax

    assert capsys.readouterr().out.startswith(f"omnijax {omnijax.__version__} (jax {jax.__version__}, Python ")
    assert cli.main(["validate", tiny(tmp_path), "--set", "draws=3", "--set", "grid.config=[hedral, tilt]",
                     "--json"]) == 0
    info = json.loads(capsys.readouterr().out)
    assert info["ok"] is True and info["cells"] == 4 and info["draws"] == 3 and info["parts"] == 8
    assert info["sweep"]["grid"]["config"] == ["hedral", "tilt"]
    assert cli.main(["validate", tiny(tmp_path, TINY + "colour: blue\n"), "--json"]) == 1
    cap = capsys.readouterr()
    assert json.loads(cap.out) == {"ok": False, "error": cap.err.strip()[len("omnijax: error: "):], "exit": 1}


def test_interrupt_exits_130(tmp_path, capsys, monkeypatch):
    def interrupted(*a, **k):
        raise KeyboardInterrupt

    import omnijax.sweep.run  # noqa: F401  (the module; the package re-exports its function as sweep.run)

    monkeypatch.setattr(sys.modules["omnijax.sweep.run"], "run", interrupted)
    err = one_error_line(capsys, ["sweep", tiny(tmp_path), "--out", str(tmp_path / "r")], code=130)
    assert "interrupted; the parts written so far are kept (continue with --resume)" in err


def test_sweep_then_report_from_parquet_alone(tmp_path, capsys):
    out = tmp_path / "res"
    assert cli.main(["sweep", tiny(tmp_path), "--out", str(out)]) == 0
    cap = capsys.readouterr()
    assert "6/6" in cap.err and "part" in cap.err  # the progress bar (tqdm)
    assert f"| c0001 | hedral | smc | m3 | {MASS} | 5 | 5 | 0 | 0 | 0 | 0 |" in cap.out
    (out / "_report.md").unlink()
    shutil.rmtree(out / "_figures")
    (out / "_table.parquet").unlink()
    assert cli.main(["report", str(out)]) == 0
    md = capsys.readouterr().out
    assert md.strip() == (out / "_report.md").read_text().strip()
    assert "Two cells of a tiny sweep." in md and "10 rows, 2 cells" in md
    for fig in ("failure_rate.png", "rms_pos_ecdf.png"):
        assert (out / "_figures" / fig).stat().st_size > 1000 and f"_figures/{fig}" in md
    # the printed numbers are the rows' own quantiles
    df = pd.read_parquet(out / "parts")
    whole = pd.read_parquet(out)  # the folder itself: exactly the rows (side files start with '_')
    assert len(whole) == len(df) == 10 and set(whole.columns) == set(df.columns)
    table = pd.read_parquet(out / "_table.parquet")
    for cell, grp in df.groupby("cell_id", observed=True):
        row = table[table.cell_id == cell].iloc[0]
        for m in ("rms_pos", "rms_att_deg", "npcf"):
            np.testing.assert_allclose(row[f"{m}_median"], grp[m].median(), rtol=1e-6)
            np.testing.assert_allclose(row[f"{m}_p95"], grp[m].quantile(0.95), rtol=1e-6)
            assert f"{row[f'{m}_median']:.4g}" in md
        assert row["draws"] == row["ok"] == 5 and row["failed_frac"] == 0
    assert table.groupby("perturbation", observed=True).size().to_dict() == {MASS: 1, "none": 1}
    assert cli.main(["report", str(out), "--json", "--no-figures"]) == 0
    info = json.loads(capsys.readouterr().out)
    assert [r["perturbation"] for r in info["table"]] == ["none", MASS]


def test_sweep_json_and_shards(tmp_path, capsys):
    out = tmp_path / "sharded"
    assert cli.main(["sweep", tiny(tmp_path), "--out", str(out), "--shard", "2/2", "--quiet", "--json"]) == 0
    first = json.loads(capsys.readouterr().out)
    assert first["complete"] is False and first["parts_run"] == 3 and first["parts_total"] == 6
    assert first["shard"] == "2/2" and "table" not in first
    assert cli.main(["sweep", tiny(tmp_path), "--out", str(out), "--shard", "1/2", "--json"]) == 0
    cap = capsys.readouterr()
    last = json.loads(cap.out)
    assert last["complete"] is True and last["parts_run"] == 3 and last["parts_present"] == 6
    assert last["rows"] == 10 and last["cells"] == 2 and last["status"]["ok"] == 10
    assert [r["perturbation"] for r in last["table"]] == ["none", MASS] and (out / "_report.md").exists()
    whole = tmp_path / "whole"
    assert cli.main(["sweep", tiny(tmp_path), "--out", str(whole), "--quiet"]) == 0
    capsys.readouterr()
    from sweep_files import rows

    pd.testing.assert_frame_equal(rows(out), rows(whole))  # two shards = one unsharded run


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
    capsys.readouterr()
    escaping = tiny(tmp_path, TINY + "output: ../../outside\n")
    err = one_error_line(capsys, ["sweep", escaping])
    assert "outside the working directory" in err and "--out " in err


def test_report_tables_and_hooks(tmp_path):
    assert {"metrics", "npcf", "uif"} <= set(report.TABLES)
    md = report.to_markdown(pd.DataFrame({"a": ["x|y"], "b": [0.000123456], "c": [float("nan")]}))
    assert md.splitlines() == ["| a | b | c |", "|:---|---:|---:|", "| x\\|y | 0.0001235 | – |"]


def test_uif_table_of_a_bisect_sweep(tmp_path, capsys):
    pytest.importorskip("omnijax.bisect")
    text = TINY.replace("draws: 5", "draws: 2\nmode: bisect\nbisect: {kappa_hi: 10.0, scan_points: 2, iterations: 2, "
                        "criterion_draws: 0, holdout: false}")
    out = tmp_path / "res"
    assert cli.main(["sweep", tiny(tmp_path, text), "--out", str(out), "--quiet"]) == 0
    capsys.readouterr()
    df = pd.read_parquet(out / "parts")
    assert len(df) == 4 and {"kappa_star", "unreachable"} <= set(df.columns)
    assert cli.main(["report", str(out)]) == 0
    md = capsys.readouterr().out
    assert "uif table" in md and "uif_median" in md and (out / "_figures" / "uif.png").exists()
    table = pd.read_parquet(out / "_table.parquet")
    assert set(table.perturbation) == {"none", MASS}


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


FAILING = """\
name: failing
draws: 6
chunk: 2
sim: {duration: 0.5, dt: 2.0e-3, eval_start: 0.0}
grid:
  config: [hedral]
  perturbations: [[{kind: bldc_error, magnitude: {uniform: [0.1, 0.2]}}]]
"""


def test_replay_reflies_a_failed_and_an_ok_row(tmp_path, capsys):
    """omnijax simulate --from DIR --cell ID --draw N: the row's metrics to 1e-6 relative (here
    bit for bit), with its time series and figures; a failed and an ok draw."""
    res = tmp_path / "failing"
    assert cli.main(["sweep", tiny(tmp_path, FAILING), "--out", str(res), "--quiet"]) == 0
    capsys.readouterr()
    df = pd.read_parquet(res)
    failed = df[df.status_name != "ok"].draw.tolist()
    ok = df[df.status_name == "ok"].draw.tolist()
    assert failed and ok, df.status_name.tolist()
    for draw in (failed[0], ok[-1]):
        assert cli.main(["simulate", "--from", str(res), "--cell", "c0000", "--draw", str(draw), "--json"]) == 0
        info = json.loads(capsys.readouterr().out)
        row = df[df.draw == draw].iloc[0]
        folder = res / "_replay" / f"c0000-{draw:05d}"
        assert info["folder"] == str(folder) and info["replay"]["max_rel_diff"] <= 1e-6
        m = json.loads((folder / "metrics.json").read_text())["metrics"]
        for col in ("status", "rms_pos", "max_pos", "rms_att_deg", "settling_time", "pcf", "npcf", "fail_time",
                    "chatter_omega", "sat_omega_frac"):
            want = row[col]
            if pd.isna(want):
                assert m[col] is None, col
            else:
                np.testing.assert_allclose(m[col], want, rtol=1e-6, err_msg=col)
        ts = pd.read_parquet(folder / "timeseries.parquet")
        assert len(ts) == 250 and {"t", "X", "X_ref", "omega_1_applied"} <= set(ts.columns)
        assert (folder / "tracking.png").stat().st_size > 1000 and (folder / "inputs.png").stat().st_size > 1000
    assert len(pd.read_parquet(res)) == 6  # the replays beside the rows are not rows
    err = one_error_line(capsys, ["simulate", "--from", str(res), "--cell", "c0000", "--draw", "99"])
    assert "cell c0000 has draws 0..5, not draw 99" in err
    assert "--from needs --cell ID and --draw N" in one_error_line(capsys, ["simulate", "--from", str(res)], code=2)


def test_simulate_one_flight_with_magnitudes_and_set(tmp_path, capsys):
    out = tmp_path / "one"
    assert cli.main(["simulate", "--duration", "0.5", "--eval-start", "0", "--perturbation", "mass=0.1",
                     "--perturbation",
                     "{kind: bldc_error, magnitude: 0.05, sign: positive}", "--param", "e=0.04",
                     "--set", "sim.dt=0.002", "--out", str(out), "--json",
                     "--no-figures"]) == 0
    info = json.loads(capsys.readouterr().out)
    assert info["sampled"]["m_plant"] == pytest.approx(1.1) and info["sampled"]["bldc_gain_1"] == pytest.approx(1.05)
    assert info["cell"]["params"] == {"e": 0.04} and info["cell"]["sim"]["dt"] == 0.002
    assert info["labels"]["perturbation"] == "mass(0.1)+bldc_error(0.05,sign=positive)"
    assert len(pd.read_parquet(out / "timeseries.parquet")) == 250
    err = one_error_line(capsys, ["simulate", "--perturbation", "wind", "--out", str(out)])
    assert "unknown perturbation kind 'wind'" in err


def test_schema_checks_the_shipped_sweeps(capsys):
    jsonschema = pytest.importorskip("jsonschema")
    import yaml

    assert cli.main(["schema"]) == 0
    schema = json.loads(capsys.readouterr().out)
    jsonschema.Draft202012Validator.check_schema(schema)
    validator = jsonschema.Draft202012Validator(schema)
    for path in sorted((ROOT / "sweeps").glob("*.yaml")):
        raw = yaml.safe_load(path.read_text())
        errors = [e.message for e in validator.iter_errors(raw) if not e.absolute_path or e.absolute_path[0] not in
                  ("pass", "bisect", "sensitivity")]  # sections of the search modes: checked by omnijax validate
        assert not errors, f"{path.name}: {errors}"
    bad = list(validator.iter_errors({"name": "x", "grid": {"config": ["hedrall"]}, "colour": 1}))
    assert len(bad) == 2


def test_completion(tmp_path):
    """argcomplete completes the subcommands (what `register-python-argcomplete omnijax` uses)."""
    pytest.importorskip("argcomplete")
    out = tmp_path / "completions"
    env = {**os.environ, "_ARGCOMPLETE": "1", "COMP_LINE": "omnijax s", "COMP_POINT": "9", "_ARGCOMPLETE_IFS": "\n",
           "_ARGCOMPLETE_STDOUT_FILENAME": str(out)}
    res = subprocess.run([sys.executable, "-m", "omnijax.cli"], env=env, capture_output=True, text=True, timeout=120)
    assert res.returncode == 0, res.stderr
    assert set(out.read_text().split()) == {"sweep", "simulate", "schema"}


def test_console_script_sets_host_devices(tmp_path):
    exe = shutil.which("omnijax")
    if exe is None:
        pytest.skip("omnijax is not installed (pip install -e .)")
    from omnijax.sweep.executors import usable_cpus

    env = {k: v for k, v in os.environ.items() if k != "XLA_FLAGS"}
    res = subprocess.run([exe, "validate", str(ROOT / "sweeps" / "quick.yaml")], capture_output=True, text=True,
                         env=env, timeout=120)
    assert res.returncode == 0 and "512 draws" in res.stdout, res.stderr
    code = ("from omnijax.sweep.executors import host_device_flags; host_device_flags()  # cli.main's first step\n"
            "import jax; print(jax.local_device_count())")
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, timeout=120)
    assert int(res.stdout) == usable_cpus(), res.stderr


def test_usable_cpus_follow_affinity(monkeypatch):
    from omnijax.sweep import executors

    monkeypatch.setattr(os, "sched_getaffinity", lambda pid: {0, 1, 2, 3, 4, 5})
    monkeypatch.setattr(executors, "_cgroup_cpus", lambda: None)
    assert executors.usable_cpus() == 6
    monkeypatch.setattr(executors, "_cgroup_cpus", lambda: 2.5)  # a cgroup quota of 2.5 CPUs
    assert executors.usable_cpus() == 3


def test_readme_commands_are_what_ci_runs():
    readme = (ROOT / "README.md").read_text()
    block = re.search(r"## Two commands.*?```bash\n(.*?)```", readme, re.S).group(1)
    commands = [line for line in block.splitlines() if line and not line.startswith("#")]
    venv = "python3 -m venv .venv && . .venv/bin/activate && "
    assert len(commands) == 2 and all(c.startswith(venv) for c in commands)
    assert "pip install -e . && omnijax sweep sweeps/quick.yaml" in commands[0]
    assert "pip install -e '.[test]' && ruff check . && python -m pytest -q" in commands[1]
    ci = (ROOT / ".ci" / "run").read_text().splitlines()
    for c in commands:
        assert c in ci, f".ci/run does not run the README's command {c!r}"
    assert "crazyflow" not in commands[1]


def test_the_console_script_exits_with_mains_status_its_output_flushed(tmp_path):
    """``cli.entry`` (the ``omnijax`` script) ends the process right after ``main``, without the
    interpreter's teardown: its exit status is main's (and argparse's), what it printed arrives
    (buffered stdout into a pipe), and registered exit handlers still run."""
    prog = ("import atexit, sys; atexit.register(lambda: print('handlers ran', file=sys.stderr)); "
            "sys.argv = ['omnijax'] + sys.argv[1:]; from omnijax.cli import entry; entry()")

    def run(*argv):
        return subprocess.run([sys.executable, "-c", prog, *argv], capture_output=True, text=True, timeout=300,
                              cwd=tmp_path)

    ok = run("validate", str(ROOT / "sweeps" / "quick.yaml"), "--json")
    assert ok.returncode == cli.EXIT_OK and json.loads(ok.stdout)["ok"] is True and "handlers ran" in ok.stderr
    bad = run("validate", "missing.yaml")
    assert bad.returncode == cli.EXIT_FAILURE and "missing.yaml" in bad.stderr and "handlers ran" in bad.stderr
    usage = run("frobnicate")
    assert usage.returncode == cli.EXIT_USAGE and "invalid choice" in usage.stderr and "handlers ran" in usage.stderr
