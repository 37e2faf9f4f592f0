"""The schema of inverse-problem files (``same_shape``, ``plan``, ``place_locks``, ``calibrate``): the pydantic
models of every key, with the value rules of :mod:`tdcr_nlp.scenario_schema` (layer 5). Loading, the cross-field
checks and running them are :mod:`tdcr_nlp.inverse_config`.
"""

from __future__ import annotations

from typing import Annotated

from pydantic import Field

from tdcr_nlp.scenario_schema import Direction, FileSchema, LoadFile, Rule, Vector3, one_of

COMMAND_KIND = {"same-shape": "same_shape", "plan": "plan", "place-locks": "place_locks", "calibrate": "calibrate"}
KIND_COMMAND = {kind: command for command, kind in COMMAND_KIND.items()}  # the command that reads each kind


NonNegative = Annotated[float, Rule("a number >= 0", lambda v: v >= 0)]
Positive = Annotated[float, Rule("a number > 0", lambda v: v > 0)]
Count = Annotated[int, Rule("an integer >= 1", lambda v: v >= 1)]


def _choice(*names: str) -> Rule:
    return Rule(one_of(names), lambda v: v in names)


class InverseStepFile(FileSchema):
    """A step: locks, tensions in N or in multiples of the 90-degree tension, optional loads/directions."""

    locked: list[int]
    tensions_N: list[Annotated[float, Rule("a tension in [0, 1e+06] N", lambda v: 0 <= v <= 1e6)]] | None = None
    tensions_tau: list[Annotated[float, Rule("a multiple of the 90-degree tension in [0, 1000]",
                                             lambda v: 0 <= v <= 1e3)]] | None = None
    friction_direction: list[Direction] | None = None
    loads: list[LoadFile] = []
    label: str | None = None


class _InverseFile(FileSchema):
    kind: str
    name: str | None = None
    scenario: str = Field(description="a scenario file path (relative to this file)")
    gravity_m_s2: Vector3 | None = None
    max_tension_N: Positive = 10.0
    verbose: bool = False


class SameShapeFile(_InverseFile):
    kind: Annotated[str, _choice("same_shape")]
    sequence: Annotated[list[InverseStepFile], Rule("at least one step", lambda v: len(v) > 0)]
    target_sequence: list[InverseStepFile] | None = None
    target_csv: str | None = None
    cmi_objective: Annotated[str, _choice("min", "max")] | None = None
    shape_tolerance_m: Positive | None = None
    disk_weights: list[NonNegative] | None = None


class TargetFile(FileSchema):
    tip_position_m: Vector3 | None = None
    tip_direction: Vector3 | None = None
    position_tolerance_m: Positive = 1e-4
    direction_tolerance_deg: Positive = 1.0


class PlanFile(_InverseFile):
    kind: Annotated[str, _choice("plan")]
    target: TargetFile
    lock_disks: list[int] | None = None
    max_steps: Annotated[int,
                         Rule("an integer in 1..4 (the candidate orders grow factorially)", lambda v: 1 <= v <= 4)] = 2
    orders: list[list[int]] | None = None
    stiffness: Annotated[str, _choice("max", "min", "none")] = "max"
    effort_weight: NonNegative = 0.01


class PlacementTaskFile(FileSchema):
    """A task of the user's for ``place-locks``: a target tip position/pose or the final shape of a sequence."""

    target: TargetFile | None = None
    target_sequence: list[InverseStepFile] | None = None
    candidate_disks: list[int]
    fixed_locks: list[int] = [0]
    lock_order: Annotated[str, _choice("proximal_first", "distal_first", "every")] = "proximal_first"
    measure: Annotated[str, _choice("cmi", "compliance_along")] = "cmi"
    direction: Vector3 | None = None
    tensions: Annotated[str, _choice("stiffest", "least_effort")] = "stiffest"
    effort_weight: NonNegative = 0.01
    shape_tolerance_m: Positive = 1e-4


class PlaceLocksFile(_InverseFile):
    kind: Annotated[str, _choice("place_locks")]
    task: PlacementTaskFile | None = None
    shapes: list[Annotated[str, _choice("C", "S")]] = ["C", "S"]
    configurations: list[Annotated[int, Rule("1 or 2", lambda v: v in (1, 2))]] = [1, 2]
    n_locks: Count = 1
    objective: Annotated[str, _choice("min", "max")] = "min"
    tension_N: Positive | None = None
    max_exhaustive: Annotated[int, Rule("an integer in 1..100000 (layouts solved exhaustively)",
                                        lambda v: 1 <= v <= 100_000)] = 500


class ConfigurationFile(FileSchema):
    group: str | None = None
    sequence: Annotated[list[InverseStepFile], Rule("at least one step", lambda v: len(v) > 0)]


class SyntheticFile(FileSchema):
    youngs_modulus_Pa: Positive
    angles_deg: Vector3 = [0.0, 0.0, 0.0]
    noise_m: NonNegative = 0.0
    seed: int = 0


class CalibrateFile(_InverseFile):
    kind: Annotated[str, _choice("calibrate")]
    configurations: dict[str, ConfigurationFile]
    measurements_csv: str | None = None
    synthetic: SyntheticFile | None = None
    holdout: list[str] = []
    gravity_frame: Annotated[str, _choice("base", "measurement")] = "base"
    method: Annotated[str, _choice("gauss_newton", "ipopt")] = "gauss_newton"
    report_disks: list[int] | None = None
    fit_youngs_modulus: bool = True
    fit_rotation: bool = True


InverseFile = SameShapeFile | PlanFile | PlaceLocksFile | CalibrateFile
SCHEMAS: dict[str, type[InverseFile]] = {
    "same_shape": SameShapeFile, "plan": PlanFile, "place_locks": PlaceLocksFile, "calibrate": CalibrateFile,
}
