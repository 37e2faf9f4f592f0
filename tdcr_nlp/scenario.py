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

import math
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any, TypeVar
from collections.abc import Mapping

import numpy as np
from pydantic import BaseModel, ValidationError

from tdcr_nlp.errors import ModelError, ScenarioError
from tdcr_nlp.loading import PULL, RELEASE, Environment, PointWrench, Step
from tdcr_nlp.model.problem import ModelOptions
from tdcr_nlp.robot import RodSet, Robot, Tendon
from tdcr_nlp.solve.backends import SolverOptions
from tdcr_nlp.scenario_schema import ScenarioFile, key_path, schema_problem, show_value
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
        ``compiled`` as the file gives it, False when it does not (``compiled_given``; ``tdcr-nlp solve`` then
        runs with ``"auto"``, see :func:`tdcr_nlp.solve.compiled.compiled_functions`).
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
    model_tolerance_reference: str = "discretisation"  # what model_tolerance_m is against (model_selection)
    compiled_given: bool = False  # the file sets solver.compiled (otherwise ``tdcr-nlp solve`` means "auto")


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
            problems.append(f"{key_path(loc)}: expected an integer in {lowest}..{n} (robot.n_disks); found {value}")
        elif n is None and value < lowest:
            problems.append(f"{key_path(loc)}: expected an integer >= {lowest}; found {value}")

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

    def lock_list_problems(where: str, locks: list) -> bool:
        """Distinct disks, and none where there are no rods to lock (the rule of the robot's lock disks and of
        every step's locks); whether the list was refused for want of rods."""
        repeated = sorted({lock for lock in locks if locks.count(lock) > 1})
        if repeated:
            problems.append(f"{where}: expected distinct disk indices; found {show_value(repeated)} repeated")
        if locks and has_rods is False:
            problems.append(f"{where}: expected [] (robot.rods is omitted: nothing to lock); found {show_value(locks)}")
            return True
        return False

    if lock_disks is not _INVALID:
        for i, lock in enumerate(lock_disks):
            disk_index(("robot", "lock_disks", i), lock, 0)
        lock_list_problems("robot.lock_disks", lock_disks)

    locks_a_portion = False
    for e in range(raw.length("sequence") or 0):
        locked = raw.get("sequence", e, "locked")
        if isinstance(locked, list):
            locks_a_portion = locks_a_portion or len(set(locked)) >= 2
            if not lock_list_problems(f"sequence[{e}].locked", locked) and isinstance(lock_disks, list) and has_rods:
                for i, lock in enumerate(locked):
                    if lock not in lock_disks:
                        problems.append(
                            f"sequence[{e}].locked[{i}]: expected one of robot.lock_disks {show_value(lock_disks)}; "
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
    rod_mu = raw.get("robot", "rod_friction_coefficient", default=0.0)
    if isinstance(rod_mu, (int, float)) and not isinstance(rod_mu, bool) and rod_mu > 0.0 and locking != "rod_axial":
        problems.append(f"robot.rod_friction_coefficient: expected 0 (rod friction needs model.locking 'rod_axial': "
                        f"the rods must be axial springs; model.locking is {locking!r}); found {rod_mu}")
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
        rod_friction_coefficient=r.rod_friction_coefficient,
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
    model_reference = str(model.pop("tolerance_reference", "discretisation"))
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
        model_tolerance_reference=model_reference,
        steps=steps,
        compliance=cfg.compliance,
        solver=SolverOptions(**solver),
        source=source,
        compiled_given="compiled" in solver,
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
        found = "an empty document" if data is None else show_value(data)
        raise ScenarioError(source, problems + [f"{ROOT}: expected a mapping of scenario keys; found {found}"])
    if data.get("model") == "auto":  # shorthand for {auto: true}
        data = {**data, "model": {"auto": True}}
    cfg, bad = None, []
    try:
        cfg = ScenarioFile.model_validate(data)
    except ValidationError as exc:
        errors = exc.errors(include_url=False)
        problems = problems + [schema_problem(e) for e in errors]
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
    if isinstance(data, dict) and "kind" in data:  # a study or inverse-problem file: say which command reads it
        from tdcr_nlp.config_files import other_file_problem

        problem = other_file_problem(data["kind"], "a scenario file (no kind key)")
        if problem is not None:
            raise ScenarioError(source, duplicates + [problem])
    return _parse(data, source, default_name, duplicates)


def validate_file_schema(root: type[FileModel], data: object) -> tuple[FileModel | None, list[str], list[tuple]]:
    """Validate parsed YAML against a file schema; return ``(model or None, problems, bad locations)``.

    Shared by the other file kinds (study configurations) so that every file reports problems alike.
    """
    try:
        return root.model_validate(data), [], []
    except ValidationError as exc:
        errors = exc.errors(include_url=False)
        return None, [schema_problem(e, root) for e in errors], [tuple(e["loc"]) for e in errors]


def read_kinded_file(path: Path, schemas: Mapping[str, type[FileModel]],
                     what: str) -> tuple[str, FileModel | None, list[str]]:
    """Read a YAML file whose ``kind`` key picks its schema (study and inverse-problem files).

    Returns ``(kind, validated model or None, problems)``. A root that is not a mapping, or an unknown kind,
    raises ScenarioError at once (nothing else can be checked then).
    """
    data = read_yaml_file(path)
    if not isinstance(data, dict):
        raise ScenarioError(str(path), [f"(root): expected a mapping of {what} keys; found {show_value(data)}"])
    kind = data.get("kind")
    if not isinstance(kind, str) or kind not in schemas:
        from tdcr_nlp.config_files import other_file_problem  # (another file type's: the command that reads it)

        expected = f"{'an' if what[0] in 'aeiou' else 'a'} {what} file (kind one of {', '.join(schemas)})"
        problem = other_file_problem(kind, expected) or f"kind: expected one of {', '.join(schemas)}; found {kind!r}"
        raise ScenarioError(str(path), [problem])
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
