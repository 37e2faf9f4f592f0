"""The scenario file's schema: value rules with the words of their problems, the limits the program works
within, the pydantic models of every key (``ScenarioFile`` and its parts, reused by the study and inverse-problem
files) and the translation of a schema error into one problem line naming the key path (layer 5).

:mod:`tdcr_nlp.scenario` adds the cross-field rules and turns a valid file into library objects.
"""

from __future__ import annotations

import difflib
import types
from typing import Annotated, Any, Union, get_args, get_origin
from collections.abc import Callable, Mapping

from pydantic import BaseModel, ConfigDict, GetCoreSchemaHandler
from pydantic.fields import FieldInfo
from pydantic_core import core_schema

from tdcr_nlp.errors import InputError
from tdcr_nlp.robot import DEFAULT_TENDON_DIAMETER, DEFAULT_TENDON_MODULUS
from tdcr_nlp.model.problem import BALANCES, LOCKING_FORMULATIONS, ROD_LENGTHS
from tdcr_nlp.model.options import TOLERANCE_REFERENCES
from tdcr_nlp.model.stick_slip import FRICTION_MODELS
from tdcr_nlp.solve.backends import METHODS
from tdcr_nlp.yaml_reader import ROOT


# ----------------------------------------------------------------------------------------- formatting
def show_value(value: Any) -> str:
    """A found value as the file's author would write it."""
    if value is None:
        return "null"
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, dict):
        return "a mapping"
    if isinstance(value, (list, tuple)):
        if len(value) <= 8 and not any(isinstance(v, (dict, list, tuple)) for v in value):
            return "[" + ", ".join(show_value(v) for v in value) + "]"
        return f"a list of {len(value)} items"
    return repr(value)


def key_path(loc: tuple) -> str:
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
    return show_value(values) if len(values) == 3 else str(len(values))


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
RodLength = Annotated[str, Rule(one_of(ROD_LENGTHS), lambda v: v in ROD_LENGTHS)]
ToleranceReference = Annotated[str, Rule(one_of(TOLERANCE_REFERENCES), lambda v: v in TOLERANCE_REFERENCES)]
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


class FileSchema(BaseModel):
    """Base of every config file schema: unknown keys, coercions and non-finite numbers are problems."""

    model_config = ConfigDict(extra="forbid", strict=True, allow_inf_nan=False, frozen=True, protected_namespaces=())


class BackboneFile(FileSchema):
    diameter_m: Diameter
    youngs_modulus_Pa: Modulus
    poisson_ratio: Poisson


class RodsFile(FileSchema):
    radius_m: Length
    angles_deg: Annotated[list[Angle], Rule("at least one rod angle", lambda v: len(v) > 0)]
    diameter_m: Diameter


class TendonFile(FileSchema):
    angle_deg: Angle
    radius_m: Length
    end_disk: int


class RobotFile(FileSchema):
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
    rod_friction_coefficient: Friction = 0.0


class ModelFile(FileSchema):
    locking: Locking | None = None
    rod_points: RodPoints | None = None
    rod_length: RodLength | None = None
    arcs_per_subsegment: Arcs | None = None
    balance: Balance | None = None
    friction_model: FrictionModel | None = None
    auto: bool | None = None
    tolerance_m: Annotated[float, Rule("a tolerance in [1e-12, 1] m", _between(1e-12, 1.0))] | None = None
    tolerance_reference: ToleranceReference | None = None


class SolverFile(FileSchema):
    method: Method | None = None
    tolerance: Tolerance | None = None
    max_iterations: Iterations | None = None
    fallback: list[Method] | None = None
    compiled: bool | None = None


class LoadFile(FileSchema):
    disk: int
    force_N: Force3 = [0.0, 0.0, 0.0]
    moment_Nm: Force3 = [0.0, 0.0, 0.0]


class StepFile(FileSchema):
    locked: list[int]
    tensions_N: list[Tension]
    friction_direction: list[Direction] | None = None
    loads: list[LoadFile] = []
    label: str | None = None


class ScenarioFile(FileSchema):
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


def schema_problem(error: Mapping[str, Any], root: type[BaseModel] | None = None) -> str:
    """One pydantic error as ``path: expected ...; found ...`` (``root``: the file schema, default scenario)."""
    loc, kind, found = tuple(error["loc"]), error["type"], error.get("input")
    if kind == "extra_forbidden":
        parent, _ = _schema_at(loc[:-1], root)
        allowed = list(parent.model_fields) if isinstance(parent, type) and issubclass(parent, BaseModel) else []
        close = difflib.get_close_matches(str(loc[-1]), allowed, n=1)
        hint = f"did you mean '{close[0]}'?" if close else "expected one of " + ", ".join(allowed)
        return f"{key_path(loc)}: unknown key; {hint}"
    if kind == "invalid_key":
        return f"{key_path(loc[:-1])}: expected text keys; found the key {show_value(found)}"
    if kind == "value_error" and isinstance(error.get("ctx", {}).get("error"), _RuleError):
        rule = error["ctx"]["error"]
        return f"{key_path(loc)}: expected {rule.expected}; found {rule.found or show_value(found)}"
    base, description = _schema_at(loc, root)
    if description is None:
        if isinstance(base, type) and issubclass(base, BaseModel):
            description = "a mapping"
        else:
            description = _BY_TYPE.get(get_origin(base) or base)
    if kind == "missing":
        return f"{key_path(loc)}: expected {description or 'a value'} (required key); found nothing"
    bounds = {"greater_than": ">", "greater_than_equal": ">=", "less_than": "<", "less_than_equal": "<="}
    if kind in bounds:
        limit = next(iter(error.get("ctx", {}).values()), "?")
        what = description if description and not description.startswith(("a number", "an integer")) else None
        base_text = "an integer" if base is int else "a number"
        expected = f"{what + ', ' if what else ''}{base_text} {bounds[kind]} {limit}"
        return f"{key_path(loc)}: expected {expected}; found {show_value(found)}"
    if kind in ("too_short", "too_long"):
        expected = f"{description or 'a list'} ({error['msg'].lower()})"
        return f"{key_path(loc)}: expected {expected}; found {show_value(found)}"
    if kind == "finite_number":
        return f"{key_path(loc)}: expected a finite number; found {show_value(found)}"
    generic = _BY_ERROR.get(kind.split("_")[0], f"valid input ({error['msg']})")
    return f"{key_path(loc)}: expected {description or generic}; found {show_value(found)}"
