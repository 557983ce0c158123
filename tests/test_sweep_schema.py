"""Sweep files: every class of bad input is refused before anything runs, with a message that
names the file, the field's path and what was expected; good files expand to engine cells."""
import json
import textwrap

import pytest

from omnijax import sweep
from omnijax.sweep import expand, io, schema
from omnijax.sweep.schema import SweepError

BASE = """\
name: tiny
draws: 4
chunk: 2
sim: {duration: 0.5, dt: 2.0e-3, eval_start: 0.0}
grid:
  config: [hedral]
  perturbations: [[], [mass]]
"""


def write(tmp_path, text, name="s.yaml"):
    path = tmp_path / name
    path.write_text(textwrap.dedent(text))
    return path


def error(path) -> str:
    """The message of loading and checking every cell of a sweep file."""
    with pytest.raises(SweepError) as exc:
        sw = sweep.load(path)
        sweep.check_cells(sw, str(path))
    msg = str(exc.value)
    assert msg.startswith(f"{path}: "), msg
    assert "\n" not in msg
    return msg


def test_base_file_is_valid_and_filled(tmp_path):
    sw = sweep.load(write(tmp_path, BASE))
    assert sw["sim"] == dict(duration=0.5, dt=0.002, control_dt=0.002, eval_start=0.0, disturbance_rate_hz=100.0,
                             dtype="float32", initial="reference", allocation="min_norm", attitude="euler")
    assert sw["output"] == "results/tiny" and sw["report"] == {"table": "metrics"} and sw["seed"] == 0
    assert sw["criteria"]["settle_pos"] == 0.01 and sw["limits"]["omega_max"] == 1500.0
    json.dumps(sw)  # JSON-able
    assert schema.check(json.loads(json.dumps(sw)), "manifest") == sw  # a normalized sweep is a valid sweep


@pytest.mark.parametrize("text, expected", [
    ("grdi: {}\n", "grdi: unknown key (did you mean 'grid'?); expected one of ['name',"),
    ("sim: {duration: 0.5, dtt: 0.001}\n", "sim.dtt: unknown key (did you mean 'dt'?); expected one of ['duration',"),
    ("limits: {omega: 10}\n", "limits.omega: unknown key"),
    ("report: {tabel: uif}\n", "report.tabel: unknown key (did you mean 'table'?)"),
])
def test_unknown_key(tmp_path, text, expected):
    base = BASE.replace("sim: {duration: 0.5, dt: 2.0e-3, eval_start: 0.0}\n", "") if text.startswith("sim") else BASE
    assert expected in error(write(tmp_path, base + text))


def test_unknown_grid_axis(tmp_path):
    msg = error(write(tmp_path, BASE + "  configs: [tilt]\n"))
    assert "grid.configs: unknown key (did you mean 'config'?); expected one of ['config', 'controller'," in msg


@pytest.mark.parametrize("line, expected", [
    ("draws: many", "draws: expected an integer, got a string 'many'"),
    ("draws: 2.5", "draws: expected an integer, got float 2.5"),
    ("seed: true", "seed: expected an integer, got a boolean True"),
    ("seed: -1", "seed: expected an integer >= 0, got -1"),
    ("chunk: [1]", "chunk: expected an integer, got a list [1]"),
    ("mode: optimize",
     "mode: expected one of ['simulate', 'bisect', 'sensitivity', 'falsify', 'tune'], got 'optimize'"),
    ("name: my sweep", "name: expected a name of letters, digits, '_' or '-', got 'my sweep'"),
    ("sim: {duration: long}", "sim.duration: expected a number, got a string 'long'"),
    ("sim: {dtype: float16}", "sim.dtype: expected one of ['float32', 'float64'], got 'float16'"),
    ("sim: [1, 2]", "sim: expected a mapping, got a list [1, 2]"),
    ("criteria: {settle_pos: -1}", "criteria.settle_pos: expected a number > 0, got -1"),
    ("bisect: {iterations: 3}", "bisect: only used with mode: bisect"),
])
def test_wrong_type_or_value(tmp_path, line, expected):
    key = line.split(":")[0]
    lines = [ln for ln in BASE.splitlines() if not ln.startswith(key + ":")]
    assert expected in error(write(tmp_path, "\n".join(lines) + "\n" + line + "\n"))


@pytest.mark.parametrize("n", [0, -3])
def test_draws_must_be_positive(tmp_path, n):
    msg = error(write(tmp_path, BASE.replace("draws: 4", f"draws: {n}")))
    assert f"draws: expected an integer > 0, got {n}" in msg


def test_unknown_configuration(tmp_path):
    msg = error(write(tmp_path, BASE.replace("config: [hedral]", "config: [hedral, quadro]")))
    assert ("grid.config[1]: unknown configuration 'quadro'; expected one of "
            "['half_tilt', 'hedral', 'hexarotor', 'tilt',") in msg


def test_unknown_perturbation_kind(tmp_path):
    msg = error(write(tmp_path, BASE.replace("[[], [mass]]", "[[], [mass], [inertia, foo]]")))
    assert "grid.perturbations[2][1].kind: unknown perturbation kind 'foo'; expected one of ['random_disturbance'," \
        in msg


def test_perturbation_set_must_be_a_list(tmp_path):
    msg = error(write(tmp_path, BASE.replace("[[], [mass]]", "[mass, inertia]")))
    assert "grid.perturbations[0]: expected a perturbation set: a list of perturbation specs ([] for nominal), " \
           "got a string 'mass'" in msg


def test_bad_perturbation_magnitude(tmp_path):
    msg = error(write(tmp_path, BASE.replace("[mass]", "[{kind: mass, magnitude: {uniform: [0.2, 0.1]}}]")))
    assert "grid.perturbations[1][0].magnitude: expected {uniform: [lo, hi]} with lo <= hi" in msg


def test_empty_grid(tmp_path):
    assert "grid.config: empty list; an axis needs at least one value" in error(
        write(tmp_path, BASE.replace("config: [hedral]", "config: []")))
    assert "grid.perturbations: empty list" in error(write(tmp_path, BASE.replace("[[], [mass]]", "[]")))
    text = "name: x\ngrid: {}\n"
    assert "grid.config: missing; list at least one configuration" in error(write(tmp_path, text))
    assert "grid: missing" in error(write(tmp_path, "name: x\n"))


def test_other_values_checked_by_the_core(tmp_path):
    assert "grid.controller[0]: unknown controller 'lqr'; expected one of ['pid', 'smc']" in error(
        write(tmp_path, BASE + "  controller: [lqr]\n"))
    assert "grid.maneuver[0]: unknown maneuver 'm9'" in error(write(tmp_path, BASE + "  maneuver: [m9]\n"))
    assert "grid.params[0]: unknown parameter(s) ['mass']" in error(write(tmp_path, BASE + "  params: [{mass: 2}]\n"))
    assert "grid.params[1]: parameter e must be finite" in error(
        write(tmp_path, BASE + "  params: [{e: 0.0}, {e: .nan}]\n"))
    assert "grid.kappa[0]: expected a number >= 0, got -1" in error(write(tmp_path, BASE + "  kappa: [-1]\n"))


def test_cell_errors_name_the_cell_and_its_coordinates(tmp_path):
    msg = error(write(tmp_path, BASE + "  controller: [smc, pid]\n  gains: [{k: 2.0}]\n"))
    assert "cell c0002 (grid.config[0]='hedral', grid.controller[1]='pid', grid.perturbations[0]=[], " \
           "grid.gains[0]={'k': 2.0}): unknown pid gain(s) ['k']" in msg
    msg = error(write(tmp_path, BASE.replace("config: [hedral]", "config: [half_tilt]")))
    assert "cell c0000 (grid.config[0]='half_tilt'" in msg and "under-actuated" in msg
    msg = error(write(tmp_path, BASE.replace("eval_start: 0.0", "control_dt: 3.0e-3")))
    assert "control_dt = 0.003 s must be a whole multiple of the plant step" in msg


def test_zip_rules(tmp_path):
    zipped = BASE + "zip:\n  maneuver: [m1, m2]\n  kappa: [1.0]\n"
    assert "zip: zipped lists must have equal lengths, got {'maneuver': 2, 'kappa': 1}" in error(
        write(tmp_path, zipped))
    assert "zip.config: also in grid" in error(write(tmp_path, BASE + "zip:\n  config: [tilt]\n"))


@pytest.mark.parametrize("content, expected", [
    (None, "cannot read: No such file or directory"),
    (b"\xff\xfe\x00binary", "cannot read: not a UTF-8 text file"),
    ("name: [unclosed\n", "not valid YAML"),
    ("grid:\n  config: [hedral\n", "not valid YAML"),
    ("", "empty file; expected a mapping with at least 'name' and 'grid'"),
    ("- a\n- b\n", "expected a mapping of sweep settings at the top level, got a list"),
    ("name: x\ngrid: !!python/object/apply:os.system ['echo hacked']\n",
     "line 2: YAML tag 'tag:yaml.org,2002:python/object/apply:os.system' is not allowed"),
    ("!!python/object:collections.OrderedDict {}\n", "YAML tag 'tag:yaml.org,2002:python/object:collections."
                                                     "OrderedDict' is not allowed"),
])
def test_unreadable_or_not_yaml(tmp_path, content, expected):
    path = tmp_path / "bad.yaml"
    if isinstance(content, bytes):
        path.write_bytes(content)
    elif content is not None:
        path.write_text(content)
    assert expected in error(path)


def test_a_folder_is_not_a_sweep_file(tmp_path):
    assert "cannot read: Is a directory" in error(tmp_path)


def test_scientific_notation_strings_are_numbers(tmp_path):
    sw = sweep.load(write(tmp_path, BASE.replace("2.0e-3", "2e-3")))
    assert sw["sim"]["dt"] == 0.002 and sw["sim"]["control_dt"] == 0.002


def test_expansion_grid_times_zip(tmp_path):
    text = BASE + "  params: [{e: 0.0}, {}]\nzip:\n  maneuver: [m1, maneuver2]\n  kappa: [0.5, 2]\n"
    sw = sweep.load(write(tmp_path, text))
    cells = sweep.cells(sw)
    assert len(cells) == 1 * 2 * 2 * 2  # config x params x perturbations x zip
    assert [c["cell_id"] for c in cells] == [f"c{i:04d}" for i in range(8)]
    # grid axes in schema order (params before perturbations), the zip varies fastest
    got = [(c["params"], c["labels"]["perturbation"], c["maneuver"], c["kappa"]) for c in cells[:4]]
    assert got == [({"e": 0.0}, "none", "m1", 0.5), ({"e": 0.0}, "none", "m2", 2.0),
                   ({"e": 0.0}, "mass", "m1", 0.5), ({"e": 0.0}, "mass", "m2", 2.0)]
    assert cells[4]["labels"] == dict(cell_id="c0004", config="hedral", controller="smc", maneuver="m1",
                                      perturbation="none", e=0.05)
    c = cells[3]
    assert set(c) == {"cell_id", "config", "controller", "maneuver", "params", "gains", "perturbations", "limits",
                      "sim", "criteria", "mode", "seed", "labels", "kappa"}
    assert c["perturbations"] == ["mass"] and c["mode"] == "simulate" and c["sim"] == sw["sim"]
    assert json.loads(json.dumps(cells)) == cells
    assert expand.label_columns(sw) == ["cell_id", "config", "controller", "maneuver", "perturbation", "e", "kappa"]
    sims = sweep.check_cells(sw, "x", cells)
    assert len(set(sims.values())) == 1  # one compiled rollout for all eight cells
    assert "8 cells x 4 draws = 32 draws in 16 parts" in sweep.summary(sw, cells, sims)


def test_names_are_canonical(tmp_path):
    sw = sweep.load(write(tmp_path, BASE.replace("[hedral]", "[Tilt-Hedral]") + "  controller: [Sliding_Mode]\n"))
    assert sw["grid"]["config"] == ["tilt_hedral"] and sw["grid"]["controller"] == ["smc"]


def test_hash_ignores_what_changes_no_row(tmp_path):
    a = sweep.load(write(tmp_path, BASE))
    b = sweep.load(write(tmp_path, BASE + "description: other words\noutput: elsewhere\nreport: {table: metrics}\n"))
    c = sweep.load(write(tmp_path, BASE.replace("draws: 4", "draws: 5")))
    assert io.sweep_hash(a) == io.sweep_hash(b) != io.sweep_hash(c)


def test_bisect_mode_keys(tmp_path):
    text = BASE.replace("draws: 4", "draws: 4\nmode: bisect\nbisect: {kappa_o: 2, kappa_hi: 1}")
    assert "bisect.kappa_hi: expected a number > bisect.kappa_o = 2.0, got 1.0" in error(write(tmp_path, text))
    text = BASE.replace("draws: 4", "draws: 4\nmode: bisect") + "  kappa: [1.0]\n"
    assert "grid.kappa: not used with mode: bisect (the search finds kappa); set bisect.kappa_o" in error(
        write(tmp_path, text))
    for line, expected in [("bisect: {kappa_o: 0}", "bisect.kappa_o: expected a number > 0, got 0"),
                           ("bisect: {kappa_lo: 0.01}", "bisect.kappa_lo: replaced by bisect.kappa_o, the designed "
                                                        "gain scale (default 1)"),
                           ("bisect: {scan_points: 1}", "bisect.scan_points: expected an integer >= 2, got 1"),
                           ("bisect: {iterations: 2.5}", "bisect.iterations: expected an integer, got float 2.5"),
                           ("bisect: {reading: matrix}", "bisect.reading: expected one of ['scalar', 'vector'], "
                                                         "got 'matrix'"),
                           ("bisect: {holdout: 1}", "bisect.holdout: expected true or false, got int 1"),
                           ("bisect: {beta: 1.5}", "bisect.beta: expected a number in (0, 1), got 1.5"),
                           ("bisect: {criterion_draws: -1}", "bisect.criterion_draws: expected an integer >= 0"),
                           ("pass: {rms_pos_tol: -1}", "pass.rms_pos_tol: expected a non-negative number or null, "
                                                       "got -1"),
                           ("pass: {settle_by: 5.0}", "pass.settle_by: replaced by settle_tol"),
                           ("pass: {rms: 1}", "pass: unknown key(s) ['rms']"),
                           ("sensitivity: {samples: 8}", "sensitivity: only used with mode: sensitivity (this sweep "
                                                         "has mode: bisect)")]:
        msg = error(write(tmp_path, BASE.replace("draws: 4", f"draws: 4\nmode: bisect\n{line}")))
        assert f"s.yaml: {expected}" in msg, msg
    one_part = BASE.replace("chunk: 2", "chunk: 4").replace("draws: 4", "draws: 4\nmode: bisect")
    sw = schema.check(sweep.load(write(tmp_path, one_part)), "x")
    assert sw["report"] == {"table": "uif"} and "kappa" not in sweep.cells(sw)[0]
    assert sw["bisect"] == dict(kappa_o=1.0, kappa_hi=100.0, iterations=8, scan_points=5, reading="scalar",
                                criterion_draws=128, holdout=True, beta=1e-6)
    assert sw["pass"] == dict(settle_tol=1.0, rms_pos_tol=0.01, max_pos_tol=0.01, rms_att_tol_deg=0.5,
                              max_att_tol_deg=0.5, max_chatter_omega=None, max_chatter_beta=None,
                              max_sat_omega_frac=None, max_sat_angle_frac=None)
    assert sweep.cells(sw)[0]["pass"] == sw["pass"] and sweep.cells(sw)[0]["bisect"] == sw["bisect"]
    assert "pass: only used with mode: bisect, sensitivity, falsify or tune (this sweep has mode: simulate)" in error(
        write(tmp_path, BASE + "pass: {settle_tol: 1}\n"))


def test_bisect_refuses_the_pid_controller_and_split_cells(tmp_path):
    text = BASE.replace("draws: 4", "draws: 4\nmode: bisect") + "  controller: [smc, pid]\n"
    msg = error(write(tmp_path, text))
    assert "grid.controller[1]: mode bisect: controller 'pid' has no robust gain" in msg
    assert "kappa* and the UIF are undefined for it" in msg
    msg = error(write(tmp_path, BASE.replace("draws: 4", "draws: 4\nmode: bisect").replace("chunk: 2", "chunk: 3")))
    assert "chunk: mode bisect needs every draw of a cell in one part" in msg and "chunk >= draws = 4, got 3" in msg


def test_simulate_refuses_a_kappa_axis_a_controller_would_ignore(tmp_path):
    msg = error(write(tmp_path, BASE + "  controller: [smc, pid]\n  kappa: [1, 4]\n"))
    assert "grid.kappa: controller 'pid' has no robust gain, so kappa = 4.0 would be ignored" in msg
    ok = BASE + "  controller: [smc, pid]\n  kappa: [1]\n"  # kappa 1 changes nothing: allowed
    assert sweep.load(write(tmp_path, ok, "ok.yaml"))["grid"]["kappa"] == [1.0]
    zipped = BASE + "zip:\n  controller: [smc, pid]\n  kappa: [4, 1]\n"  # zip pairs them: smc at 4, pid at 1
    assert sweep.load(write(tmp_path, zipped, "zip.yaml"))["zip"]["kappa"] == [4.0, 1.0]


SENS = """\
name: sens
mode: sensitivity
chunk: 8
sensitivity: {samples: 4}
sim: {duration: 0.5, dt: 2.0e-3, eval_start: 0.0}
grid:
  config: [hedral]
  kappa: [1.0, 10.0]
  perturbations:
    - [{kind: mass, magnitude: {uniform: [0.0, 0.05]}}, random_disturbance,
       {kind: inertia, magnitude: {normal: [0.0, 0.1]}}]
"""


def test_sensitivity_mode_keys(tmp_path):
    sw = sweep.load(write(tmp_path, SENS))
    assert sw["draws"] == 4 * (3 + 2) and sw["sensitivity"] == dict(samples=4, draw=0, bootstrap=1000,
                                                                    confidence=0.95)
    assert sw["report"] == {"table": "sensitivity"} and sw["pass"]["settle_tol"] == 1.0
    assert schema.check(json.loads(json.dumps(sw)), "manifest") == sw
    assert [c["kappa"] for c in sweep.cells(sw)] == [1.0, 10.0] and expand.label_columns(sw)[-1] == "kappa"
    for old, new, expected in [
            ("samples: 4", "samples: 6", "sensitivity.samples: expected a power of 2"),
            ("samples: 4", "samples: 4, confidence: 1", "sensitivity.confidence: expected a number in (0, 1)"),
            ("samples: 4", "samples: 4, seeds: 1", "sensitivity.seeds: unknown key"),
            ("chunk: 8", "chunk: 8\ndraws: 10", "draws: set by sensitivity.samples in mode sensitivity: N (D + 2) = "
                                               "20 rows per cell"),
            ("{kind: mass, magnitude: {uniform: [0.0, 0.05]}}", "mass",
             "grid.perturbations[0][0].magnitude: mode sensitivity varies every factor over its range"),
            ("    - [{kind: mass", "    - []\n    - [{kind: mass",
             "grid.perturbations[0]: mode sensitivity needs a perturbation set with at least one kind"),
            ("    - [{kind: mass", "    - [random_disturbance]\n    - [{kind: mass",
             "grid.perturbations: mode sensitivity: every perturbation set needs the same number of kinds"),
            ("chunk: 8", "chunk: 8\nbisect: {kappa_o: 1}", "bisect: only used with mode: bisect")]:
        assert expected in error(write(tmp_path, SENS.replace(old, new))), (old, new)


GYRO = """\
name: gyro
sim: {duration: 0.5, dt: 1.0e-3, eval_start: 0.0}
grid:
  config: [CONFIG]
  perturbations:
    - [mass]
    - [gyroscopic]
    - [gyroscopic, {kind: bldc_delay, magnitude: 0.03}, {kind: servo_delay, reading: lag, magnitude: 0.01}]
    - [gyroscopic, bldc_delay, servo_delay]
    - [gyroscopic, {kind: bldc_delay, magnitude: {uniform: [0.0005, 0.03]}}, {kind: servo_delay, reading: transport}]
    - [{kind: gyroscopic, magnitude: 0.0}]
    - [{kind: gyroscopic, magnitude: {uniform: [0.0, 1.0]}}, {kind: servo_delay, reading: lag, magnitude: 0.02}]
"""


def _warnings(path) -> dict:
    """{'cell c0001' or 'cells c0001, c0006': message} of the SweepWarnings of checking a file's cells."""
    with pytest.warns(schema.SweepWarning) as record:
        sims = sweep.check_cells(sweep.load(path), str(path))
    assert len(sims) == 7
    msgs = [str(w.message) for w in record if issubclass(w.category, schema.SweepWarning)]
    for m in msgs:
        assert m.startswith(f"{path}: cell") and "\n" not in m, m
        assert "control period (0.001 s)" in m and "{kind: bldc_delay, magnitude: 0.02}" in m, m
    return {m.split(": ")[1]: m for m in msgs}


def test_gyroscopic_reaction_with_instantaneous_actuators_warns_and_still_runs(tmp_path):
    """The gyroscopic reaction with an actuator that changes within one control period: a
    SweepWarning that names the file, the cells, which actuators and the fix; the sweep stays
    valid. Real bandwidths (a 30 ms rotor lag, a 10 ms servo lag) do not warn, nor a J_r scale of
    0; the paper's 100 us BLDC lag does (below the 1 ms control period), its servo slew rate does
    not (a bounded rate); a transport delay, a lag range reaching below the period, or a J_r scale
    that can be nonzero warns."""
    w = _warnings(write(tmp_path, GYRO.replace("CONFIG", "hedral")))
    assert sorted(w) == ["cell c0001", "cell c0003", "cell c0004", "cell c0006"], list(w)
    assert ": the gyroscopic reaction with instantaneous rotor speeds (bldc_delay off) and servo angles " \
           "(servo_delay off): a change within one control period" in w["cell c0001"]
    assert "instantaneous rotor speeds (bldc_delay time constant 0.0001 s): " in w["cell c0003"]
    assert "rotor speeds (bldc_delay time constant 0.0005 s) and servo angles (servo_delay time constant 0 s)" \
           in w["cell c0004"]
    assert "instantaneous rotor speeds (bldc_delay off): " in w["cell c0006"]


def test_gyroscopic_warning_on_an_airframe_without_servos(tmp_path):
    """The hexarotor has no servos: only its rotors can jump; cells with the same reason share one
    warning."""
    w = _warnings(write(tmp_path, GYRO.replace("CONFIG", "hexarotor")))
    assert sorted(w) == ["cell c0003", "cell c0004", "cells c0001, c0006"], list(w)
    assert all("servo angles" not in m for m in w.values())
    assert "instantaneous rotor speeds (bldc_delay off): " in w["cells c0001, c0006"]


def test_cli_validate_prints_the_warning_and_succeeds(tmp_path, capsys):
    from omnijax import cli

    path = write(tmp_path, GYRO.replace("CONFIG", "hedral"))
    assert cli.main(["validate", str(path)]) == 0
    err = capsys.readouterr().err
    lines = [ln for ln in err.splitlines() if ln.startswith("omnijax: warning: ")]
    assert len(lines) == 4 and lines[0].startswith(f"omnijax: warning: {path}: cell c0001: the gyroscopic"), err


def test_one_model_gives_the_defaults_the_cell_settings_and_the_json_schema():
    """The sweep file is declared once (``sweep.model``): its keys, each section's keys and defaults
    (``omnijax.defaults``) are those of ``omnijax schema``, and the Cell's sections are its models."""
    from omnijax import cell, defaults as D, settings
    from omnijax.sweep import json_schema, model, modes

    js = json_schema.schema()
    assert "$ref" not in json.dumps(js) and list(js["properties"]) == model.Sweep.keys()
    for key, section in settings.SECTIONS.items():
        props = js["properties"][key]["properties"]
        assert list(props) == section.keys(), key
        defaults = {k: p["default"] for k, p in props.items() if "default" in p}
        assert defaults == {k: v for k, v in getattr(D, key.upper()).items() if v is not None}, key
    assert tuple(modes.MODES) == cell.MODES
    sw = sweep.check({"name": "x", "grid": {"config": "hedral"}})
    c = cell.Cell.from_dict(sweep.cells(sw)[0])
    assert c.sim == settings.SimSettings(**sw["sim"]) and c.limits == settings.LimitSettings()
