"""The boundary between the sweep front door (``omnijax.sweep``) and the core.

The front door asks this module, and nothing else of the core, for

- names: ``configurations()``, ``controllers()``, ``maneuvers()``, ``maneuver_kinds()``,
  ``perturbation_kinds()``, ``allocations()``, ``attitudes()``, ``initial_states()``, ``dtypes()``,
  ``readings()``, ``param_names()``, ``param_values()``;
- defaults: the tables of ``omnijax.defaults`` (``SIM``, ``LIMITS``, ``CRITERIA``, ``PASS``,
  ``BISECT``, ``SENSITIVITY``, ``AXES``, ...), re-exported;
- validation: ``configuration``, ``controller``, ``maneuver``, ``params``, ``perturbation_set``,
  ``pass_criterion``, ``require_robust_gain``, ``sensitivity_rows`` and ``check`` (a whole cell
  built, not compiled), each raising ``ValueError`` with the core's own message;
- running: ``run_rows`` (the rows of some draws of a cell) and ``device_count``.

A ``Cell`` is one cell's user-level settings, typed and frozen; ``Cell.from_dict`` reads the
JSON-able dict that ``sweep.expand`` writes (and the parts record), ``as_dict`` gives it back.
This module imports the core lazily: importing the front door does not start jax.
"""
from __future__ import annotations

from dataclasses import asdict, dataclass, field, fields

from . import defaults as D

# The defaults, re-exported (the values live in omnijax.defaults only).
SIM, LIMITS, CRITERIA, PASS, BISECT, SENSITIVITY = D.SIM, D.LIMITS, D.CRITERIA, D.PASS, D.BISECT, D.SENSITIVITY
AXES, SEED, DRAWS, CHUNK, MODE = D.AXES, D.SEED, D.DRAWS, D.CHUNK, D.MODE

MODES = ("simulate", "bisect", "sensitivity")


@dataclass(frozen=True)
class SimSettings:
    """Time settings (static per compiled rollout): s, Hz."""

    duration: float = D.DURATION
    dt: float = D.DT
    control_dt: float | None = D.CONTROL_DT  # None: dt
    eval_start: float = D.EVAL_START
    disturbance_rate_hz: float = D.DISTURBANCE_RATE_HZ
    dtype: str = D.DTYPE
    initial: str = D.INITIAL
    allocation: str = D.ALLOCATION
    attitude: str = D.ATTITUDE


@dataclass(frozen=True)
class LimitSettings:
    """Actuator bounds (None: unbounded)."""

    omega_max: float | None = D.OMEGA_MAX  # rad/s
    angle_max_deg: float | None = D.ANGLE_MAX_DEG  # deg


@dataclass(frozen=True)
class CriteriaSettings:
    """Settling bands and failure thresholds (m, deg)."""

    settle_pos: float = D.SETTLE_POS
    settle_att_deg: float = D.SETTLE_ATT_DEG
    diverge_pos: float = D.DIVERGE_POS
    diverge_att_deg: float = D.DIVERGE_ATT_DEG
    min_cos_theta: float = D.MIN_COS_THETA


@dataclass(frozen=True)
class BisectSettings:
    """The gain search (``omnijax.defaults.BISECT`` says what each is)."""

    kappa_o: float = BISECT["kappa_o"]
    kappa_hi: float = BISECT["kappa_hi"]
    iterations: int = BISECT["iterations"]
    scan_points: int = BISECT["scan_points"]
    reading: str = BISECT["reading"]
    criterion_draws: int = BISECT["criterion_draws"]
    holdout: bool = BISECT["holdout"]
    beta: float = BISECT["beta"]


@dataclass(frozen=True)
class SensitivitySettings:
    """The Saltelli design (``omnijax.defaults.SENSITIVITY``)."""

    samples: int = SENSITIVITY["samples"]
    draw: int = SENSITIVITY["draw"]
    bootstrap: int = SENSITIVITY["bootstrap"]
    confidence: float = SENSITIVITY["confidence"]


_SECTIONS = dict(sim=SimSettings, limits=LimitSettings, criteria=CriteriaSettings, bisect=BisectSettings,
                 sensitivity=SensitivitySettings)


def _section(cls, given, name):
    given = dict(given or {})
    unknown = set(given) - {f.name for f in fields(cls)}
    if unknown:
        raise ValueError(f"{name}: unknown key(s) {sorted(unknown)}; expected some of {[f.name for f in fields(cls)]}")
    return cls(**given)


@dataclass(frozen=True)
class Cell:
    """One cell: configuration, controller, maneuver (name or mapping), parameter and gain
    overrides, perturbation specs, sections (sim, limits, criteria; bisect and pass in bisect
    mode, sensitivity and pass in sensitivity mode), kappa, seed, and the labels of its rows."""

    config: str
    controller: str = D.CONTROLLER
    maneuver: str | dict = D.MANEUVER
    params: dict = field(default_factory=dict)
    gains: dict = field(default_factory=dict)
    perturbations: tuple = ()
    sim: SimSettings = SimSettings()
    limits: LimitSettings = LimitSettings()
    criteria: CriteriaSettings = CriteriaSettings()
    mode: str = D.MODE
    kappa: float = D.KAPPA  # simulate mode; sensitivity mode: the designed kappa_o
    bisect: BisectSettings = BisectSettings()
    pass_criterion: dict = field(default_factory=dict)  # the 'pass' section (bisect.PassCriterion)
    sensitivity: SensitivitySettings = SensitivitySettings()
    seed: int = D.SEED
    labels: dict = field(default_factory=dict)
    cell_id: str | None = None

    @classmethod
    def from_dict(cls, d: dict) -> Cell:
        """A Cell from a sweep cell dict (``sweep.expand.cells``); missing keys take the defaults."""
        if isinstance(d, Cell):
            return d
        d = dict(d)
        if "config" not in d:
            raise ValueError("a cell needs its 'config'")
        if d.get("mode", D.MODE) not in MODES:
            raise ValueError(f"mode: expected one of {list(MODES)}, got {d['mode']!r}")
        out = {"pass_criterion": dict(d.pop("pass", None) or {})}
        if "perturbations" in d:
            out["perturbations"] = tuple(d.pop("perturbations") or ())
        for key, sec in _SECTIONS.items():
            if key in d:
                given = d.pop(key)
                out[key] = _section(sec, given, key)
        names = {f.name for f in fields(cls)}
        unknown = set(d) - names
        if unknown:
            raise ValueError(f"cell: unknown key(s) {sorted(unknown)}; expected some of {sorted(names)}")
        for key in ("params", "gains", "labels"):
            if key in d:
                d[key] = dict(d[key] or {})
        return cls(**d, **out)

    def as_dict(self) -> dict:
        """The JSON-able dict form (the keys of ``sweep.expand.cells``)."""
        d = asdict(self)
        d["pass"] = d.pop("pass_criterion")
        d["perturbations"] = list(self.perturbations)
        return d


# --- names ---------------------------------------------------------------------------------------

def configurations() -> list[str]:
    from . import configs

    return sorted(configs.CONFIGS)


def controllers() -> list[str]:
    from . import control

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

    return {name: (k.doc, k.unit, {opt: (v, perturbations._choices(name, opt)) for opt, v in k.options.items()})
            for name, k in perturbations.KINDS.items()}


def allocations() -> tuple:
    from .control.bounded import ALLOCATIONS

    return tuple(ALLOCATIONS)


def attitudes() -> tuple:
    from .attitude import ATTITUDES

    return ATTITUDES


def initial_states() -> tuple:
    from .rollout import INITIAL_STATES

    return INITIAL_STATES


def dtypes() -> tuple:
    return ("float32", "float64")


def readings() -> tuple:
    """The readings of kappa in a bisection: one scale, or [kappa_t, kappa_r]."""
    from .bisect import READINGS

    return READINGS


def param_names() -> tuple:
    from .params import Params

    return Params._fields


def param_values() -> dict:
    """The paper's parameter values (SI units), the defaults of the ``params`` axis."""
    from .params import PAPER

    return dict(PAPER)


# --- validation ----------------------------------------------------------------------------------

def configuration(name: str) -> str:
    """The canonical name of a configuration ('Tilt-Hedral' -> 'tilt_hedral')."""
    from . import configs

    return configs.get_config(name).name


def controller(name: str) -> str:
    from . import control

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

    return perturbations.normalize(specs, where, PAPER["e"] if e_nominal is None else e_nominal)


def pass_criterion(d: dict | None) -> dict:
    """The pass criterion with its defaults filled (``bisect.PassCriterion``)."""
    from .bisect import PassCriterion

    return PassCriterion.from_dict(d).as_dict()


def has_robust_gain(name: str) -> bool:
    """Whether controller ``name`` declares a robust gain (the one kappa scales)."""
    from . import control

    return control.robust_gain(name) is not None


def require_robust_gain(name: str) -> None:
    """Refuse a controller without a robust gain to bisect (ValueError naming it and why)."""
    from .bisect import require_robust_gain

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


def physics_warnings(settings: dict | Cell) -> list[str]:
    """What is physically unsound about a cell that is valid (``perturbations.unsound``): each a
    reason and its fix. A sweep warns about them and still runs."""
    from . import configs, perturbations

    cell = Cell.from_dict(settings)
    control_dt = cell.sim.control_dt or cell.sim.dt
    servos = configs.get_config(cell.config).n_servos > 0
    return perturbations.unsound(list(cell.perturbations), control_dt, servos)


# --- running -------------------------------------------------------------------------------------

def run_rows(settings: dict | Cell, draws, devices=None, chunk: int | None = None):
    """The rows (a DataFrame) of ``draws`` of a cell (``engine.run_chunk``)."""
    from . import engine

    return engine.run_chunk(Cell.from_dict(settings), draws, devices=devices, chunk=chunk)


def device_count(devices=None) -> int:
    """The devices a part is sharded over: ``devices``, or every local device."""
    from . import runner

    return len(runner.local_devices() if devices is None else devices)
