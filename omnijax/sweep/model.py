"""The sweep file, declared once as pydantic models: ``Sweep`` (its top-level keys), its sections
(``omnijax.settings``: sim, limits, criteria, bisect, sensitivity, falsify, tune; ``axes``: grid and zip) and
the rules of its modes (``modes``). ``Sweep.model_validate(raw).normalized()`` is the normalized
sweep; ``json_schema`` turns ``Sweep.model_json_schema()`` into the schema of ``omnijax schema``.
"""
from __future__ import annotations

import re
from typing import Annotated, ClassVar

from pydantic import ConfigDict, Field, model_validator

from .. import cell as core
from ..cell import (
    HERE,
    BisectSettings,
    Checked,
    Choice,
    CriteriaSettings,
    FalsifySettings,
    LimitSettings,
    Section,
    SensitivitySettings,
    SimSettings,
    TuneSettings,
    kind,
    number,
    refuse,
)
from .axes import Grid, Zip
from .modes import MODES

NAME_RE = re.compile(r"^[A-Za-z0-9_-]+$")
TABLES = ("metrics", "npcf", "uif", "sensitivity", "falsify", "tune")
NUMBER_OR_NULL = {"type": ["number", "null"]}


def _name(v):
    if not isinstance(v, str) or not NAME_RE.match(v):
        refuse(f"expected a name of letters, digits, '_' or '-', got {v!r}")
    return v


def _text(v):
    if not isinstance(v, str):
        refuse(f"expected a string, got {kind(v)}")
    return v


def _folder(v):
    if not isinstance(v, str) or not v.strip():
        refuse(f"expected a folder path, got {kind(v)} {v!r}")
    return v


Name = Annotated[str, Checked(_name, lambda: {"type": "string", "pattern": NAME_RE.pattern})]
Text = Annotated[str, Checked(_text, lambda: {"type": "string"})]
Folder = Annotated[str, Checked(_folder, lambda: {"type": "string"})]
Plugins = Annotated[list, Checked(lambda v: core.plugins(v, HERE), lambda: {
    "type": "array", "items": {"type": "string", "pattern": core.PLUGIN_MODULE_RE.pattern}})]
Pass = Annotated[dict, Checked(core.pass_criterion, lambda: {  # the model is bisect.PassCriterion
    "type": "object", "properties": {k: NUMBER_OR_NULL for k in core.PASS}, "additionalProperties": True})]
Count = number(gt=0, integer=True)


class Report(Section):
    """What ``omnijax report`` shows."""

    table: Annotated[str, Choice(TABLES)] = Field(None, description="default: the mode's table (metrics, uif, "
                                                                    "sensitivity, falsify, tune)")


class Sweep(Section):
    """A grid of cells (configuration x controller x maneuver x parameters x perturbation sets x
    gains x kappa) and Monte Carlo draws per cell; see sweeps/README.md."""

    model_config = ConfigDict(frozen=False)
    MISSING: ClassVar[dict[str, str]] = {"name": "every sweep needs a name ([A-Za-z0-9_-]+)",
                                         "grid": "a sweep needs a grid with at least 'config'"}

    name: Name = Field(description="names the sweep and its folder")
    description: Text = ""
    plugins: Plugins = Field([], description="modules to import first: they register airframes, controllers, "
                                             "perturbation kinds or metrics (installed plug-ins are imported "
                                             "without this)")
    seed: number(ge=0, integer=True) = core.SEED
    draws: Count = Field(core.DRAWS, description="Monte Carlo draws per cell")
    chunk: Count = Field(core.CHUNK, description="draws per part file")
    mode: Annotated[str, Choice(tuple(MODES))] = core.MODE
    sim: SimSettings = SimSettings()
    limits: LimitSettings = LimitSettings()
    criteria: CriteriaSettings = CriteriaSettings()
    pass_: Pass = Field(None, alias="pass", description="when a run passes (bisect, sensitivity, falsify, tune)")
    bisect: BisectSettings = Field(None, description="the gain search (mode bisect)")
    sensitivity: SensitivitySettings = Field(None, description="Sobol' indices (mode sensitivity)")
    falsify: FalsifySettings = Field(None, description="the worst-case search (mode falsify)")
    tune: TuneSettings = Field(None, description="the robust-gain design (mode tune)")
    grid: Grid
    zip: Zip = Zip()
    output: Folder = Field(None, description="results folder inside the working directory (--out: anywhere); "
                                             "default: results/<name>")
    report: Report = Report()

    @classmethod
    def _field(cls, key: str) -> str:
        """The field of a key of the file ('pass' -> 'pass_')."""
        return next(name for name, f in cls.model_fields.items() if (f.alias or name) == key)

    @model_validator(mode="before")
    @classmethod
    def _required(cls, v):
        for key, why in cls.MISSING.items():
            if isinstance(v, dict) and key not in v:
                refuse(f"missing; {why}", path=key)
        return v

    @model_validator(mode="after")
    def _rules(self):
        """The rules across sections: a mode's sections and no other's (its defaults filled), the
        zipped lists, a kappa axis only for a controller with a robust gain, the mode's own rules."""
        mode = MODES[self.mode]
        for key in dict.fromkeys(k for spec in MODES.values() for k in spec.sections):
            name = self._field(key)
            if key in mode.sections:
                if getattr(self, name) is None:
                    setattr(self, name, mode.sections[key]())
            elif name in self.model_fields_set:
                users = [m for m, spec in MODES.items() if key in spec.sections]
                listed = users[0] if len(users) == 1 else f"{', '.join(users[:-1])} or {users[-1]}"
                refuse(f"only used with mode: {listed} (this sweep has mode: {self.mode})", path=key)
        self._zip_rules()
        self._kappa_rule()
        if mode.rules:
            mode.rules(self)
        return self

    def _zip_rules(self):
        grid, zipped = self.grid.values(), self.zip.values()
        for axis in zipped:
            if axis in grid:
                refuse("also in grid; an axis is either crossed (grid) or zipped (zip)", path=f"zip.{axis}")
        lengths = {axis: len(v) for axis, v in zipped.items()}
        if len(set(lengths.values())) > 1:
            refuse(f"zipped lists must have equal lengths, got {lengths}", path="zip")
        if "config" not in grid and "config" not in zipped:
            refuse("missing; list at least one configuration (e.g. [hedral])", path="grid.config")

    def _kappa_rule(self):
        """A kappa axis scales the robust gain: a controller without one would ignore it."""
        for sec in ("grid", "zip"):
            axes = getattr(self, sec).values()
            kappas, ctrls = axes.get("kappa", []), axes.get("controller", [])
            pairs = zip(ctrls, kappas) if sec == "zip" else ((c, k) for c in ctrls for k in kappas)
            for c, k in pairs:
                if k != 1 and not core.has_robust_gain(c):
                    refuse(f"controller {c!r} has no robust gain, so kappa = {k!r} would be ignored; drop the kappa "
                           "axis for it or fly controller 'smc'", path=f"{sec}.kappa")

    def normalized(self) -> dict:
        """The normalized sweep: a plain JSON-able dict, every section present with its defaults
        filled, the mode's sections only, ``plugins`` only when some are named (so that the hashes
        of sweeps without plug-ins stay as they were)."""
        mode = MODES[self.mode]
        out = dict(name=self.name, description=self.description, mode=self.mode, seed=self.seed, draws=self.draws,
                   chunk=self.chunk, sim=self.sim.filled(), limits=self.limits.model_dump(),
                   criteria=self.criteria.model_dump())
        for key in mode.sections:
            value = getattr(self, self._field(key))
            out[key] = dict(value) if isinstance(value, dict) else value.model_dump()
        out.update(grid=self.grid.values(), zip=self.zip.values(),
                   output=f"results/{self.name}" if self.output is None else self.output,
                   report={"table": self.report.table or mode.table})
        if self.plugins:
            out["plugins"] = list(self.plugins)
        return out
