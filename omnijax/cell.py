"""The boundary between the sweep front door (``omnijax.sweep``) and the core.

The front door asks this module, and nothing else of the core, for

- names: ``configurations()``, ``controllers()``, ``maneuvers()``, ``maneuver_kinds()``,
  ``perturbation_kinds()``, ``allocations()``, ``attitudes()``, ``initial_states()``, ``dtypes()``,
  ``readings()``, ``param_names()``, ``param_values()``; the units of the registered columns,
  ``column_units()``;
- plug-ins: the installed ones (``omnijax.plugins``) are imported before any name is given, and
  ``plugins(modules)`` imports those a sweep names;
- defaults: those of ``omnijax.defaults`` that no section model holds (``PASS``, ``AXES``, ``SEED``,
  ``DRAWS``, ``CHUNK``, ``MODE``), re-exported;
- validation: ``configuration``, ``controller``, ``maneuver``, ``params``, ``perturbation_set``,
  ``pass_criterion``, ``require_robust_gain``, ``sensitivity_rows`` and ``check`` (a whole cell
  built, not compiled), each raising ``ValueError`` with the core's own message;
- running: ``run_rows`` (the rows of some draws of a cell) and ``device_count``.

A ``Cell`` is one cell's user-level settings, typed and frozen, and its sections are the models
the sweep file's model is built of (``omnijax.settings``, re-exported), from the blocks of
``omnijax.fields`` (re-exported: ``Section``, ``number``, ``Choice``, ``Checked``, ``refuse``, ...).
This module imports the core lazily: importing the front door does not start jax.
"""
from __future__ import annotations

from . import defaults as D, plugins as P
from .fields import (
    HERE as HERE,
    Checked as Checked,
    Choice as Choice,
    Section as Section,
    kind as kind,
    number as number,
    refuse as refuse,
)
from .settings import (
    MODES as MODES,
    BisectSettings as BisectSettings,
    Cell,
    CriteriaSettings as CriteriaSettings,
    FalsifySettings as FalsifySettings,
    LimitSettings as LimitSettings,
    SensitivitySettings as SensitivitySettings,
    SimSettings as SimSettings,
    TuneSettings as TuneSettings,
    allocations as allocations,
    attitudes as attitudes,
    dtypes as dtypes,
    initial_states as initial_states,
    readings as readings,
)

# The defaults, re-exported (the values live in omnijax.defaults only).
PASS, AXES, SEED, DRAWS, CHUNK, MODE = D.PASS, D.AXES, D.SEED, D.DRAWS, D.CHUNK, D.MODE
PLUGIN_MODULE_RE = P.MODULE_RE  # what a sweep's ``plugins`` entry looks like (a dotted module name)


# --- names ---------------------------------------------------------------------------------------

def configurations() -> list[str]:
    from . import configs

    P.load_installed()
    return sorted(configs.CONFIGS)


def controllers() -> list[str]:
    from . import control

    P.load_installed()
    return sorted(control.CONTROLLERS)


def maneuvers() -> list[str]:
    """The named maneuvers (m1..m4)."""
    from . import trajectories

    return sorted(trajectories.MANEUVERS)


def maneuver_kinds() -> list[str]:
    """The kinds of a maneuver mapping ({kind: sinusoid | hover | helix, ...})."""
    from . import trajectories

    return sorted(trajectories.BUILDERS)


def perturbation_kinds() -> dict:
    """{kind: (doc, unit, {option: (default, allowed values or None for a number)})}."""
    from . import perturbations

    P.load_installed()
    return {name: (k.doc, k.unit, {opt: (v, perturbations._choices(name, opt)) for opt, v in k.options.items()})
            for name, k in perturbations.KINDS.items()}


def param_names() -> tuple:
    from .params import Params

    return Params._fields


def param_values() -> dict:
    """The paper's parameter values (SI units), the defaults of the ``params`` axis."""
    from .params import PAPER

    return dict(PAPER)


def column_units() -> dict:
    """{column: unit} of the registered perturbation kinds (``{kind}_value``) and of the registered
    metrics that declare a unit."""
    from . import metrics, perturbations

    P.load_installed()
    out = {f"{n}_value": perturbations.KINDS[n].unit for n in perturbations.NAMES[len(perturbations.BUILT_IN):]}
    out.update({n: m.unit for n, m in metrics.EXTRA.items() if m.unit})
    return out


# --- validation ----------------------------------------------------------------------------------

def plugins(modules, where: str = "plugins") -> list[str]:
    """Import the installed plug-ins and the modules a sweep names (``omnijax.plugins``)."""
    P.load_installed()
    return P.load(modules, where)


def configuration(name: str) -> str:
    """The canonical name of a configuration ('Tilt-Hedral' -> 'tilt_hedral')."""
    from . import configs

    P.load_installed()
    return configs.get_config(name).name


def controller(name: str) -> str:
    from . import control

    P.load_installed()
    return control.get_controller(name)


def maneuver(spec):
    """A maneuver in canonical form: 'Maneuver 3' -> 'm3'; a mapping is checked and kept."""
    from . import trajectories

    trajectories.get_maneuver(spec)
    return trajectories.maneuver_key(spec) if isinstance(spec, str) else spec


def params(overrides: dict) -> dict:
    """Parameter overrides, checked (names, ranges)."""
    from .params import default_params

    default_params(**overrides)
    return overrides


def perturbation_set(specs, where: str = "perturbations", e_nominal: float | None = None) -> list:
    """The full specs (every option filled) of a perturbation set; ``e_nominal`` (m) defaults to
    the paper's eccentricity."""
    from . import perturbations
    from .params import PAPER

    P.load_installed()
    return perturbations.normalize(specs, where, PAPER["e"] if e_nominal is None else e_nominal)


def pass_criterion(d: dict | None) -> dict:
    """The pass criterion with its defaults filled (``bisect.PassCriterion``)."""
    from .bisect import PassCriterion

    return PassCriterion.from_dict(d).as_dict()


def has_robust_gain(name: str) -> bool:
    """Whether controller ``name`` declares a robust gain (the one kappa scales)."""
    from . import control

    P.load_installed()
    return control.robust_gain(name) is not None


def require_robust_gain(name: str) -> None:
    """Refuse a controller without a robust gain to bisect (ValueError naming it and why)."""
    from .bisect import require_robust_gain

    P.load_installed()
    require_robust_gain(name)


def sensitivity_rows(n_factors: int, samples: int) -> int:
    """Rows of a sensitivity cell's Saltelli design: N (D + 2)."""
    from .sensitivity import n_samples

    return n_samples(n_factors, samples)


def check(settings: dict | Cell):
    """Build a cell (validated, not compiled); returns its static part (cells with equal ones
    share one compiled rollout). Raises ValueError with what is wrong."""
    from . import engine, precision

    cell = Cell.from_dict(settings)
    with precision.scope(cell.sim.dtype):
        return engine.build(cell)[0]


def structure(settings: dict | Cell):
    """The static part of a cell's Sim with its numbers zeroed (``rollout.structure``): cells with
    equal ones fly the same compiled programs, whatever their durations, windows, rates and step sizes. Only
    the Sim is built (``engine.build_sim``): no inputs, so ``check`` is what validates a cell."""
    from . import engine
    from .rollout import structure as of

    return of(engine.build_sim(Cell.from_dict(settings))[0])


def physics_warnings(settings: dict | Cell) -> list[str]:
    """What is physically unsound about a cell that is valid (``perturbations.unsound``): each a
    reason and its fix. A sweep warns about them and still runs."""
    from . import configs, perturbations

    cell = Cell.from_dict(settings)
    control_dt = cell.sim.control_dt or cell.sim.dt
    servos = configs.get_config(cell.config).n_servos > 0
    return perturbations.unsound(list(cell.perturbations), control_dt, servos)


# --- running -------------------------------------------------------------------------------------

def warm(settings: dict | Cell, chunk: int, devices=None) -> None:
    """Compile (or load) the programs of a part of ``chunk`` draws of a cell (``engine.warm``)."""
    from . import engine

    engine.warm(Cell.from_dict(settings), chunk, devices=devices)


def calls(settings: dict | Cell, size: int) -> tuple[int, bool]:
    """(draws per runner call, kappa as [kappa_t, kappa_r]) of a cell's part of ``size`` (``engine.calls``)."""
    from . import engine

    return engine.calls(Cell.from_dict(settings), size)


def run_rows(settings: dict | Cell, draws, devices=None, chunk: int | None = None):
    """The rows (a DataFrame) of ``draws`` of a cell (``engine.run_chunk``)."""
    from . import engine

    return engine.run_chunk(Cell.from_dict(settings), draws, devices=devices, chunk=chunk)


def device_count(devices=None) -> int:
    """The devices a part is sharded over: ``devices``, or every local device."""
    from . import runner

    return len(runner.local_devices() if devices is None else devices)
