"""The boundary between the sweep front door and the core (issue 14, part 1): the front door
imports only ``omnijax.cell``; each default is written once, in ``omnijax.defaults``; a bisect
sweep with the PID-based controller is refused; a float64 cell leaves jax's configuration as it was."""
import ast
import json
import re
import textwrap
from pathlib import Path

import jax
import numpy as np
import pytest

from omnijax import cell, cli, defaults as D, engine, precision, sweep

PACKAGE = Path(__file__).resolve().parents[1] / "omnijax"
SWEEPS = Path(__file__).resolve().parents[1] / "sweeps"


def imported_modules(path: Path, package: str) -> set[str]:
    """Every module (or package attribute) that ``path`` imports, at any depth, absolute."""
    out = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            out |= {a.name for a in node.names}
        elif isinstance(node, ast.ImportFrom):
            base = package.split(".")[:len(package.split(".")) - node.level + 1] if node.level else []
            mod = ".".join(base + ([node.module] if node.module else []))
            out |= {f"{mod}.{a.name}" for a in node.names} if node.module is None else {mod}
    return out


def test_the_sweep_front_door_imports_only_the_boundary_of_the_core():
    allowed = {"omnijax.cell", "omnijax.__version__"}
    files = sorted((PACKAGE / "sweep").glob("*.py"))
    assert len(files) >= 8
    for path in files:
        core = {m for m in imported_modules(path, "omnijax.sweep")
                if m.split(".")[0] == "omnijax" and not m.startswith("omnijax.sweep")}
        assert core <= allowed, f"{path.name} imports {sorted(core - allowed)}"
    # api.py: the sweep package only; cli.py: the other commands' own modules (report, simulate)
    for name, extra in (("api", set()), ("cli", {"omnijax.api", "omnijax.report", "omnijax.simulate"})):
        core = {m for m in imported_modules(PACKAGE / f"{name}.py", "omnijax")
                if m.split(".")[0] == "omnijax" and not m.startswith("omnijax.sweep")}
        assert core <= allowed | extra, f"{name}.py imports {sorted(core - allowed - extra)}"
    # the reader sees relative imports at any depth (a function's own import counts too)
    probe = PACKAGE / "sweep" / "executors.py"
    assert {"omnijax.cell", "omnijax.__version__", "omnijax.sweep.schema"} <= imported_modules(probe, "omnijax.sweep")


def _literals(v) -> list[str]:
    """The ways a default's value may be written in source: 1500.0, 1500, 1e-06, 1e-6, 'x', "x"."""
    if isinstance(v, bool):
        return [repr(v)]
    if isinstance(v, str):
        return [repr(v), json.dumps(v)]
    out = {repr(v), f"{v:g}", re.sub(r"e([-+])0+(\d)", r"e\1\2", f"{v:g}")}
    if isinstance(v, float) and v.is_integer():
        out.add(str(int(v)))
    return sorted(out)


def test_each_default_is_written_once_in_the_defaults_table():
    # 'draw' (sensitivity: the draw whose key fixes the signs) shares its name with draw indices.
    tables = {**D.SIM, **D.LIMITS, **D.CRITERIA, **D.PASS, **D.BISECT,
              **{k: v for k, v in D.SENSITIVITY.items() if k != "draw"},
              **{k: v for k, v in D.AXES.items() if isinstance(v, (str, float))}}
    sources = {p: p.read_text() for p in sorted(PACKAGE.rglob("*.py")) if p.name != "defaults.py"}
    found = []
    for name, value in tables.items():
        if value is None:
            continue
        for lit in map(re.escape, _literals(value)):
            # a keyword default (name=lit, name: type = lit), a dict entry ("name": lit) or a .get fallback
            pat = re.compile(rf"\b{name}\b\s*(?::\s*[\w |.\[\]]+)?=\s*{lit}(?![\w.])|[\"']{name}[\"']\s*:\s*{lit}"
                             rf"(?![\w.])|\.get\([\"']{name}[\"'],\s*{lit}\)")
            found += [f"{p.relative_to(PACKAGE)}:{text.count(chr(10), 0, m.start()) + 1}: {m.group(0)}"
                      for p, text in sources.items() for m in pat.finditer(text)]
    assert not found, "defaults written outside omnijax/defaults.py:\n" + "\n".join(found)
    # omega_max's value, anywhere (comments and help texts too)
    assert [p.name for p, text in sources.items() if "1500" in text] == []
    assert "1500" in (PACKAGE / "defaults.py").read_text()


def test_every_setup_path_has_the_same_defaults():
    """The schema's, the boundary's and make_sim's evaluation window agree (5 s), as do the limits."""
    from omnijax import setup, simulate

    sw = sweep.check({"name": "x", "grid": {"config": ["hedral"]}})
    assert sw["sim"] == {**D.SIM, "control_dt": D.DT} and sw["limits"] == D.LIMITS and sw["criteria"] == D.CRITERIA
    sim = setup.make_sim("hedral", "smc")
    assert sim.eval_start * sim.dt_c == D.EVAL_START == cell.SimSettings().eval_start == 5.0
    view = simulate.cell_view()
    assert view["sim"]["eval_start"] == D.EVAL_START and view["limits"] == D.LIMITS


def test_cells_round_trip_and_unknown_keys_are_refused():
    cells = sweep.cells(sweep.load(SWEEPS / "paper_uif.yaml")) + sweep.cells(sweep.load(SWEEPS / "quick.yaml"))
    for d in cells:
        c = cell.Cell.from_dict(d)
        assert isinstance(c.sim, cell.SimSettings) and isinstance(c.perturbations, tuple)
        back = c.as_dict()
        assert {k: back[k] for k in d} == d
    with pytest.raises(ValueError, match=r"cell: unknown key\(s\) \['kapa'\]"):
        cell.Cell.from_dict({"config": "hedral", "kapa": 2.0})
    with pytest.raises(ValueError, match=r"sim: unknown key\(s\) \['durration'\]"):
        cell.Cell.from_dict({"config": "hedral", "sim": {"durration": 2.0}})
    with pytest.raises(AttributeError):  # frozen
        c.seed = 3


def test_validate_refuses_a_bisect_sweep_with_the_pid_controller(tmp_path, capsys):
    path = tmp_path / "pid.yaml"
    path.write_text(textwrap.dedent("""\
        name: pid_uif
        mode: bisect
        draws: 2
        chunk: 2
        grid:
          config: [hedral]
          controller: [pid]
          perturbations: [[mass]]
        """))
    assert cli.main(["validate", str(path)]) == cli.EXIT_FAILURE
    err = capsys.readouterr().err
    assert "grid.controller[0]: mode bisect: controller 'pid' has no robust gain" in err, err
    assert "kappa* and the UIF are undefined for it" in err


def test_a_float64_cell_leaves_jax_x64_as_it_was():
    c = dict(config="hedral", perturbations=["mass"], labels={"config": "hedral"},
             sim=dict(duration=0.01, dt=1e-3, eval_start=0.0, dtype="float64"))
    assert jax.config.jax_enable_x64  # tests/conftest.py: on for the whole test run
    with precision.x64(False):
        assert not jax.config.jax_enable_x64
        with pytest.raises(RuntimeError, match="float64 cell needs jax's float64 mode"):
            engine.build(c)  # outside run_chunk's scope, float64 arrays would silently be float32
        df = engine.run_chunk(c, np.arange(1))
        assert not jax.config.jax_enable_x64
        assert df["rms_pos"].dtype == np.float64 and df["status_name"].iloc[0] == "ok"
        assert isinstance(cell.check(c), tuple)  # validating builds the cell in the same scope
        assert not jax.config.jax_enable_x64
    assert jax.config.jax_enable_x64
