"""Compliance studies of the seed paper's section VI (layer 4): tidy rows, no file formats.

* :func:`lock_position_study` - seed VI-C / Fig. 7 (docs/model.md section 11): locks at ``{0, d, n}``,
  configuration 1 ``Z = ({0}, tau1), ({0, d}, tau2)`` and configuration 2 ``Z = ({n}, tau1), ({d, n}, tau2)``;
  C-shape ``tau1 = tau2 = (tau, 0, 0)``; S-shape ``tau1 = (tau, 0, 0)``, ``tau2 = 2 (0, tau, tau)`` for
  configuration 1 and swapped for configuration 2. No gravity, no friction. Plus the unlocked C-shape.
* :func:`same_shape_study` - seed VI-B: ``({0}, tau1), ({0, d}, tau2)`` against ``({n}, tau2), ({d, n}, tau1)``
  give nearly the same shape with different compliance.

``tau`` defaults to the 90-degree tension ``pi E (I_c + n_b I_b) / (2 L r_d)`` (seed VI-C).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, replace
from collections.abc import Sequence

import numpy as np

from tdcr_nlp.analysis.compliance import ComplianceResult, compliance
from tdcr_nlp.analysis.executor import PieceOutput, Progress
from tdcr_nlp.analysis.sequence import SequenceResult, SequenceRunner
from tdcr_nlp.bounded_cache import BoundedCache
from tdcr_nlp.errors import ModelError, OptionsError
from tdcr_nlp.loading import Environment, Step
from tdcr_nlp.model.problem import ModelOptions
from tdcr_nlp.robot import Robot
from tdcr_nlp.solve.backends import SolverOptions



def _study_robot(robot: Robot, lock_disks: tuple[int, ...]) -> Robot:
    return replace(robot, lock_disks=lock_disks, friction_coefficient=0.0)


def shape_tensions(shape: str, configuration: int, tau: float, n_tendons: int = 3) -> tuple[tuple, tuple]:
    """``(tau1, tau2)`` of the study's C- or S-shape for configuration 1 or 2 (three tendons)."""
    if n_tendons != 3:
        raise ModelError("the seed's study tensions are defined for three tendons")
    c_tension = (tau, 0.0, 0.0)
    if shape == "C":
        return c_tension, c_tension
    if shape == "S":
        s_tension = (0.0, 2.0 * tau, 2.0 * tau)
        return (c_tension, s_tension) if configuration == 1 else (s_tension, c_tension)
    raise OptionsError(f"shape must be 'C' or 'S'; got {shape!r}")


def configuration_steps(configuration: int, d: int, n: int, tau1: tuple, tau2: tuple) -> list[Step]:
    """The two steps of configuration 1 (proximal portion locked) or 2 (distal portion locked)."""
    if configuration == 1:
        return [Step((0,), tau1, label="bend"), Step((0, d), tau2, label="lock proximal")]
    if configuration == 2:
        return [Step((n,), tau1, label="bend"), Step((d, n), tau2, label="lock distal")]
    raise OptionsError(f"configuration must be 1 or 2; got {configuration}")


def _row(locking: str, configuration: int, shape: str, d: int, *, result: SequenceResult,
         comp: ComplianceResult | None) -> dict:
    final = result.final
    tip = final.tip_position
    return {
        "locking": locking,
        "configuration": configuration,
        "shape": shape,
        "d": d,
        "success": bool(result.success),
        "cmi_m_N": comp.cmi if comp else float("nan"),
        "sigma1_m_N": comp.singular_values[0] if comp else float("nan"),
        "sigma2_m_N": comp.singular_values[1] if comp else float("nan"),
        "sigma3_m_N": comp.singular_values[2] if comp else float("nan"),
        "near_singular": bool(comp.near_singular) if comp else True,
        "jacobian_condition": comp.jacobian_condition if comp else float("nan"),
        "tip_x_m": tip[0],
        "tip_y_m": tip[1],
        "tip_z_m": tip[2],
        "stable": bool(final.stability.stable),
        "residual_norm": final.residual_norm,
    }


@dataclass(frozen=True)
class LockPositionTask:
    """One run of the Fig. 7 study (a piece for :mod:`tdcr_nlp.analysis.executor`).

    ``configuration = 0`` with ``d = -1`` is the unlocked C-shape of ``locking``.
    """

    robot: Robot
    locking: str
    configuration: int
    shape: str
    d: int
    tau: float
    model: ModelOptions
    solver: SolverOptions | None


def lock_position_tasks(
    robot: Robot,
    *,
    d_values: list[int] | None = None,
    lockings: tuple[str, ...] = ("internal_moment", "rod_axial"),
    shapes: tuple[str, ...] = ("C", "S"),
    configurations: tuple[int, ...] = (1, 2),
    tau: float | None = None,
    model: ModelOptions = ModelOptions(),
    solver: SolverOptions | None = None,
) -> list[LockPositionTask]:
    """The study's runs in row order: the unlocked C-shapes, then every (locking, shape, configuration, d)."""
    n = robot.n_disks
    d_values = list(range(1, n)) if d_values is None else list(d_values)
    tau = robot.ninety_degree_tension() if tau is None else tau
    jobs = [(lk, 0, "C", -1) for lk in lockings]
    jobs += [(lk, c, s, d) for lk in lockings for s in shapes for c in configurations for d in d_values]
    return [LockPositionTask(robot, lk, c, s, d, tau, model, solver) for lk, c, s, d in jobs]


# the rest state and first step that runs share (every d of a shape and configuration, and the unlocked C-shape
# with configuration 1's: the first step engages lock 0 or n alone, and the lock at d is a parameter it does not
# use), solved once per study
_SHARED_STARTS: BoundedCache[tuple] = BoundedCache(16)


def solve_lock_position(task: LockPositionTask) -> PieceOutput:
    """One run of :func:`lock_position_study`: its row, and its time apart."""
    robot, n, tau = task.robot, task.robot.n_disks, task.tau
    lock_disks = (0, n) if task.d < 0 else (0, task.d, n)
    model = replace(task.model, locking=task.locking)
    runner = SequenceRunner(_study_robot(robot, lock_disks), model, task.solver)
    start = time.perf_counter()
    if task.configuration == 0:
        steps = [Step((0,), (tau, 0.0, 0.0), label="bend")]
    else:
        tau1, tau2 = shape_tensions(task.shape, task.configuration, tau, len(robot.tendons))
        steps = configuration_steps(task.configuration, task.d, n, tau1, tau2)
    shared_key = (_study_robot(robot, (0, n)), model, task.solver, steps[0])
    shared = _SHARED_STARTS.get(shared_key)
    result = runner.run(steps, Environment(), solved=shared or ())
    if shared is None and result.steps and result.steps[0].success:
        _SHARED_STARTS.put(shared_key, (result.rest, result.steps[0]))
    comp = (compliance(result.final, runner.chain.options.compiled)
            if result.success and len(result.steps) == len(steps) else None)
    row = _row(task.locking, task.configuration, task.shape, task.d, result=result, comp=comp)
    message = (f"{task.locking} configuration {task.configuration} {task.shape}-shape d={task.d}: "
               f"CMI {row['cmi_m_N']:.4g}")
    return PieceOutput((row,), {"locking": task.locking, "configuration": task.configuration, "shape": task.shape,
                                "d": task.d, "solve_time_s": time.perf_counter() - start}, message)


def lock_position_study(
    robot: Robot,
    *,
    d_values: list[int] | None = None,
    lockings: tuple[str, ...] = ("internal_moment", "rod_axial"),
    shapes: tuple[str, ...] = ("C", "S"),
    configurations: tuple[int, ...] = (1, 2),
    tau: float | None = None,
    model: ModelOptions = ModelOptions(),
    solver: SolverOptions | None = None,
    progress: Progress | None = None,
) -> list[dict]:
    """CMI against the middle lock position ``d`` (seed Fig. 7); one row per run, plus unlocked C-shapes,
    in this process (the CLI runs the same :func:`lock_position_tasks` through the executor).

    Rows have ``configuration = 0`` and ``d = -1`` for the unlocked C-shape of each locking formulation.
    """
    tasks = lock_position_tasks(robot, d_values=d_values, lockings=lockings, shapes=shapes,
                                configurations=configurations, tau=tau, model=model, solver=solver)
    _SHARED_STARTS.clear()  # each study solves its shared first steps itself, as a new process would
    rows: list[dict] = []
    for index, task in enumerate(tasks, start=1):
        output = solve_lock_position(task)
        rows += output.rows
        if progress:
            progress(index, len(tasks), output.message)
    return rows


@dataclass(frozen=True)
class SameShapePair:
    """One ``d`` of the same-shape strategy: both sequences, their compliances and the shape gap."""

    d: int
    proximal: SequenceResult
    distal: SequenceResult
    proximal_compliance: ComplianceResult | None
    distal_compliance: ComplianceResult | None
    max_disk_distance_m: float

    @property
    def success(self) -> bool:
        """Both sequences converged."""
        return (self.proximal.success and self.distal.success
                and self.proximal_compliance is not None and self.distal_compliance is not None)

    @property
    def cmi_ratio(self) -> float:
        """CMI of the distal-locked sequence over that of the proximal-locked one."""
        if not self.success:
            return float("nan")
        assert self.distal_compliance is not None and self.proximal_compliance is not None  # success says so
        return self.distal_compliance.cmi / self.proximal_compliance.cmi

    def row(self, locking: str) -> dict:
        """Tidy row for CSV output."""
        return {
            "locking": locking,
            "d": self.d,
            "success": self.success,
            "max_disk_distance_m": self.max_disk_distance_m,
            "cmi_proximal_locked_m_N": self.proximal_compliance.cmi if self.proximal_compliance else float("nan"),
            "cmi_distal_locked_m_N": self.distal_compliance.cmi if self.distal_compliance else float("nan"),
            "cmi_ratio_distal_over_proximal": self.cmi_ratio,
            "tip_distance_m": float(np.linalg.norm(self.proximal.final.tip_position - self.distal.final.tip_position)),
        }


def same_shape_study(
    robot: Robot,
    *,
    d_values: Sequence[int] = (4, 8, 12),
    tau1: Sequence[float] | None = None,
    tau2: Sequence[float] | None = None,
    locking: str = "internal_moment",
    model: ModelOptions = ModelOptions(),
    solver: SolverOptions | None = None,
    progress: Progress | None = None,
) -> list[SameShapePair]:
    """Seed VI-B: ``({0}, tau1), ({0, d}, tau2)`` against ``({n}, tau2), ({d, n}, tau1)``, no gravity/friction.

    Defaults: ``tau1 = (tau, 0, 0)``, ``tau2 = 2 (0, tau, tau)`` with the 90-degree tension ``tau`` (an S-shape).
    """
    n = robot.n_disks
    tau = robot.ninety_degree_tension()
    tau1 = (tau, 0.0, 0.0) if tau1 is None else tuple(tau1)
    tau2 = (0.0, 2.0 * tau, 2.0 * tau) if tau2 is None else tuple(tau2)
    pairs = []
    for index, d in enumerate(d_values, start=1):
        runner = SequenceRunner(_study_robot(robot, (0, d, n)), replace(model, locking=locking), solver)
        proximal = runner.run([Step((0,), tau1), Step((0, d), tau2)])
        distal = runner.run([Step((n,), tau2), Step((d, n), tau1)])
        both = proximal.success and distal.success and len(proximal.steps) == len(distal.steps) == 2
        gap = (float(np.max(np.linalg.norm(proximal.final.disk_positions - distal.final.disk_positions, axis=1)))
               if both else float("nan"))
        pairs.append(
            SameShapePair(
                d=d,
                proximal=proximal,
                distal=distal,
                proximal_compliance=compliance(proximal.final, runner.chain.options.compiled) if both else None,
                distal_compliance=compliance(distal.final, runner.chain.options.compiled) if both else None,
                max_disk_distance_m=gap,
            )
        )
        if progress:
            progress(index, len(d_values),
                     f"same shape d={d}: largest disk gap {gap * 1e3:.3f} mm, CMI ratio {pairs[-1].cmi_ratio:.3g}")
    return pairs
