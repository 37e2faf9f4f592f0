"""Scenario files: YAML text in file units -> validated SI domain objects (layer 1 of the pipeline).

This module and :mod:`tdcr_nlp.yaml_reader` (the YAML text itself) are the only ones that know scenario YAML,
degrees and file units (docs/scenario.md). It reads a scenario file, checks it against a pydantic schema
(``extra="forbid"``: unknown keys are errors), applies the
cross-field rules and converts the result into :class:`~tdcr_nlp.robot.Robot`,
:class:`~tdcr_nlp.loading.Step` and friends, with angles in radians and masses in kg.

Every problem is reported at once, as one :class:`~tdcr_nlp.errors.ScenarioError` whose ``problems`` are
lines of the form ``<dotted key path>: expected <what>; found <what was found>``. Cross-field rules are
checked only where the fields they need are themselves valid, and the domain constructors (which raise on
bad values) are only called once no problem was found. Nothing is solved here.
"""

from __future__ import annotations

import difflib
import math
import os
import types
from dataclasses import dataclass
from pathlib import Path
from typing import Annotated, Any, TypeVar, Union, get_args, get_origin
from collections.abc import Callable, Mapping

import numpy as np
from pydantic import BaseModel, ConfigDict, GetCoreSchemaHandler, ValidationError
from pydantic.fields import FieldInfo
from pydantic_core import core_schema

from tdcr_nlp.errors import InputError, ModelError, ScenarioError
from tdcr_nlp.loading import PULL, RELEASE, Environment, PointWrench, Step
from tdcr_nlp.model.problem import BALANCES, LOCKING_FORMULATIONS, ModelOptions
from tdcr_nlp.model.stick_slip import FRICTION_MODELS
from tdcr_nlp.robot import DEFAULT_TENDON_DIAMETER, DEFAULT_TENDON_MODULUS, RodSet, Robot, Tendon
from tdcr_nlp.solve.backends import METHODS, SolverOptions
from tdcr_nlp.yaml_reader import ROOT, read_text, read_yaml, read_yaml_file

FileModel = TypeVar("FileModel", bound=BaseModel)

@dataclass(frozen=True)
class Scenario:
    """A validated scenario in SI units (what ``tdcr-nlp solve`` runs).

    Attributes
    ----------
    name : str
        From the file, else the file's stem.
    robot : Robot
    environment : Environment
        Gravity [m/s^2] in the base frame (zeros when the file gives none).
    model : ModelOptions
    steps : tuple of Step
        Tensions [N], friction directions ``+1``/``-1`` (or ``None``), point wrenches [N, N m].
    compliance : bool
        Whether the tip compliance at the last step is wanted.
    solver : SolverOptions
    source : str
        File path, or ``"<string>"``.
    """

    name: str
    robot: Robot
    environment: Environment
    model: ModelOptions
    steps: tuple[Step, ...]
    compliance: bool
    solver: SolverOptions
    source: str
    model_auto: bool = False
    model_tolerance_m: float = 1e-6


# ----------------------------------------------------------------------------------------- formatting
def _show(value: Any) -> str:
    """A found value as the file's author would write it."""
    if value is None:
        return "null"
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, dict):
        return "a mapping"
    if isinstance(value, (list, tuple)):
        if len(value) <= 8 and not any(isinstance(v, (dict, list, tuple)) for v in value):
            return "[" + ", ".join(_show(v) for v in value) + "]"
        return f"a list of {len(value)} items"
    return repr(value)


def _path(loc: tuple) -> str:
    """``('robot', 'tendons', 1, 'end_disk')`` -> ``robot.tendons[1].end_disk``."""
    text = ""
    for part in loc:
        text += f"[{part}]" if isinstance(part, int) else (f".{part}" if text else str(part))
    return text or ROOT


class _RuleError(InputError):
    """A rule violation: what was expected and, optionally, how to describe what was found."""

    def __init__(self, expected: str, found: str | None = None):
        super().__init__(expected)
        self.expected = expected
        self.found = found


class Rule:
    """``Annotated`` metadata of a schema field: after the base type's own validation, ``ok(value)``, else the
    problem ``expected <expected>; found <found(value)>`` (``found`` defaults to the value shown)."""

    def __init__(self, expected: str, ok: Callable[[Any], bool], found: Callable[[Any], str] | None = None):
        self.expected = expected
        self.ok = ok
        self.found = found

    def check(self, value: Any) -> Any:
        if not self.ok(value):
            raise _RuleError(self.expected, None if self.found is None else self.found(value))
        return value

    def __get_pydantic_core_schema__(self, source: Any, handler: GetCoreSchemaHandler) -> core_schema.CoreSchema:
        return core_schema.no_info_after_validator_function(self.check, handler(source))


def one_of(names: tuple[str, ...]) -> str:
    """``"one of 'a', 'b'"``: the expected text of a choice among ``names``."""
    return "one of " + ", ".join(repr(n) for n in names)


def _count(values: list) -> str:
    return str(len(values))


def _count_or_values(values: list) -> str:
    return _show(values) if len(values) == 3 else str(len(values))


# --------------------------------------------------------------------------------------- file schema
# Bounds where the program cannot work (stated in the messages). Lengths below a micrometre make section moduli
# (d^4) underflow against E; the dense symbolic model's build grows as n^2 (about 20 s at n = 128), so
# n_disks stops at MAX_DISKS; rod points beyond MAX_ROD_POINTS only add build time (the rod length converges
# at about 10). Forces, moments, moduli and masses are bounded far beyond any TDCR so that the scaled residual
# stays in double precision.
MAX_DISKS = 64
MAX_ROD_POINTS = 100
MAX_ARCS = 8
MAX_LENGTH_M, MIN_LENGTH_M = 1.0e3, 1.0e-6
MAX_MODULUS_PA, MIN_MODULUS_PA = 1.0e13, 1.0e3
MAX_FORCE_N = 1.0e6
MAX_MASS_KG = 1.0e3
MAX_GRAVITY = 1.0e3


def _between(low: float, high: float, lower_open: bool = False):
    return (lambda v: low < v <= high) if lower_open else (lambda v: low <= v <= high)


LENGTH_RANGE = _between(MIN_LENGTH_M, MAX_LENGTH_M)
Length = Annotated[float, Rule(f"a length in [{MIN_LENGTH_M:g}, {MAX_LENGTH_M:g}] m", LENGTH_RANGE)]
Diameter = Annotated[float, Rule(f"a diameter in [{MIN_LENGTH_M:g}, {MAX_LENGTH_M:g}] m", LENGTH_RANGE)]
Modulus = Annotated[float, Rule(f"a modulus in [{MIN_MODULUS_PA:g}, {MAX_MODULUS_PA:g}] Pa",
                                _between(MIN_MODULUS_PA, MAX_MODULUS_PA))]
Poisson = Annotated[float, Rule("a Poisson ratio in (-1, 0.5)", lambda v: -1.0 < v < 0.5)]
MassKg = Annotated[float, Rule(f"a mass in [0, {MAX_MASS_KG:g}] kg", _between(0.0, MAX_MASS_KG))]
MassG = Annotated[float, Rule(f"a mass in [0, {MAX_MASS_KG * 1e3:g}] g", _between(0.0, MAX_MASS_KG * 1e3))]
Friction = Annotated[float, Rule("a friction coefficient in [0, 10]", _between(0.0, 10.0))]
Angle = Annotated[float, Rule("an angle in [-3600, 3600] degrees", _between(-3600.0, 3600.0))]
DiskCount = Annotated[int, Rule(f"an integer in 1..{MAX_DISKS} (the largest robot the model is built for)",
                                _between(1, MAX_DISKS))]
Tension = Annotated[float, Rule(f"a tension in [0, {MAX_FORCE_N:g}] N", _between(0.0, MAX_FORCE_N))]
Direction = Annotated[str, Rule("'pull' or 'release'", lambda v: v in ("pull", "release"))]
Locking = Annotated[str, Rule(one_of(LOCKING_FORMULATIONS), lambda v: v in LOCKING_FORMULATIONS)]
Balance = Annotated[str, Rule(one_of(BALANCES), lambda v: v in BALANCES)]
FrictionModel = Annotated[str, Rule(one_of(FRICTION_MODELS), lambda v: v in FRICTION_MODELS)]
Method = Annotated[str, Rule(one_of(METHODS), lambda v: v in METHODS)]
Tolerance = Annotated[float, Rule("a tolerance in [1e-14, 1] (a smaller residual norm is below double-precision "
                                  "rounding)", _between(1e-14, 1.0))]
Iterations = Annotated[int, Rule("an integer in 1..100000", _between(1, 100000))]
RodPoints = Annotated[int, Rule(f"an integer in 1..{MAX_ROD_POINTS}", _between(1, MAX_ROD_POINTS))]
Arcs = Annotated[int, Rule(f"an integer in 1..{MAX_ARCS}", _between(1, MAX_ARCS))]
Vector3 = Annotated[list[float], Rule("3 values (x, y, z)", lambda v: len(v) == 3, _count)]
Force3 = Annotated[list[float], Rule(f"3 values (x, y, z), each within +-{MAX_FORCE_N:g}",
                                     lambda v: len(v) == 3 and all(abs(c) <= MAX_FORCE_N for c in v),
                                     _count_or_values)]
Gravity3 = Annotated[list[float], Rule(f"3 values (x, y, z), each within +-{MAX_GRAVITY:g} m/s^2",
                                       lambda v: len(v) == 3 and all(abs(c) <= MAX_GRAVITY for c in v),
                                       _count_or_values)]


class _Schema(BaseModel):
    model_config = ConfigDict(extra="forbid", strict=True, allow_inf_nan=False, frozen=True, protected_namespaces=())


class BackboneFile(_Schema):
    diameter_m: Diameter
    youngs_modulus_Pa: Modulus
    poisson_ratio: Poisson


class RodsFile(_Schema):
    radius_m: Length
    angles_deg: Annotated[list[Angle], Rule("at least one rod angle", lambda v: len(v) > 0)]
    diameter_m: Diameter


class TendonFile(_Schema):
    angle_deg: Angle
    radius_m: Length
    end_disk: int


class RobotFile(_Schema):
    length_m: Length
    n_disks: DiskCount
    backbone: BackboneFile
    rods: RodsFile | None = None
    tendons: Annotated[list[TendonFile], Rule("at least one tendon", lambda v: len(v) > 0)]
    disk_mass_kg: MassKg | None = None
    disk_mass_g: MassG | None = None
    lock_disks: list[int] = []
    lock_mass_kg: MassKg | None = None
    lock_mass_g: MassG | None = None
    friction_coefficient: Friction = 0.0
    tendon_diameter_m: Diameter = DEFAULT_TENDON_DIAMETER
    tendon_modulus_Pa: Modulus = DEFAULT_TENDON_MODULUS


class ModelFile(_Schema):
    locking: Locking | None = None
    rod_points: RodPoints | None = None
    arcs_per_subsegment: Arcs | None = None
    balance: Balance | None = None
    friction_model: FrictionModel | None = None
    auto: bool | None = None
    tolerance_m: Annotated[float, Rule("a tolerance in [1e-12, 1] m", _between(1e-12, 1.0))] | None = None


class SolverFile(_Schema):
    method: Method | None = None
    tolerance: Tolerance | None = None
    max_iterations: Iterations | None = None
    fallback: list[Method] | None = None
    compiled: bool | None = None


class LoadFile(_Schema):
    disk: int
    force_N: Force3 = [0.0, 0.0, 0.0]
    moment_Nm: Force3 = [0.0, 0.0, 0.0]


class StepFile(_Schema):
    locked: list[int]
    tensions_N: list[Tension]
    friction_direction: list[Direction] | None = None
    loads: list[LoadFile] = []
    label: str | None = None


class ScenarioFile(_Schema):
    name: str | None = None
    robot: RobotFile
    gravity_m_s2: Gravity3 | None = None
    model: ModelFile | None = None  # the string ``auto`` is read as ``{auto: true}``
    sequence: Annotated[list[StepFile], Rule("at least one step", lambda v: len(v) > 0)]
    compliance: bool = False
    solver: SolverFile | None = None


# ------------------------------------------------------------------------------- schema -> problems
_BY_ERROR = {"int": "an integer", "float": "a number", "bool": "true or false", "string": "a string",
             "list": "a list", "model": "a mapping", "dict": "a mapping"}
_BY_TYPE = {int: "an integer", float: "a number", bool: "true or false", str: "a string", list: "a list"}


def _description(item: Any) -> str | None:
    """What an ``Annotated`` metadata item says is expected (a :class:`Rule`, a ``Field(description=...)``)."""
    if isinstance(item, Rule):
        return item.expected
    if isinstance(item, FieldInfo):
        return item.description
    return None


def _unwrap(annotation: Any) -> tuple[Any, str | None]:
    """Strip ``Optional`` and ``Annotated``; return the bare type and any description found."""
    description = None
    while True:
        origin = get_origin(annotation)
        if origin is Annotated:
            base, *metadata = get_args(annotation)
            for item in metadata:
                description = _description(item) or description
            annotation = base
        elif origin in (Union, types.UnionType):
            members = [a for a in get_args(annotation) if a is not type(None)]
            if len(members) != 1:
                return annotation, description
            annotation = members[0]
        else:
            return annotation, description


def _schema_at(loc: tuple, root: type[BaseModel] | None = None) -> tuple[Any, str | None]:
    """The schema type and description at ``loc`` (``None`` when the path leaves the schema)."""
    annotation: Any = ScenarioFile if root is None else root
    description = None
    for part in loc:
        base, _ = _unwrap(annotation)
        if isinstance(part, int) and get_origin(base) is list:
            annotation, description = get_args(base)[0], None
        elif isinstance(part, str) and isinstance(base, type) and issubclass(base, BaseModel):
            info = base.model_fields.get(part)
            if info is None:
                return None, None
            annotation = info.annotation
            description = info.description or next(filter(None, map(_description, info.metadata)), None)
        else:
            return None, None
    base, inner = _unwrap(annotation)
    return base, description or inner


def _schema_problem(error: Mapping[str, Any], root: type[BaseModel] | None = None) -> str:
    """One pydantic error as ``path: expected ...; found ...`` (``root``: the file schema, default scenario)."""
    loc, kind, found = tuple(error["loc"]), error["type"], error.get("input")
    if kind == "extra_forbidden":
        parent, _ = _schema_at(loc[:-1], root)
        allowed = list(parent.model_fields) if isinstance(parent, type) and issubclass(parent, BaseModel) else []
        close = difflib.get_close_matches(str(loc[-1]), allowed, n=1)
        hint = f"did you mean '{close[0]}'?" if close else "expected one of " + ", ".join(allowed)
        return f"{_path(loc)}: unknown key; {hint}"
    if kind == "invalid_key":
        return f"{_path(loc[:-1])}: expected text keys; found the key {_show(found)}"
    if kind == "value_error" and isinstance(error.get("ctx", {}).get("error"), _RuleError):
        rule = error["ctx"]["error"]
        return f"{_path(loc)}: expected {rule.expected}; found {rule.found or _show(found)}"
    base, description = _schema_at(loc, root)
    if description is None:
        if isinstance(base, type) and issubclass(base, BaseModel):
            description = "a mapping"
        else:
            description = _BY_TYPE.get(get_origin(base) or base)
    if kind == "missing":
        return f"{_path(loc)}: expected {description or 'a value'} (required key); found nothing"
    bounds = {"greater_than": ">", "greater_than_equal": ">=", "less_than": "<", "less_than_equal": "<="}
    if kind in bounds:
        limit = next(iter(error.get("ctx", {}).values()), "?")
        what = description if description and not description.startswith(("a number", "an integer")) else None
        base_text = "an integer" if base is int else "a number"
        expected = f"{what + ', ' if what else ''}{base_text} {bounds[kind]} {limit}"
        return f"{_path(loc)}: expected {expected}; found {_show(found)}"
    if kind in ("too_short", "too_long"):
        return f"{_path(loc)}: expected {description or 'a list'} ({error['msg'].lower()}); found {_show(found)}"
    if kind == "finite_number":
        return f"{_path(loc)}: expected a finite number; found {_show(found)}"
    generic = _BY_ERROR.get(kind.split("_")[0], f"valid input ({error['msg']})")
    return f"{_path(loc)}: expected {description or generic}; found {_show(found)}"


# --------------------------------------------------------------------------------- cross-field rules
_INVALID = object()


class _Raw:
    """The raw file data, read only where the schema found no problem."""

    def __init__(self, data: dict, bad: list[tuple]):
        self.data = data
        self.bad = bad

    def _walk(self, loc: tuple, default: Any) -> Any:
        value: Any = self.data
        for part in loc:
            if isinstance(value, dict) and isinstance(part, str):
                value = value.get(part)
            elif isinstance(value, list) and isinstance(part, int) and part < len(value):
                value = value[part]
            else:
                return _INVALID
            if value is None:
                return default
        return value

    def get(self, *loc: str | int, default: Any = None) -> Any:
        """The value at ``loc``; ``default`` when absent or null; ``_INVALID`` when it (or a part) is bad."""
        if any(b[: len(loc)] == loc or loc[: len(b)] == b for b in self.bad):
            return _INVALID
        return self._walk(loc, default)

    def length(self, *loc: str | int) -> int | None:
        """The length of the list at ``loc``, known even when some items are bad (``None`` if unknown)."""
        if any(loc[: len(b)] == b for b in self.bad):
            return None
        value = self._walk(loc, None)
        return len(value) if isinstance(value, list) else None


def _rule_problems(raw: _Raw) -> list[str]:
    """Cross-field rules, each checked only where the fields it needs are valid."""
    problems = []
    n = raw.get("robot", "n_disks")
    n = n if isinstance(n, int) else None

    def disk_index(loc: tuple, value: Any, lowest: int) -> None:
        if not isinstance(value, int):
            return
        if n is not None and not lowest <= value <= n:
            problems.append(f"{_path(loc)}: expected an integer in {lowest}..{n} (robot.n_disks); found {value}")
        elif n is None and value < lowest:
            problems.append(f"{_path(loc)}: expected an integer >= {lowest}; found {value}")

    robot = raw.data.get("robot")
    for quantity in ("disk_mass", "lock_mass"):
        if isinstance(robot, dict) and None not in (robot.get(f"{quantity}_kg"), robot.get(f"{quantity}_g")):
            problems.append(
                f"robot.{quantity}_g: expected only one of {quantity}_kg and {quantity}_g; found both"
            )

    n_tendons = raw.length("robot", "tendons")
    for k in range(n_tendons or 0):
        disk_index(("robot", "tendons", k, "end_disk"), raw.get("robot", "tendons", k, "end_disk"), 1)

    rods = robot.get("rods") if isinstance(robot, dict) else _INVALID
    has_rods = None if not (rods is None or isinstance(rods, dict)) else rods is not None
    n_rods = raw.length("robot", "rods", "angles_deg") if has_rods else None
    lock_disks = raw.get("robot", "lock_disks", default=[])
    if lock_disks is not _INVALID:
        for i, lock in enumerate(lock_disks):
            disk_index(("robot", "lock_disks", i), lock, 0)
        repeated = sorted({lock for lock in lock_disks if lock_disks.count(lock) > 1})
        if repeated:
            problems.append(f"robot.lock_disks: expected distinct disk indices; found {_show(repeated)} repeated")
        if lock_disks and has_rods is False:
            problems.append(
                f"robot.lock_disks: expected [] (robot.rods is omitted: nothing to lock); found {_show(lock_disks)}"
            )

    locks_a_portion = False
    for e in range(raw.length("sequence") or 0):
        locked = raw.get("sequence", e, "locked")
        if isinstance(locked, list):
            locks_a_portion = locks_a_portion or len(set(locked)) >= 2
            repeated = sorted({lock for lock in locked if locked.count(lock) > 1})
            if repeated:
                problems.append(f"sequence[{e}].locked: expected distinct disk indices; found {_show(repeated)} "
                                "repeated")
            if locked and has_rods is False:
                problems.append(
                    f"sequence[{e}].locked: expected [] (robot.rods is omitted: nothing to lock); "
                    f"found {_show(locked)}"
                )
            elif isinstance(lock_disks, list) and has_rods:
                for i, lock in enumerate(locked):
                    if lock not in lock_disks:
                        problems.append(
                            f"sequence[{e}].locked[{i}]: expected one of robot.lock_disks {_show(lock_disks)}; "
                            f"found {lock}"
                        )
        for key, what in (("tensions_N", "values"), ("friction_direction", "directions")):
            count = raw.length("sequence", e, key)
            if n_tendons is not None and count is not None and count != n_tendons:
                problems.append(f"sequence[{e}].{key}: expected {n_tendons} {what} (one per tendon); found {count}")
        for i in range(raw.length("sequence", e, "loads") or 0):
            disk_index(("sequence", e, "loads", i, "disk"), raw.get("sequence", e, "loads", i, "disk"), 1)

    if raw.get("model", "friction_model") == "stick_slip" and isinstance(robot, dict) \
            and "friction_coefficient" not in robot:
        problems.append("robot.friction_coefficient: expected a friction coefficient in [0, 10] "
                        "(model.friction_model 'stick_slip' needs one); found nothing")
    locking = raw.get("model", "locking", default=ModelOptions().locking)
    if locks_a_portion and n_rods is not None:
        if locking == "internal_moment_paper" and n_rods != 3:
            problems.append(
                f"model.locking: expected a formulation for {n_rods} rods "
                f"('internal_moment_paper' needs exactly 3); found 'internal_moment_paper'"
            )
        angles = raw.get("robot", "rods", "angles_deg")
        angles = np.radians(angles) if isinstance(angles, list) else np.zeros(0)
        directions = np.column_stack([np.cos(angles), np.sin(angles)])
        if locking == "internal_moment" and angles.size and np.linalg.matrix_rank(directions, tol=1e-9) < 2:
            problems.append(
                "model.locking: expected 'rod_axial' (the rods lie on one line through the backbone, "
                "which 'internal_moment' cannot lock); found 'internal_moment'"
            )
    return problems


# -------------------------------------------------------------------------------------- conversion
def _mass(kg: float | None, grams: float | None) -> float:
    if kg is not None:
        return kg
    return grams / 1000.0 if grams is not None else 0.0


def _to_domain(cfg: ScenarioFile, source: str, default_name: str) -> Scenario:
    """Build the SI domain objects from a fully valid file schema."""
    r = cfg.robot
    rods = None
    if r.rods is not None:
        rods = RodSet(r.rods.radius_m, tuple(math.radians(a) for a in r.rods.angles_deg), r.rods.diameter_m)
    robot = Robot(
        length=r.length_m,
        n_disks=r.n_disks,
        backbone_diameter=r.backbone.diameter_m,
        youngs_modulus=r.backbone.youngs_modulus_Pa,
        poisson_ratio=r.backbone.poisson_ratio,
        tendons=tuple(Tendon(math.radians(t.angle_deg), t.radius_m, t.end_disk) for t in r.tendons),
        rods=rods,
        disk_mass=_mass(r.disk_mass_kg, r.disk_mass_g),
        lock_disks=tuple(r.lock_disks),
        lock_mass=_mass(r.lock_mass_kg, r.lock_mass_g),
        friction_coefficient=r.friction_coefficient,
        tendon_diameter=r.tendon_diameter_m,
        tendon_modulus=r.tendon_modulus_Pa,
    )
    steps = tuple(
        Step(
            locked=tuple(s.locked),
            tensions=tuple(s.tensions_N),
            loads=tuple(PointWrench(w.disk, tuple(w.force_N), tuple(w.moment_Nm)) for w in s.loads),
            friction_direction=(
                None
                if s.friction_direction is None
                else tuple(PULL if d == "pull" else RELEASE for d in s.friction_direction)
            ),
            label=s.label or "",
        )
        for s in cfg.sequence
    )
    model = cfg.model.model_dump(exclude_none=True) if cfg.model else {}
    model_auto = bool(model.pop("auto", False))
    model_tolerance = float(model.pop("tolerance_m", 1e-6))
    solver = cfg.solver.model_dump(exclude_none=True) if cfg.solver else {}
    if "fallback" in solver:
        solver["fallback"] = tuple(solver["fallback"])
    return Scenario(
        name=cfg.name if cfg.name is not None else default_name,
        robot=robot,
        environment=Environment(tuple(cfg.gravity_m_s2) if cfg.gravity_m_s2 else (0.0, 0.0, 0.0)),
        model=ModelOptions(**model),
        model_auto=model_auto,
        model_tolerance_m=model_tolerance,
        steps=steps,
        compliance=cfg.compliance,
        solver=SolverOptions(**solver),
        source=source,
    )


# ------------------------------------------------------------------------------------------ public
def parse_scenario(data: object, source: str = "<string>", default_name: str = "scenario") -> Scenario:
    """Validate already-parsed data (e.g. from ``yaml.safe_load``) and convert it to a :class:`Scenario`.

    Parameters
    ----------
    data : object
        The file's root; must be a mapping.
    source : str
        Shown in error messages and kept as ``Scenario.source``.
    default_name : str
        The name when the data has no ``name`` key.

    Raises
    ------
    ScenarioError
        Listing every problem found, one line each.
    """
    return _parse(data, source, default_name, [])


def _parse(data: object, source: str, default_name: str, problems: list[str]) -> Scenario:
    if not isinstance(data, dict):
        found = "an empty document" if data is None else _show(data)
        raise ScenarioError(source, problems + [f"{ROOT}: expected a mapping of scenario keys; found {found}"])
    if data.get("model") == "auto":  # shorthand for {auto: true}
        data = {**data, "model": {"auto": True}}
    cfg, bad = None, []
    try:
        cfg = ScenarioFile.model_validate(data)
    except ValidationError as exc:
        errors = exc.errors(include_url=False)
        problems = problems + [_schema_problem(e) for e in errors]
        bad = [tuple(e["loc"]) for e in errors]
    problems = problems + _rule_problems(_Raw(data, bad))
    if problems or cfg is None:
        raise ScenarioError(source, problems)
    try:
        return _to_domain(cfg, source, default_name)
    except (ModelError, ValueError) as exc:  # a rule this module does not mirror yet
        raise ScenarioError(source, [f"{ROOT}: expected a scenario the library accepts; found: {exc}"]) from None


def scenario_from_yaml_text(text: str, source: str = "<string>", default_name: str = "scenario") -> Scenario:
    """Parse YAML text into a :class:`Scenario` (see :func:`parse_scenario`).

    Raises
    ------
    ScenarioError
        On a YAML syntax error (with line and column) or any invalid key or value.
    """
    data, duplicates = read_yaml(text, source)
    return _parse(data, source, default_name, duplicates)


def validate_file_schema(root: type[FileModel], data: object) -> tuple[FileModel | None, list[str], list[tuple]]:
    """Validate parsed YAML against a file schema; return ``(model or None, problems, bad locations)``.

    Shared by the other file kinds (study configurations) so that every file reports problems alike.
    """
    try:
        return root.model_validate(data), [], []
    except ValidationError as exc:
        errors = exc.errors(include_url=False)
        return None, [_schema_problem(e, root) for e in errors], [tuple(e["loc"]) for e in errors]


def read_kinded_file(path: Path, schemas: Mapping[str, type[FileModel]],
                     what: str) -> tuple[str, FileModel | None, list[str]]:
    """Read a YAML file whose ``kind`` key picks its schema (study and inverse-problem files).

    Returns ``(kind, validated model or None, problems)``. A root that is not a mapping, or an unknown kind,
    raises ScenarioError at once (nothing else can be checked then).
    """
    data = read_yaml_file(path)
    if not isinstance(data, dict):
        raise ScenarioError(str(path), [f"(root): expected a mapping of {what} keys; found {_show(data)}"])
    kind = data.get("kind")
    if not isinstance(kind, str) or kind not in schemas:
        raise ScenarioError(str(path), [f"kind: expected one of {', '.join(schemas)}; found {kind!r}"])
    config, problems, _ = validate_file_schema(schemas[kind], data)
    return kind, config, problems


def referenced_scenario(folder: Path, name: str, key: str) -> tuple[Scenario | None, list[str]]:
    """Load the scenario file ``name`` (relative to ``folder``) that another file names under ``key``;
    returns ``(scenario or None, problems)`` with the scenario's own problems indented beneath."""
    path = (folder / name).resolve()
    try:
        return load_scenario(path), []
    except ScenarioError as error:
        head = f"{key}: expected a valid scenario file; found {len(error.problems)} problem(s) in {path}:"
        return None, [head] + ["  " + p for p in error.problems]


def load_scenario(path: str | os.PathLike) -> Scenario:
    """Read a scenario file; its name defaults to the file's stem.

    Raises
    ------
    ScenarioError
        When the file cannot be read, or on any problem :func:`scenario_from_yaml_text` reports.
    """
    path = Path(path)
    text = read_text(path)
    return scenario_from_yaml_text(text, source=str(path), default_name=path.stem)
