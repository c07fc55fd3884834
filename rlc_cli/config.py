"""The run config: what a run is made of, checked before anything runs.

The config of each plant, controller, uncertainty model and scenario is declared beside its class (its `Config`);
`rlc_cli.registry` finds them, and this module assembles them into `RunConfig` (a discriminated union per group,
built-in names plus `_target_` plugins), adds the runner/logging sections, the checks that span groups and the error
formatting. `validate(dict) -> RunConfig` raises `ConfigError` (a Hydra CompactHydraException: printed without a
traceback) whose message names every offending field with its value. The CLI validates every job of a sweep before
Hydra creates a directory, and the job validates again (the same function) before it simulates.
"""

from __future__ import annotations

import math
import re
from typing import Annotated, Literal, Optional, Union

import numpy as np
from hydra.errors import CompactHydraException
from pydantic import (BaseModel, ConfigDict, Discriminator, Field, Tag, ValidationError, field_validator,
                      model_validator)

from . import registry
from .core.schema import MPCBase, Model, load_target, plural, weight_size  # noqa: F401 - load_target: re-exported


class ConfigError(CompactHydraException):
    """An invalid configuration (message names the field and the value)."""


class Refused(ConfigError):
    """A valid configuration that the method cannot fly on this plant, for a measured reason (an infeasible offline
    design, X0's vertices in 12 dimensions): a single run exits 2 with the reason; a sweep records the job as
    REFUSED with it and runs the others (a refusal in a comparison matrix is a result, docs/outputs.md)."""


def preflight_key(rc) -> str:
    """What the preflight's checks depend on (plant, uncertainty, controller, scenario, runner.cache_dir,
    logging.tube_states) as one string: jobs with the same key share one check, and a REFUSED job is found by it."""
    import json
    return json.dumps([rc.plant.model_dump(), rc.uncertainty.model_dump(), rc.controller.model_dump(),
                       rc.scenario.model_dump(), rc.runner.cache_dir, rc.logging.tube_states],
                      sort_keys=True, default=str)


REFUSED_ENV = "RLC_REFUSED"  # {preflight_key: reason} of a sweep's refused jobs, set by `rlc run -m` for its jobs
SWEEP_ENV = "RLC_SWEEP_ID"  # the id `rlc run -m` gives its sweep, recorded in every job's meta.json (sweep_id)


class PluginCfg(BaseModel):
    """A class from any importable package: `_target_: pkg.module.Class` plus the class's own settings, which its
    `Config` (a pydantic model, optional) validates."""

    model_config = ConfigDict(extra="allow", frozen=True, populate_by_name=True)
    target: str = Field(alias="_target_")
    name: str
    description: str = ""

    def settings(self):
        return load_settings(self)




def load_settings(cfg: "PluginCfg"):
    """The plugin's settings validated by its class's `Config` model (or a plain namespace without one)."""
    from types import SimpleNamespace
    cls = load_target(cfg.target)
    data = {k: v for k, v in (cfg.model_extra or {}).items()}
    data.update(name=cfg.name, description=cfg.description)
    model = getattr(cls, "Config", None)  # allow: the plugin's optional settings model (docs/extending.md 3.2)
    if isinstance(model, type) and issubclass(model, BaseModel):
        if model.model_config.get("extra") == "forbid":  # name/description are rlc's, pass them only if declared
            for k in ("name", "description"):
                if k not in model.model_fields:
                    data.pop(k)
        try:
            return model.model_validate(data)
        except ValidationError as e:
            err = e.errors()[0]
            loc = ".".join(str(p) for p in err["loc"]) or "<root>"
            raise ValueError(f"{loc}: {err['msg']} (got {err.get('input')!r})") from None
    for key, value in data.items():  # no schema: every number at least finite (core.schema.Model refuses inf/nan)
        bad = _nonfinite(value)
        if bad is not None:
            raise ValueError(f"{key}: must hold finite numbers (got {bad!r}; the class declares no Config that "
                             "says inf or nan means something)")
    return SimpleNamespace(**data)


def _nonfinite(value):
    """The first inf/nan float in a (nested) value, else None."""
    if isinstance(value, float):
        return None if math.isfinite(value) else value
    items = value.values() if isinstance(value, dict) else value if isinstance(value, (list, tuple)) else ()
    for v in items:
        bad = _nonfinite(v)
        if bad is not None:
            return bad
    return None


def _tag(builtin: set[str]):
    def pick(v):
        d = v if isinstance(v, dict) else dict(vars(v)) if isinstance(v, BaseModel) else {}
        if isinstance(v, PluginCfg) or "_target_" in d:
            return "plugin"
        name = d.get("name")
        return name if isinstance(name, str) and name in builtin else "unknown"  # a list or a dict: unknown
    return pick


def _union(group: str, plugin: bool):
    """The discriminated union of a group's built-in configs (tag: `name`), plus `_target_` plugins."""
    entries = registry.builtins(group)
    members = [Annotated[e.config, Tag(n)] for n, e in entries.items()]
    if plugin:
        members.append(Annotated[PluginCfg, Tag("plugin")])
    return Annotated[Union[tuple(members)], Discriminator(
        _tag(set(entries)), custom_error_type=f"unknown_{group}",
        custom_error_message=f"unknown {group}: give a built-in name" + (" or a _target_ class" if plugin else ""))]


Plant = _union("plant", plugin=True)
Controller = _union("controller", plugin=True)
Uncertainty = _union("uncertainty", plugin=False)
Scenario = _union("scenario", plugin=False)
# what the classes declare (their specs, core.contracts), read once
TUBE_CONTROLLERS = registry.names("controller", lambda e: e.spec.offline_design == "tube")
PARAMETER_TEXT = {"constant": "a constant parameter (a set Theta_0)", "periodic": "a periodic parameter",
                  "partitioned": "a state-dependent parameter (learned per partition)", "none": "no parameter set"}


class RunnerCfg(Model):
    name: str = "default"
    description: str = ""
    iterations: Annotated[int, Field(ge=1, le=100000)] = 1
    steps: Annotated[int, Field(ge=1, le=10_000_000)] = 150
    reset: Literal["reset", "continuous"] = "reset"
    progress: Literal["auto", "always", "never"] = "auto"
    cache_dir: Optional[str] = "runs/.cache"
    overwrite: bool = False  # replace a run already in the run directory (its files are removed first)


class LoggingCfg(Model):
    name: str = "default"
    description: str = ""
    parquet: bool = True
    rerun: bool = True
    rerun_horizon: bool = True  # log the predicted tube/trajectory every step
    rerun_tube_every: Annotated[int, Field(ge=1)] = 5  # the tube along the horizon (bar chart) every k-th step
    # the state pair the planned tube cross-sections are recorded in (/tube/sections, `rlc plot --kind tube`):
    # "auto" the plant's declared pair (core.contracts.TubeStates) or the model's two states on a 2-state model,
    # [a,b] these two states, null (or [] / none) none recorded (docs/outputs.md)
    tube_states: Union[Literal["auto"], tuple[str, str], None] = "auto"
    print_summary: bool = True

    @field_validator("tube_states", mode="before")
    @classmethod
    def _tube_states_off(cls, v):
        """`[]` and `none` spell the off switch as `null` does."""
        if (isinstance(v, (list, tuple)) and len(v) == 0) or (isinstance(v, str) and v.strip().lower() == "none"):
            return None
        return v


class ExperimentCfg(Model):
    """A named, versioned experiment (conf/experiment/NAME.yaml, selected with +experiment=NAME)."""

    name: str
    version: int = 1
    description: str = ""


class RunConfig(Model):
    experiment: Optional[ExperimentCfg] = None
    plant: Plant
    uncertainty: Uncertainty
    controller: Controller
    scenario: Scenario
    runner: RunnerCfg = RunnerCfg()
    logging: LoggingCfg = LoggingCfg()
    seed: Annotated[int, Field(ge=0)] = 0
    out_dir: Optional[str] = None

    @model_validator(mode="after")
    def _cross(self):
        if isinstance(self.plant, PluginCfg):
            try:
                self.plant.settings()  # imports the class and validates its settings (named errors)
            except ValueError as e:
                raise ValueError(f"plant.{e}") from None
            return self._cross_controller(None)
        plant = registry.entry("plant", self.plant.name)
        refusal = self.scenario.refusal(self.plant.name, plant.spec.vehicle)
        if refusal is not None:
            raise ValueError(refusal)
        fx = self.scenario.effects()
        self._cross_physical(plant.spec, fx)
        self._cross_pairing(plant)
        if plant.spec.parameter != "constant":  # no set Theta_0 of a constant theta to check
            return self._cross_controller(self.plant.n_params(fx))
        return self._cross_controller(self._cross_prior(fx))

    def _cross_prior(self, fx) -> int:
        """Theta_0 (the uncertainty section's, else the plant's own under the scenario's effects) is well formed,
        non-empty, bounded, of the plant's parameter count p, and contains theta*(0); returns p."""
        pr = self.uncertainty.prior
        if (pr.lower is None) != (pr.upper is None):
            raise ValueError("uncertainty.prior: give both lower and upper, or neither")
        if (pr.H is None) != (pr.h is None):
            raise ValueError("uncertainty.prior: give both H and h, or neither")
        if pr.lower is not None and pr.H is not None:
            raise ValueError("uncertainty.prior: give Theta_0 as a box (lower, upper) or as H theta <= h, not both")
        p = self.plant.n_params(fx)
        if pr.H is not None:
            H, h = np.asarray(pr.H, float), np.asarray(pr.h, float)
            if H.ndim != 2 or H.shape[1] != p or h.shape != (H.shape[0],):
                raise ValueError(f"uncertainty.prior: H must be r x {p} and h must have r entries (got {H.shape} and "
                                 f"{h.shape})")
            from .core.polytope import Polytope
            P = Polytope(H, h)
            if P.is_empty():
                raise ValueError("uncertainty.prior: Theta_0 = {H theta <= h} is empty")
            if not P.is_bounded():
                raise ValueError("uncertainty.prior: Theta_0 = {H theta <= h} is unbounded")
        box = pr.box() or self.plant.default_prior(fx)
        if box is None:
            raise ValueError(f"uncertainty.prior: the {self.plant.name} plant has no prior; give "
                             "uncertainty.prior.lower/upper (or H/h), or plant.prior_lower/prior_upper")
        lo, hi = box
        if lo.shape != (p,) or hi.shape != (p,):
            raise ValueError(f"uncertainty.prior: lower/upper must have one entry per parameter ({p} for "
                             f"{self.plant.name}), got {lo.size} and {hi.size}")
        if np.any(lo >= hi):
            raise ValueError(f"uncertainty.prior: empty, lower {lo.tolist()} is not below upper {hi.tolist()}")
        th = self.plant.theta_true0(fx)
        inside = np.all(lo <= th) and np.all(th <= hi)
        if pr.H is not None:
            inside = inside and bool(np.all(np.asarray(pr.H) @ th <= np.asarray(pr.h) + 1e-12))
        if not inside:
            raise ValueError(f"uncertainty.prior: Theta_0 does not contain the true theta {np.round(th, 6).tolist()} "
                             f"(box [{np.round(lo, 6).tolist()}, {np.round(hi, 6).tolist()}])")
        return p

    def _cross_physical(self, spec, fx):
        """The conditions between sections that the physics sets: the vehicle's mass after a release
        (ScenarioEffects.mass_loss) is positive (a package at least as heavy as the vehicle gave a negative mass); a
        plant whose PlantSpec.vehicle is set has the vehicle's `mass` [kg] in its Config."""
        pl = self.plant
        if fx.mass_loss and spec.vehicle is not None and not fx.mass_loss < pl.mass:
            raise ValueError(f"scenario.package_mass: the package ({fx.mass_loss} kg) must be lighter than the "
                             f"vehicle it is released from, plant.mass = {pl.mass} kg (the mass after the release "
                             f"would be {pl.mass - fx.mass_loss:.4g} kg)")

    def _cross_pairing(self, plant):
        """What the classes declare about each other (core.contracts specs), never their names: a controller
        written for a plant and an uncertainty model (ControllerSpec.pairs_with) flies only them; the uncertainty
        model estimates the kind of parameter the plant has (UncertaintySpec / PlantSpec.parameter); a plant that
        only its own methods fly (PlantSpec.paired_only) refuses the others (plugins excepted); the runner.reset that
        either spec needs; the plant's own checks of the run (its `check_run`, declared in its spec)."""
        c, pl, un = self.controller, self.plant, self.uncertainty
        ps, us = plant.spec, registry.entry("uncertainty", un.name).spec
        cs = None if isinstance(c, PluginCfg) else registry.entry("controller", c.name).spec
        if cs is not None and cs.pairs_with is not None:
            want_plant, want_unc = cs.pairs_with
            if pl.name != want_plant:
                raise ValueError(f"plant: {c.name} is written for the {want_plant} plant (got plant={pl.name})")
            if un.name != want_unc:
                raise ValueError(f"uncertainty: {c.name} needs uncertainty={want_unc} (got {un.name})")
        if us.parameter != ps.parameter:
            fits = sorted(registry.names("uncertainty", lambda e: e.spec.parameter == ps.parameter))
            raise ValueError(f"uncertainty: uncertainty={un.name} is for a plant with {PARAMETER_TEXT[us.parameter]}; "
                             f"the {pl.name} plant has {PARAMETER_TEXT[ps.parameter]} (use uncertainty="
                             f"{' or '.join(fits)})")
        if ps.paired_only and cs is not None and cs.pairs_with is None:
            fits = sorted(registry.names("controller", lambda e: (e.spec.pairs_with or ("",))[0] == pl.name))
            raise ValueError(f"controller: the {pl.name} plant {ps.paired_only}; use controller={' or '.join(fits)} "
                             f"(got {c.name})")
        for spec, who in ((ps, f"the {pl.name} plant"), (cs, None if cs is None else c.name)):
            if spec is not None and spec.reset is not None and self.runner.reset != spec.reset:
                raise ValueError(f"runner.reset: {who} {spec.reset_reason} (use runner.reset={spec.reset})")
        if "check_run" in ps.offers:
            plant.cls.check_run(pl, self)

    def _cross_controller(self, p):
        c = self.controller
        if isinstance(c, PluginCfg):
            try:
                c.settings()
            except ValueError as e:
                raise ValueError(f"controller.{e}") from None
            return self
        entry = registry.entry("controller", c.name)
        if "check_run" in entry.spec.offers:  # the controller's own checks against the run (declared in its spec)
            entry.cls.check_run(c, self, p)
        if isinstance(c, MPCBase) and not isinstance(self.plant, PluginCfg):  # an MPC controller on a built-in
            n, m = self.plant.sizes()  # plant (core.contracts.PlantConfig): its weights match the states and inputs
            weight_size("controller.Q", c.Q, n, f"plant={self.plant.name} has {plural(n, 'state')}")
            weight_size("controller.R", c.R, m, f"plant={self.plant.name} has {plural(m, 'input')}")
        return self


def _tags() -> set[str]:
    """The union tags that pydantic puts into an error's location (dropped from the field path shown)."""
    return registry.all_names() | {"plugin"}


def _loc(err) -> str:
    parts = [str(p) for p in err["loc"] if str(p) not in _tags() and not str(p).startswith("function-")
             and "constrained-" not in str(p) and not str(p).startswith("literal[")]
    return ".".join(parts) or "<root>"


def format_errors(e: ValidationError) -> str:
    lines = []
    for err in e.errors():
        msg = err["msg"].removeprefix("Value error, ")
        inp = err.get("input")
        loc = _loc(err)
        m = re.match(r"^([A-Za-z_][\w.]*): (.*)$", msg, re.S)
        if m and isinstance(inp, dict):  # a cross-field check that names its field
            loc = m.group(1) if loc == "<root>" else f"{loc}.{m.group(1)}"
            msg = m.group(2)
        shown = "" if isinstance(inp, dict) else f" (got {inp!r})"
        lines.append(f"  {loc}: {msg}{shown}")
    return "invalid config:\n" + "\n".join(lines)


def validate(data: dict) -> RunConfig:
    data = {k: v for k, v in data.items() if k != "hydra"}
    try:
        return RunConfig.model_validate(data)
    except ValidationError as e:
        raise ConfigError(format_errors(e)) from None
