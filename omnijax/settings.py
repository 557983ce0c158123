"""One cell's user-level settings, typed and frozen: ``Cell`` and the models of its sections
(sim, limits, criteria; bisect, sensitivity, falsify and tune, one per mode that has settings), declared once:
the sweep file's model (``omnijax.sweep.model``) checks its sections with them, the JSON Schema
of ``omnijax schema`` is generated from them, and their defaults come from ``omnijax.defaults``.
``Cell.from_dict`` reads the JSON-able dict that ``sweep.expand`` writes (and the parts record),
``as_dict`` gives it back. Importing this module does not start jax.
"""
from __future__ import annotations

import copy
from dataclasses import dataclass, field, fields
from typing import Annotated

from pydantic import AfterValidator, Field, model_validator

from . import defaults as D
from .fields import Choice, Flag, NonNegative, Positive, PositiveOrNone, Section, number, refuse

MODES = ("simulate", "bisect", "sensitivity", "falsify", "tune")


# --- the allowed values of the choices (read from the core when a value is checked) ---------------

def dtypes() -> tuple:
    return ("float32", "float64")


def initial_states() -> tuple:
    from .rollout import INITIAL_STATES

    return INITIAL_STATES


def allocations() -> tuple:
    from .control.bounded import ALLOCATIONS

    return tuple(ALLOCATIONS)


def attitudes() -> tuple:
    from .attitude import ATTITUDES

    return ATTITUDES


def readings() -> tuple:
    """The readings of kappa in a bisection: one scale, or [kappa_t, kappa_r]."""
    from .bisect import READINGS

    return READINGS


# --- the sections --------------------------------------------------------------------------------

class SimSettings(Section):
    """Time settings, shared by all cells (static per compiled rollout): s, Hz."""

    duration: Positive = Field(D.DURATION, description="s, length of each flight")
    dt: Positive = Field(D.DT, description="s, plant (RK4) step")
    control_dt: Positive = Field(D.CONTROL_DT, description="s, control period, a whole multiple of dt (default: dt)")
    eval_start: NonNegative = Field(D.EVAL_START, description="s, start of the evaluation window of the metrics")
    disturbance_rate_hz: Positive = Field(D.DISTURBANCE_RATE_HZ, description="Hz, redraw rate of the disturbance")
    dtype: Annotated[str, Choice(dtypes)] = D.DTYPE
    initial: Annotated[str, Choice(initial_states)] = Field(
        D.INITIAL, description="reference: start on x_d(0), x_d'(0); rest: at x_d(0), at rest")
    allocation: Annotated[str, Choice(allocations)] = Field(
        D.ALLOCATION, description="min_norm: the paper's G_b^+ w; bounded: within the actuator ranges; "
                                  "bounded_rate: also within the rate limits over one control period")
    attitude: Annotated[str, Choice(attitudes)] = Field(
        D.ATTITUDE, description="euler: the paper's Z-Y-X angles (singular at theta = +-90 deg); so3: unit "
                                "quaternion state and SO(3) attitude errors (docs/SO3.md)")

    def filled(self) -> dict:
        """The dict form with control_dt given (dt when it is not)."""
        return {**self.model_dump(), "control_dt": self.dt if self.control_dt is None else self.control_dt}


class LimitSettings(Section):
    """Actuator limits (null: unbounded)."""

    omega_max: PositiveOrNone = Field(D.OMEGA_MAX, description="rad/s, rotor speed bound, omega in [0, omega_max]")
    angle_max_deg: PositiveOrNone = Field(D.ANGLE_MAX_DEG, description="deg, servo angle bound")


class CriteriaSettings(Section):
    """Settling bands and failure thresholds (m, deg)."""

    settle_pos: Positive = Field(D.SETTLE_POS, description="m, settling band on |p - p_d|")
    settle_att_deg: Positive = Field(D.SETTLE_ATT_DEG, description="deg, settling band on |o - o_d|")
    diverge_pos: Positive = Field(D.DIVERGE_POS, description="m, a draw beyond this position error has diverged")
    diverge_att_deg: Positive = Field(D.DIVERGE_ATT_DEG, description="deg, a draw beyond this attitude error has "
                                                                     "diverged")
    min_cos_theta: Positive = Field(D.MIN_COS_THETA, description="below this |cos theta| the Euler kinematics are "
                                                                 "singular")


B = D.BISECT


class BisectSettings(Section):
    """The gain search of mode bisect (``omnijax.defaults.BISECT`` says what each is)."""

    REPLACED = {"kappa_lo": "replaced by bisect.kappa_o, the designed gain scale (default 1): the search starts "
                            "there, so UIF = kappa*_n / kappa_o >= 1"}

    kappa_o: Positive = Field(B["kappa_o"], description="the designed gain scale: the search starts there")
    kappa_hi: Positive = Field(B["kappa_hi"], description="top of the bracket, > kappa_o")
    iterations: number(ge=1, integer=True) = Field(B["iterations"], description="bisection steps")
    scan_points: number(ge=2, integer=True) = Field(B["scan_points"], description="points of the bracket scan")
    reading: Annotated[str, Choice(readings)] = Field(B["reading"], description="scalar: one kappa; vector: "
                                                                                "[kappa_t, kappa_r]")
    criterion_draws: number(ge=0, integer=True) = Field(B["criterion_draws"], description="draws of the "
                                                        "criterion-sensitivity searches; 0: none")
    holdout: Flag = Field(B["holdout"], description="check the certificate on a held-out batch of as many draws")
    beta: number(gt=0, lt=1) = Field(B["beta"], description="confidence parameter of the certificate")

    @model_validator(mode="after")
    def _bracket(self):
        if not self.kappa_o < self.kappa_hi:
            refuse(f"expected a number > bisect.kappa_o = {self.kappa_o}, got {self.kappa_hi!r}", key="kappa_hi")
        return self


def _power_of_2(n: int) -> int:
    if n & (n - 1):
        refuse(f"expected a power of 2 (Saltelli's Sobol' sequence), got {n!r}")
    return n


S = D.SENSITIVITY


class SensitivitySettings(Section):
    """The Saltelli design and Sobol' indices of mode sensitivity (``omnijax.defaults.SENSITIVITY``)."""

    samples: Annotated[number(ge=2, integer=True), AfterValidator(_power_of_2)] = Field(
        S["samples"], description="N, base samples (a power of 2): N (D + 2) rows per cell for D factors")
    draw: number(ge=0, integer=True) = Field(S["draw"], description="the draw whose key fixes signs and structure")
    bootstrap: number(ge=1, integer=True) = Field(S["bootstrap"], description="bootstrap resamples of the indices")
    confidence: number(gt=0, lt=1) = Field(S["confidence"], description="level of their intervals")


F = D.FALSIFY


def _at_most_1(v):
    if v > 1:
        refuse(f"expected a number in (0, 1] (the search box is [0, 1]^D), got {v!r}")
    return v


class FalsifySettings(Section):
    """The worst-case search of mode falsify (``omnijax.falsify``, ``omnijax.defaults.FALSIFY``)."""

    budget: number(ge=2, integer=True) = Field(
        F["budget"], description="draws the search flies (a multiple of the population: one call per generation)")
    monte_carlo: number(ge=0, integer=True) = Field(
        F["monte_carlo"], description="plain Monte Carlo draws flown beside the search")
    population: number(ge=2, integer=True) = Field(F["population"], description="CMA-ES candidates per generation")
    sigma0: Annotated[number(gt=0), AfterValidator(_at_most_1)] = Field(
        F["sigma0"], description="CMA-ES initial step size, quantile units (the search box is [0, 1]^D)")



T = D.TUNE


def _below_1(v):
    if v >= 1:
        refuse(f"expected a fraction in [0, 1), got {v!r}")
    return v


class TuneSettings(Section):
    """The robust-gain design of mode tune (``omnijax.tune``, ``omnijax.defaults.TUNE``)."""

    kappa_o: Positive = Field(T["kappa_o"], description="the designed gain scale: the baseline flies there; "
                                                        "the bottom of the box")
    kappa_hi: Positive = Field(T["kappa_hi"], description="top of the box of kappa_t and kappa_r, > kappa_o")
    train: number(ge=1, integer=True) = Field(T["train"], description="training draws every candidate flies")
    holdout: number(ge=1, integer=True) = Field(T["holdout"], description="held-out draws of the certificate")
    population: number(ge=2, integer=True) = Field(T["population"], description="candidates per runner call (the "
                                                   "scalar scan's points, the CMA-ES population)")
    scan_rounds: number(ge=1, integer=True) = Field(T["scan_rounds"], description="rounds of the scalar scan")
    generations: number(ge=0, integer=True) = Field(T["generations"], description="CMA-ES generations")
    sigma0: Annotated[number(gt=0), AfterValidator(_at_most_1)] = Field(
        T["sigma0"], description="CMA-ES initial step size, in units of the box's log width")
    epsilon: Annotated[NonNegative, AfterValidator(_below_1)] = Field(
        T["epsilon"], description="fraction of training draws allowed to fail, in [0, 1)")
    margin: NonNegative = Field(T["margin"], description="margin a training draw must keep to count as passing "
                                                        "(fraction of its tolerance)")
    confidence: number(gt=0, lt=1) = Field(T["confidence"], description="one-sided Clopper-Pearson level of the "
                                                                        "certified pass fraction")

    @model_validator(mode="after")
    def _box(self):
        if not self.kappa_o < self.kappa_hi:
            refuse(f"expected a number > tune.kappa_o = {self.kappa_o}, got {self.kappa_hi!r}", key="kappa_hi")
        return self

    def rows(self) -> int:
        """Rows per cell: every candidate's training draws, then the held-out draws of the tuned and
        the scalar gains (``omnijax.tune``)."""
        return (self.scan_rounds + self.generations) * self.population * self.train + 2 * self.holdout

SECTIONS = dict(sim=SimSettings, limits=LimitSettings, criteria=CriteriaSettings, bisect=BisectSettings,
                sensitivity=SensitivitySettings, falsify=FalsifySettings, tune=TuneSettings)


def _section(cls, given, name):
    given = dict(given or {})
    unknown = set(given) - set(cls.model_fields)
    if unknown:
        raise ValueError(f"{name}: unknown key(s) {sorted(unknown)}; expected some of {list(cls.model_fields)}")
    return cls(**given)


@dataclass(frozen=True)
class Cell:
    """One cell: configuration, controller, maneuver (name or mapping), parameter and gain
    overrides, perturbation specs, sections (sim, limits, criteria; bisect and pass in bisect
    mode, sensitivity and pass in sensitivity mode, falsify and pass in falsify mode, tune and pass in
    tune mode), kappa,
    seed, the labels of its rows and the plug-in modules it needs."""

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
    falsify: FalsifySettings = FalsifySettings()
    tune: TuneSettings = TuneSettings()
    seed: int = D.SEED
    labels: dict = field(default_factory=dict)
    cell_id: str | None = None
    plugins: tuple = ()  # modules to import before the cell is built (``omnijax.plugins``)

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
        for key in ("perturbations", "plugins"):
            if key in d:
                out[key] = tuple(d.pop(key) or ())
        for key, sec in SECTIONS.items():
            if key in d:
                out[key] = _section(sec, d.pop(key), key)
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
        d = {f.name: copy.deepcopy(getattr(self, f.name)) for f in fields(self)}
        d.update({key: getattr(self, key).model_dump() for key in SECTIONS})
        d["pass"] = d.pop("pass_criterion")
        d["perturbations"] = list(self.perturbations)
        d["plugins"] = list(self.plugins)
        return d
