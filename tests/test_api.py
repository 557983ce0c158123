"""The Python API (omnijax.run / load / validate / labels): in memory, the same rows as the
CLI, every local device, overrides validated like the file, and the README's recipes."""
import json
import os
import re
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from sweep_files import ROOT, TINY, write

import omnijax
from omnijax.sweep import SweepError
from omnijax.sweep.executors import usable_cpus

QUICK = str(ROOT / "sweeps" / "quick.yaml")
# quick.yaml's cells, shorter: the same compiled rollout as the tiny sweep of the other tests (sweep_files.TINY)
SMALL = dict(draws=4, chunk=2, sim={"duration": 0.5, "eval_start": 0.0})


def test_quick_in_memory_equals_the_cli_writes_nothing_and_uses_every_device(tmp_path):
    """In a fresh interpreter without XLA_FLAGS: import omnijax, run quick.yaml in memory, then
    the CLI into a folder; same rows, nothing written by the API, sharded over every core."""
    code = textwrap.dedent(f"""
        import json, os, sys
        import omnijax
        before = sorted(os.listdir("."))
        df = omnijax.run({QUICK!r}, progress=False, **{SMALL!r})
        written = sorted(os.listdir(".")) != before
        import jax
        from omnijax import cli
        code = cli.main(["sweep", {QUICK!r}, "--out", "cli", "--quiet", "--set", "draws=4", "--set", "chunk=2",
                         "--set", "sim.duration=0.5", "--set", "sim.eval_start=0.0"])
        ref = omnijax.load("cli")
        import pandas as pd
        pd.testing.assert_frame_equal(df, ref)
        from omnijax.sweep import io
        devices = {{io.part_metadata(p)["devices"] for p in io.part_files("cli")}}
        print(json.dumps(dict(code=code, written=written, n=len(df), cells=int(df.cell_id.nunique()),
                              jax_devices=jax.local_device_count(), part_devices=sorted(devices),
                              labels=omnijax.labels(df))))
    """)
    env = {k: v for k, v in os.environ.items() if k != "XLA_FLAGS"}
    res = subprocess.run([sys.executable, "-c", code], cwd=tmp_path, env=env, capture_output=True, text=True,
                         timeout=900)
    assert res.returncode == 0, res.stderr[-3000:]
    out = json.loads(res.stdout.strip().splitlines()[-1])
    assert out["code"] == 0 and out["written"] is False and out["n"] == 32 and out["cells"] == 8
    assert out["jax_devices"] == usable_cpus() and out["part_devices"] == [usable_cpus()]
    assert out["labels"] == ["cell_id", "config", "controller", "maneuver", "perturbation", "kappa"]
    assert sorted(os.listdir(tmp_path)) == ["cli"]


def test_jax_started_first_is_a_clear_warning():
    if usable_cpus() < 2:
        pytest.skip("one usable core: one device is every device")
    code = ("import warnings, jax, omnijax\nfrom omnijax.sweep.executors import check_local_devices\n"
            "with warnings.catch_warnings(record=True) as w:\n    warnings.simplefilter('always')\n"
            "    n = check_local_devices()\nprint(n, '|', w[0].message if w else '')")
    env = {k: v for k, v in os.environ.items() if k != "XLA_FLAGS"}
    res = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=300)
    n, msg = res.stdout.strip().split(" | ")
    assert n == "1" and f"runs on 1 of this machine's {usable_cpus()} CPU cores" in msg, res.stderr
    assert "Import omnijax before jax" in msg and "xla_force_host_platform_device_count" in msg


def test_sources_overrides_and_validation(tmp_path):
    path = write(tmp_path)
    raw = {"name": "tiny", "draws": 5, "grid": {"config": ["hedral"]}}
    assert omnijax.validate(path)["draws"] == 5
    assert omnijax.validate(Path(path), draws=7)["draws"] == 7
    assert omnijax.validate(TINY)["name"] == "tiny"  # YAML text
    assert omnijax.validate(raw)["zip"] == {}  # a raw dict is normalized (no KeyError 'zip')
    sw = omnijax.validate(path, sim={"duration": 5})  # a mapping merges into the mapping
    assert sw["sim"]["duration"] == 5.0 and sw["sim"]["dt"] == 0.002
    assert omnijax.validate(path, **{"sim.duration": 4})["sim"]["duration"] == 4.0
    assert omnijax.validate(path, sim__dt="1e-3")["sim"]["dt"] == 0.001
    assert omnijax.validate(path, **{"grid.config": ["tilt", "hedral"]})["grid"]["config"] == ["tilt", "hedral"]
    with pytest.raises(SweepError, match=r"tiny.yaml \(overrides: sim.duration=-1\): sim.duration: expected a "
                                         r"number > 0, got -1"):
        omnijax.validate(path, **{"sim.duration": -1})
    with pytest.raises(SweepError, match=r"colour: unknown key"):
        omnijax.validate(path, colour="blue")
    with pytest.raises(SweepError, match="No such file"):
        omnijax.validate(str(tmp_path / "missing.yaml"))
    with pytest.raises(SweepError, match="not valid YAML"):
        omnijax.validate("name: [x\ngrid: {")
    from omnijax.api import parse_set

    assert parse_set(["sim.duration=5", "grid.config=[hedral, tilt]", "description=a=b"]) == {
        "sim.duration": 5, "grid.config": ["hedral", "tilt"], "description": "a=b"}
    with pytest.raises(SweepError, match="expected KEY=VALUE"):
        parse_set(["draws"])


def test_run_in_memory_and_into_a_folder(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    raw = {"name": "tiny", "draws": 3, "chunk": 2, "sim": {"duration": 0.5, "dt": 2e-3, "eval_start": 0.0},
           "grid": {"config": ["hedral"], "kappa": [0.3, 1.0],
                    "perturbations": [[{"kind": "mass", "magnitude": {"uniform": [-0.1, 0.1]}}]]}}
    df = omnijax.run(raw, progress=False)
    assert list(tmp_path.iterdir()) == []
    assert len(df) == 6 and df.kappa.dtype == np.float64 and df.kappa.isin([0.3]).sum() == 3
    assert df.attrs["labels"][-1] == "kappa" and df.attrs["units"]["rms_pos"] == "m"
    assert df.groupby(omnijax.labels(df), observed=True).ngroups == 2
    folder = tmp_path / "res"
    again = omnijax.run(raw, out=folder, progress=False)
    pd.testing.assert_frame_equal(again, df)
    assert again.attrs["folder"] == str(folder.resolve())
    with pytest.raises(SweepError, match=r"pass resume=True to continue it, or force=True to start over"):
        omnijax.run(raw, out=folder, progress=False)
    pd.testing.assert_frame_equal(omnijax.run(raw, out=folder, resume=True, progress=False), again)
    pd.testing.assert_frame_equal(omnijax.load(folder), again)
    assert omnijax.labels(folder) == omnijax.labels(raw) == omnijax.labels(df)
    assert omnijax.labels(pd.read_parquet(folder)) == omnijax.labels(df)  # from attrs, or guessed
    with pytest.raises(SweepError, match="outside the working directory"):
        omnijax.run({**raw, "output": "../x"}, out=True, progress=False)
    with pytest.raises(SweepError, match="give out=PATH"):
        omnijax.run(raw, resume=True, progress=False)


def _python_blocks(path: Path, heading: str) -> list[str]:
    text = path.read_text()
    section = text[text.index(heading):]
    nxt = re.search(r"\n## ", section[len(heading):])
    section = section[: len(heading) + nxt.start()] if nxt else section
    return re.findall(r"```python\n(.*?)```", section, re.S)


@pytest.fixture(scope="module")
def quick_folder(tmp_path_factory):
    """quick.yaml's cells (2 airframes x 2 kappa x 2 perturbation sets), 4 short draws each."""
    folder = tmp_path_factory.mktemp("quick") / "quick"
    omnijax.run(QUICK, out=folder, progress=False, **SMALL)
    return folder


@pytest.mark.parametrize("doc,heading", [("README.md", "Loading results"), ("sweeps/README.md", "## pandas recipes")])
def test_readme_recipes_give_one_group_per_cell(quick_folder, doc, heading):
    blocks = _python_blocks(ROOT / doc, heading)
    assert blocks, f"no python recipes under {heading!r} in {doc}"
    env = {}
    for code in blocks:
        exec(compile(code.replace('"results/quick"', repr(str(quick_folder))), doc, "exec"), env)
    labels = env["labels"]
    n_cells = 8
    grouped = [(k, v) for k, v in env.items() if isinstance(v, (pd.DataFrame, pd.Series)) and not k.startswith("_")
               and k not in ("df", "ok", "fails", "wide")]
    assert grouped, "the recipes build no grouped result"
    for name, v in grouped:
        names = [n for n in v.index.names if n is not None]
        assert names and set(names) <= set(labels) | {"draw", None}, f"{doc}: {name} is grouped by {names}"
        if set(labels) <= set(names):  # grouped by every label: one row per cell, at most
            cells = v.index.droplevel([n for n in v.index.names if n not in labels]) if len(names) > len(
                labels) else v.index
            assert cells.nunique() <= n_cells and not v.index.duplicated().any(), f"{doc}: {name}"
    status = env.get("status")
    assert status is not None and len(status) == n_cells and set(status.index.names) == set(labels)
    assert (status.sum(axis=1) == SMALL["draws"]).all()
