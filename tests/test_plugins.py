"""Plug-ins from the command line: an installed package's airframe (an ``omnijax.plugins`` entry
point) is flown by ``omnijax sweep`` with no import in the sweep file; a sweep's ``plugins:`` list
imports modules itself (validated, one clear error when an import fails); registered kinds and
metrics are seen by ``validate`` and ``schema`` and carry their units into the parquet metadata.

The package is tests/data/plugin, installed as ``pip install --target`` lays it out (its modules and
a .dist-info whose entry_points.txt is its pyproject's), written here so no build backend is needed."""
import json
import shutil
import sys
import tomllib

import pandas as pd
import pytest
from sweep_files import ROOT, rows, write

from omnijax import cli, compiled, configs, control, metrics, perturbations, plugins
from omnijax.sweep import io
from omnijax.sweep.run import manifest

PLUGIN = ROOT / "tests" / "data" / "plugin"
PACKAGE = "omnijax_demo_plugin"
SWEEP = """\
name: plugged
draws: 2
chunk: 2
sim: {duration: 0.5, dt: 2.0e-3, eval_start: 0.0}
grid:
  config: [demo_hedral]
  perturbations: [[{kind: mass, magnitude: {uniform: [-0.1, 0.1]}}]]
"""


def install(target, entry_points=None):
    """The package's modules and a .dist-info under ``target`` (entry points: the pyproject's)."""
    project = tomllib.loads((PLUGIN / "pyproject.toml").read_text())["project"]
    shutil.copytree(PLUGIN / PACKAGE, target / PACKAGE, dirs_exist_ok=True)
    groups = project["entry-points"] if entry_points is None else entry_points
    info = target / f"{project['name'].replace('-', '_')}-{project['version']}.dist-info"
    info.mkdir(parents=True)
    (info / "METADATA").write_text(f"Metadata-Version: 2.1\nName: {project['name']}\nVersion: {project['version']}\n")
    (info / "entry_points.txt").write_text("".join(
        f"[{group}]\n" + "".join(f"{name} = {value}\n" for name, value in eps.items()) + "\n"
        for group, eps in groups.items()))
    return target


def forget_package():
    """As if the package had never been imported (its modules out of sys.modules, its entries unregistered)."""
    for name in [m for m in sys.modules if m == PACKAGE or m.startswith(PACKAGE + ".")]:
        del sys.modules[name]
    configs.CONFIGS.pop("demo_hedral", None)
    plugins.LOADED.clear()
    plugins._read_for = None


@pytest.fixture
def clean(monkeypatch):
    """Registries as shipped before and after; sys.path restored (monkeypatch)."""
    saved = (dict(configs.CONFIGS), dict(control.CONTROLLERS), dict(perturbations.KINDS), perturbations.NAMES,
             dict(perturbations.INDEX), dict(metrics.EXTRA))
    forget_package()
    yield monkeypatch
    forget_package()
    changed = metrics.EXTRA != saved[5] or perturbations.KINDS != saved[2]
    for reg, old in zip((configs.CONFIGS, control.CONTROLLERS, perturbations.KINDS), saved):
        reg.clear()
        reg.update(old)
    perturbations.NAMES = saved[3]
    perturbations.INDEX.clear()
    perturbations.INDEX.update(saved[4])
    metrics.EXTRA.clear()
    metrics.EXTRA.update(saved[5])
    if changed:
        compiled.clear()  # programs compiled with the plug-in's kind or metric


def run_cli(capsys, *args):
    code = cli.main(list(args))
    out, err = capsys.readouterr()
    assert "Traceback" not in err, err
    return code, out, err


def test_an_installed_airframe_is_flown_and_a_sweep_can_name_its_module(clean, tmp_path, capsys):
    src = write(tmp_path, SWEEP)
    code, _, err = run_cli(capsys, "validate", src)
    assert code == 1 and "unknown configuration 'demo_hedral'" in err  # not installed, not named
    clean.syspath_prepend(str(install(tmp_path / "site")))
    code, out, _ = run_cli(capsys, "schema")
    config = json.loads(out)["properties"]["grid"]["properties"]["config"]
    assert code == 0 and "demo_hedral" in config["anyOf"][0]["enum"]
    assert plugins.LOADED == {"demo_airframe": (f"{PACKAGE}.airframe", "omnijax-demo-plugin")}
    code, _, err = run_cli(capsys, "sweep", src, "--out", str(tmp_path / "installed"), "--quiet")
    assert code == 0, err
    df = rows(tmp_path / "installed")
    assert len(df) == 2 and set(df.config) == {"demo_hedral"} and (df.status_name == "ok").all()
    assert "plugins" not in json.loads((tmp_path / "installed" / io.MANIFEST).read_text())["sweep"]

    # uninstalled: the sweep names the module itself (the package only importable)
    forget_package()
    clean.setattr(sys, "path", [p for p in sys.path if p != str(tmp_path / "site")])
    bare = tmp_path / "bare"
    shutil.copytree(PLUGIN / PACKAGE, bare / PACKAGE)
    clean.syspath_prepend(str(bare))
    assert run_cli(capsys, "validate", src)[0] == 1
    named = write(tmp_path, SWEEP.replace("draws: 2", f"draws: 2\nplugins: [{PACKAGE}.airframe]"), "named.yaml")
    code, _, err = run_cli(capsys, "sweep", named, "--out", str(tmp_path / "named"), "--quiet")
    assert code == 0, err
    assert plugins.LOADED == {}
    pd.testing.assert_frame_equal(rows(tmp_path / "named"), df)  # the same airframe, the same rows
    man = json.loads((tmp_path / "named" / io.MANIFEST).read_text())
    assert man["sweep"]["plugins"] == [f"{PACKAGE}.airframe"]
    assert io.part_metadata(tmp_path / "named" / "parts" / "c0000-00000.parquet")["cell"]["plugins"] == [
        f"{PACKAGE}.airframe"]  # what a Dask worker imports before it builds the cell


@pytest.mark.parametrize("plugins_value, message", [
    ("[no_such_module_xyz]", "plugins[0]: cannot import the plug-in module 'no_such_module_xyz': "
                             "ModuleNotFoundError: No module named 'no_such_module_xyz'"),
    ("[json, 'not a module']", "plugins[1]: expected a module name (e.g. mypkg.airframe), got 'not a module'"),
    ("omnijax_demo_plugin", "plugins: expected a list of module names (e.g. [mypkg.airframe]), got "
                            "'omnijax_demo_plugin'"),
    ("[omnijax_demo_plugin.broken]", "plugins[0]: cannot import the plug-in module 'omnijax_demo_plugin.broken': "
                                     "ZeroDivisionError: division by zero"),
])
def test_a_plugin_that_cannot_be_imported_is_one_clear_error(clean, tmp_path, capsys, plugins_value, message):
    site = tmp_path / "site"
    shutil.copytree(PLUGIN / PACKAGE, site / PACKAGE)
    (site / PACKAGE / "broken.py").write_text("1 / 0\n")
    clean.syspath_prepend(str(site))
    src = write(tmp_path, SWEEP.replace("draws: 2", f"draws: 2\nplugins: {plugins_value}"))
    code, _, err = run_cli(capsys, "validate", src)
    assert code == 1 and err.strip() == f"omnijax: error: {src}: {message}"


def test_an_installed_plugin_that_fails_is_named(clean, tmp_path, capsys):
    site = install(tmp_path / "site", {"omnijax.plugins": {"oops": f"{PACKAGE}.missing"}})
    clean.syspath_prepend(str(site))
    code, _, err = run_cli(capsys, "schema")
    assert code == 1 and (f"the installed plug-in oops = {PACKAGE}.missing (distribution 'omnijax-demo-plugin', "
                          f"entry point group 'omnijax.plugins') cannot be imported: ModuleNotFoundError") in err


def test_registered_kinds_and_metrics_are_seen_and_carry_their_units(clean, tmp_path, capsys):
    """An installed entry point for the kind and the metric: ``schema`` and ``validate`` know them;
    the parts and the manifest carry their units (checked on the table a part is written from)."""
    site = install(tmp_path / "site", {"omnijax.plugins": {"extras": f"{PACKAGE}.extras"}})
    clean.syspath_prepend(str(site))
    code, out, _ = run_cli(capsys, "schema")
    kinds = json.loads(out)["properties"]["grid"]["properties"]["perturbations"]
    assert code == 0 and "demo_arm_length" in json.dumps(kinds)
    src = write(tmp_path, SWEEP.replace("demo_hedral", "hedral").replace("kind: mass", "kind: demo_arm_length"))
    code, out, err = run_cli(capsys, "validate", src)
    assert code == 0, err
    assert "demo_arm_length(U(-0.1,0.1))" in out
    df = pd.DataFrame({"draw": [0], "demo_arm_length_value": [0.03], "demo_peak_alt_err": [0.01], "rms_pos": [0.1]})
    table = io.rows_table(df)
    units = {f.name: f.metadata[b"unit"].decode() for f in table.schema if f.metadata}
    assert units == {"draw": "1", "demo_arm_length_value": "relative", "demo_peak_alt_err": "m", "rms_pos": "m"}
    assert json.loads(table.schema.metadata[b"PANDAS_ATTRS"])["units"] == units
    from omnijax import sweep

    sw = sweep.load(src)
    man = manifest(sw, io.sweep_hash(sw), src, sweep.cells(sw), 1, None)
    assert man["units"]["demo_arm_length_value"] == "relative" and man["units"]["demo_peak_alt_err"] == "m"
