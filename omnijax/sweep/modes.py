"""The modes of a sweep file, one entry each: the sections it reads (each a model of
``omnijax.settings``, or the pass criterion, with its defaults), the table its report shows by
default, the rules it sets on the grid. Adding a mode: its settings model (``omnijax.settings``,
with a field on ``Cell`` and its name in ``MODES``), its entry here, a field for it on
``model.Sweep``.
"""
from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

from .. import cell as core
from ..cell import BisectSettings, FalsifySettings, SensitivitySettings, TuneSettings, refuse


@dataclass(frozen=True)
class Mode:
    """What a mode adds to a sweep file (see the module docstring); ``expand.cells`` gives each
    cell the mode's sections."""

    sections: dict = field(default_factory=dict)  # {key: a function of no argument: its defaults}
    table: str = "metrics"
    rules: Callable | None = None  # rules(sweep): refuses what the mode cannot run
    kappa: bool = True  # whether its cells fly the kappa of their axes (bisect: the search finds kappa)


def _axes(sweep):
    return [("grid", sweep.grid.values()), ("zip", sweep.zip.values())]


def _gain_search(sweep, mode: str, finds: str):
    """A search for the gain: no kappa axis (the search finds it), controllers with a robust gain."""
    for sec, axes in _axes(sweep):
        if "kappa" in axes:
            refuse(f"not used with mode: {mode} (the search finds {finds}); set {mode}.kappa_o (the designed gain) "
                   f"and {mode}.kappa_hi instead", path=f"{sec}.kappa")
        for i, c in enumerate(axes.get("controller", [])):
            try:
                core.require_robust_gain(c)
            except ValueError as err:
                refuse(f"mode {mode}: {err}", path=f"{sec}.controller[{i}]")


def _one_part(sweep, mode: str, rows: int, why: str):
    """A cell's rows, set by the mode's section (``why``: how), flown in one part."""
    if "draws" in sweep.model_fields_set and sweep.draws != rows:
        refuse(f"set by {why} in mode {mode}: {rows} rows per cell; remove it (got {sweep.draws!r})", path="draws")
    sweep.draws = rows
    if "chunk" in sweep.model_fields_set and sweep.chunk < rows:
        refuse(f"mode {mode} flies a cell's search in one part: expected chunk >= {rows}, got {sweep.chunk!r}",
               path="chunk")
    sweep.chunk = max(sweep.chunk, rows)


def _bisect_rules(sweep):
    """The search finds kappa; its controllers have a robust gain; a cell's draws are in one part."""
    _gain_search(sweep, "bisect", "kappa")
    if sweep.chunk < sweep.draws:
        refuse(f"mode bisect needs every draw of a cell in one part (the certificate and the held-out check are "
               f"statements about all of them): expected chunk >= draws = {sweep.draws}, got {sweep.chunk}",
               path="chunk")


def _ranged(mag) -> bool:
    return isinstance(mag, dict) and (("uniform" in mag and mag["uniform"][0] < mag["uniform"][1])
                                      or ("normal" in mag and mag["normal"][1] > 0))


def _sensitivity_rules(sweep):
    """Every perturbation set is a list of factors, each varied over a range, as many in each set;
    the draws are the rows of the Saltelli design (set here)."""
    sets = [(f"{sec}.perturbations[{i}]", v) for sec, axes in _axes(sweep)
            for i, v in enumerate(axes.get("perturbations", []))] or [("grid.perturbations", [])]
    n_factors = set()
    for path, specs in sets:
        if not specs:
            refuse("mode sensitivity needs a perturbation set with at least one kind (the factors); the nominal "
                   "set [] has none", path=path)
        for j, spec in enumerate(core.perturbation_set(specs, path)):
            if not _ranged(spec["magnitude"]):
                refuse(f"mode sensitivity varies every factor over its range: expected {{uniform: [lo, hi]}} with "
                       f"lo < hi or {{normal: [mean, std]}} with std > 0, got {spec['magnitude']!r}",
                       path=f"{path}[{j}].magnitude")
        n_factors.add(len(specs))
    if len(n_factors) > 1:
        refuse(f"mode sensitivity: every perturbation set needs the same number of kinds (one Saltelli design per "
               f"sweep), got {sorted(n_factors)}", path="grid.perturbations")
    rows = core.sensitivity_rows(n_factors.pop(), sweep.sensitivity.samples)
    if "draws" in sweep.model_fields_set and sweep.draws != rows:
        refuse(f"set by sensitivity.samples in mode sensitivity: N (D + 2) = {rows} rows per cell; remove it "
               f"(got {sweep.draws!r})", path="draws")
    sweep.draws = rows


def _falsify_rules(sweep):
    """A cell's rows are its Monte Carlo draws and the search's, in one part (set here); the
    budget is whole generations."""
    f = sweep.falsify
    if f.budget % f.population:
        refuse(f"expected a multiple of falsify.population = {f.population} (one generation per runner call), "
               f"got {f.budget!r}", path="falsify.budget")
    _one_part(sweep, "falsify", f.monte_carlo + f.budget, "falsify.monte_carlo + falsify.budget")


def _tune_rules(sweep):
    """The search finds the gains (no kappa axis) of a controller with a robust gain; a cell's rows
    are all its candidates' training draws and the held-out ones, in one part (set here)."""
    _gain_search(sweep, "tune", "kappa_t and kappa_r")
    _one_part(sweep, "tune", sweep.tune.rows(), "the tune section, (scan_rounds + generations) x population x train "
              "+ 2 x holdout,")


def _pass() -> dict:
    return core.pass_criterion(None)


MODES = {"simulate": Mode(),
         "bisect": Mode({"pass": _pass, "bisect": BisectSettings}, "uif", _bisect_rules, kappa=False),
         "sensitivity": Mode({"pass": _pass, "sensitivity": SensitivitySettings}, "sensitivity", _sensitivity_rules),
         "falsify": Mode({"pass": _pass, "falsify": FalsifySettings}, "falsify", _falsify_rules),
         "tune": Mode({"pass": _pass, "tune": TuneSettings}, "tune", _tune_rules, kappa=False)}
assert tuple(MODES) == core.MODES, "a mode is named in omnijax.settings.MODES and has its entry here"
