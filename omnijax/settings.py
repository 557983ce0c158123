"""One cell's user-level settings, typed and frozen: ``Cell`` and its sections (sim, limits,
criteria, bisect, sensitivity), defaults from ``omnijax.defaults``. ``Cell.from_dict`` reads the
JSON-able dict that ``sweep.expand`` writes (and the parts record), ``as_dict`` gives it back.
Plain dataclasses: importing this module does not start jax.
"""
from __future__ import annotations

from dataclasses import asdict, dataclass, field, fields

from . import defaults as D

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

    kappa_o: float = D.BISECT["kappa_o"]
    kappa_hi: float = D.BISECT["kappa_hi"]
    iterations: int = D.BISECT["iterations"]
    scan_points: int = D.BISECT["scan_points"]
    reading: str = D.BISECT["reading"]
    criterion_draws: int = D.BISECT["criterion_draws"]
    holdout: bool = D.BISECT["holdout"]
    beta: float = D.BISECT["beta"]


@dataclass(frozen=True)
class SensitivitySettings:
    """The Saltelli design (``omnijax.defaults.SENSITIVITY``)."""

    samples: int = D.SENSITIVITY["samples"]
    draw: int = D.SENSITIVITY["draw"]
    bootstrap: int = D.SENSITIVITY["bootstrap"]
    confidence: float = D.SENSITIVITY["confidence"]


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
    mode, sensitivity and pass in sensitivity mode), kappa, seed, the labels of its rows and the
    plug-in modules it needs."""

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
        d["plugins"] = list(self.plugins)
        return d
