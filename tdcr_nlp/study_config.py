"""Study configuration files (YAML) and running them to CSV, figures and a summary (layer 5).

A study file names its ``kind``, a ``scenario`` file (relative to the study file) that supplies the robot,
model settings and solver (its sequence, gravity and friction are not used: the studies are frictionless and
without gravity, as in seed section VI), and the kind's own keys:

``kind: lock_position_compliance`` (seed Fig. 7)
    ``d_values`` (default 1..n-1), ``lockings``, ``shapes`` (``C``/``S``), ``configurations`` (1/2),
    ``tension_N`` (default: the 90-degree tension).
``kind: same_shape`` (seed VI-B)
    ``d_values`` (default [4, 8, 12]), ``lockings``, ``tau1_N``, ``tau2_N`` (defaults ``(tau, 0, 0)`` and
    ``2 (0, tau, tau)``).

Problems are reported like scenario problems: every one, with key path, expectation and what was found.
"""

from __future__ import annotations

import os
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Annotated, Any, Literal
from collections.abc import Callable

from pydantic import AfterValidator, BaseModel, ConfigDict, Field

from tdcr_nlp.analysis.executor import ExecutorOptions
from tdcr_nlp.analysis.studies import same_shape_study
from tdcr_nlp.errors import InputError, ScenarioError
from tdcr_nlp.model.problem import LOCKING_FORMULATIONS
from tdcr_nlp.model.stick_slip import FRICTION_MODELS
from tdcr_nlp.plotting import plot_lock_position_study, plot_same_shape
from tdcr_nlp.results_io import save_figure, write_csv, write_json
from tdcr_nlp.scenario import Scenario, read_kinded_file, read_yaml_file, referenced_scenario
from tdcr_nlp.scenario_schema import Method


def _check(expected: str, ok):
    def check(value):
        if not ok(value):
            raise InputError(expected)
        return value

    return AfterValidator(check)


Locking = Annotated[str, _check("one of " + ", ".join(LOCKING_FORMULATIONS), lambda v: v in LOCKING_FORMULATIONS),
                    Field(description="one of " + ", ".join(LOCKING_FORMULATIONS))]
FrictionModel = Annotated[str, _check("one of " + ", ".join(FRICTION_MODELS), lambda v: v in FRICTION_MODELS),
                          Field(description="one of " + ", ".join(FRICTION_MODELS))]
Tension3 = Annotated[
    list[Annotated[float, Field(ge=0.0, le=1e6)]],
    _check("3 tensions >= 0 N", lambda v: len(v) == 3),
    Field(description="3 tensions >= 0 N"),
]


class _StudyFile(BaseModel):
    model_config = ConfigDict(extra="forbid", strict=True, frozen=True, allow_inf_nan=False)
    kind: str
    name: str | None = None
    scenario: str = Field(description="a scenario file path (relative to the study file)")
    d_values: list[Annotated[int, Field(ge=1, le=1000)]] | None = None
    lockings: list[Locking] = ["internal_moment", "rod_axial"]


class LockPositionStudyFile(_StudyFile):
    """Schema of ``kind: lock_position_compliance``."""

    kind: Literal["lock_position_compliance"]
    shapes: list[Literal["C", "S"]] = ["C", "S"]
    configurations: list[Literal[1, 2]] = [1, 2]
    tension_N: Annotated[float, Field(gt=0.0, le=1e6)] | None = None


class SameShapeStudyFile(_StudyFile):
    """Schema of ``kind: same_shape``."""

    kind: Literal["same_shape"]
    tau1_N: Tension3 | None = None
    tau2_N: Tension3 | None = None


class CosseratGridFile(BaseModel):
    """One Cosserat grid: scheme and resolution."""

    model_config = ConfigDict(extra="forbid", strict=True, frozen=True, allow_inf_nan=False)
    scheme: Literal["rk4", "collocation"] = "rk4"
    intervals_per_subsegment: Annotated[int, Field(ge=1, le=64)] = 4
    collocation_degree: Annotated[int, Field(ge=1, le=6)] = 3


class SpeedAccuracyStudyFile(BaseModel):
    """Schema of ``kind: speed_accuracy`` (scenes are scenario files; their robots must be frictionless)."""

    model_config = ConfigDict(extra="forbid", strict=True, frozen=True, allow_inf_nan=False)
    kind: Literal["speed_accuracy"]
    name: str | None = None
    scenes: list[str] = Field(min_length=1, description="scenario file paths (relative to the study file)")
    solvers: list[Method] = ["newton", "chord", "ipopt", "least_squares"]
    compiled: bool = False
    cosserat_grids: list[CosseratGridFile] = []
    reference: CosseratGridFile = CosseratGridFile(scheme="collocation", intervals_per_subsegment=4)
    repeats: Annotated[int, Field(ge=1, le=1000)] = 3


class RobustnessStudyFile(BaseModel):
    """Schema of ``kind: robustness`` (random scenes on the seed robot with locks at 0, 4, 8, 12, 16)."""

    model_config = ConfigDict(extra="forbid", strict=True, frozen=True, allow_inf_nan=False)
    kind: Literal["robustness"]
    name: str | None = None
    scenes: Annotated[int, Field(ge=1, le=100000)] = 1000
    seed: int = 2026
    methods: list[Method] = ["newton", "chord", "ipopt", "least_squares", "pseudo_transient"]
    direct_subset: Annotated[int, Field(ge=0, le=100000)] = 250
    locking: Locking = "internal_moment"
    friction_model: FrictionModel = "direction_rule"
    compiled: bool = False


StudyFile = LockPositionStudyFile | SameShapeStudyFile | SpeedAccuracyStudyFile | RobustnessStudyFile
SCHEMAS: dict[str, type[StudyFile]] = {
    "lock_position_compliance": LockPositionStudyFile,
    "same_shape": SameShapeStudyFile,
    "speed_accuracy": SpeedAccuracyStudyFile,
    "robustness": RobustnessStudyFile,
}


@dataclass(frozen=True)
class Study:
    """A validated study: its settings and the scenario it takes the robot from."""

    name: str
    kind: str
    config: StudyFile
    scenario: Scenario | None
    source: str
    scenes: tuple[Scenario, ...] = ()


def _d_value_problems(valid: list[int], n: int, given: list) -> list[str]:
    """``d_values`` entries outside 1..n-1 (``valid``: the entries the schema accepted, ``given``: all)."""
    return [f"d_values[{i}]: expected a disk index in 1..{n - 1} (robot.n_disks - 1); found {d}"
            for i, d in enumerate(given) if d in valid and not 1 <= d <= n - 1]


def load_study(path: str | os.PathLike) -> Study:
    """Read and validate a study file and its scenario.

    Raises
    ------
    ScenarioError
        Every problem of the study file (and of its scenario file), one line each.
    """
    path = Path(path)
    kind, config, problems = read_kinded_file(path, SCHEMAS, "study")
    scenario = None
    if isinstance(config, RobustnessStudyFile):
        return Study(name=config.name or path.stem, kind=kind, config=config, scenario=None, source=str(path))
    if isinstance(config, SpeedAccuracyStudyFile):
        scenes = []
        for i, name in enumerate(config.scenes):
            scene, scene_problems = referenced_scenario(path.parent, name, f"scenes[{i}]")
            problems += scene_problems
            if scene is None:
                continue
            if scene.robot.friction_coefficient > 0:
                problems.append(f"scenes[{i}]: expected a frictionless robot (the Cosserat reference has no friction); "
                                f"found {scene.robot.friction_coefficient}")
            scenes.append(scene)
        if problems:
            raise ScenarioError(str(path), problems)
        return Study(name=config.name or path.stem, kind=kind, config=config, scenario=None, source=str(path),
                     scenes=tuple(scenes))
    if config is None and kind in ("lock_position_compliance", "same_shape"):
        # the schema found problems: still check what the cross-field rules can, from the raw file
        raw = read_yaml_file(path)
        name, d_values = raw.get("scenario"), raw.get("d_values")
        if isinstance(name, str):
            scenario, scenario_problems = referenced_scenario(path.parent, name, "scenario")
            problems += scenario_problems
            if scenario is not None and isinstance(d_values, list):
                problems += _d_value_problems([d for d in d_values if isinstance(d, int) and not isinstance(d, bool)
                                               and d >= 1], scenario.robot.n_disks, d_values)
    if isinstance(config, _StudyFile):
        scenario, scenario_problems = referenced_scenario(path.parent, config.scenario, "scenario")
        problems += scenario_problems
        if scenario is not None and config.d_values is not None:
            problems += _d_value_problems(config.d_values, scenario.robot.n_disks, config.d_values)
        if scenario is not None and len(scenario.robot.tendons) != 3:
            problems.append("scenario: expected a robot with 3 tendons (the seed's study tensions); found "
                            f"{len(scenario.robot.tendons)}")
    if problems:
        raise ScenarioError(str(path), problems)
    assert config is not None  # there when nothing is wrong
    return Study(name=config.name or path.stem, kind=kind, config=config, scenario=scenario, source=str(path))


def _cosserat_options(grid):
    from tdcr_nlp.model.cosserat import CosseratOptions

    return CosseratOptions(scheme=grid.scheme, intervals_per_subsegment=grid.intervals_per_subsegment,
                           collocation_degree=grid.collocation_degree)


def _grid_label(grid) -> str:
    if grid.scheme == "rk4":
        return f"Cosserat RK4 N={grid.intervals_per_subsegment}"
    return f"Cosserat Gauss{grid.collocation_degree} N={grid.intervals_per_subsegment}"


def _speed_accuracy_tasks(study: Study) -> list:
    from dataclasses import replace as _replace

    from tdcr_nlp.analysis.model_selection import constant_curvature_applies
    from tdcr_nlp.analysis.speed_accuracy import Scene, SpeedAccuracyTask, default_variants

    cfg = study.config
    assert isinstance(cfg, SpeedAccuracyStudyFile)
    tasks = []
    for scenario in study.scenes:
        locked = any(len(set(step.locked)) >= 2 for step in scenario.steps)
        applies = constant_curvature_applies(scenario.robot, scenario.steps, scenario.environment)
        variants = default_variants(locked, applies)
        solvers = [(name, _replace(scenario.solver, method=name)) for name in cfg.solvers]
        if cfg.compiled:
            solvers += [(f"{name} compiled", _replace(scenario.solver, method=name, compiled=True))
                        for name in ("newton", "chord") if name in cfg.solvers]
        scene = Scene(scenario.name, scenario.robot, scenario.steps, scenario.environment)
        tasks.append(SpeedAccuracyTask(
            scene, tuple(variants), tuple(solvers),
            tuple((_grid_label(g), _cosserat_options(g)) for g in cfg.cosserat_grids),
            _cosserat_options(cfg.reference), cfg.repeats, ("PCC IM", "PCC RA")))
    return tasks


def _finish_speed_accuracy(study: Study, rows: list[dict], out: Path) -> dict[str, Any]:
    from tdcr_nlp.plotting import plot_speed_accuracy

    cfg = study.config
    assert isinstance(cfg, SpeedAccuracyStudyFile)
    save_figure(out / "speed_vs_accuracy.png", *plot_speed_accuracy(rows, reference=_grid_label(cfg.reference)))
    return {"all_converged": all(r["success"] for r in rows), "runs": len(rows),
            "reference": _grid_label(cfg.reference)}


def _progress(index: int, total: int, message: str) -> None:
    print(f"[{index:3d}/{total}] {message}", file=sys.stderr, flush=True)


def study_pieces(study: Study) -> tuple[Callable, list, str] | None:
    """``(function, pieces, unit)`` of a study whose runs are independent pieces for the executor
    (robustness scenes, Fig. 7 runs, speed-accuracy scenes); None for the kinds that run in this process."""
    cfg, scenario = study.config, study.scenario
    if isinstance(cfg, RobustnessStudyFile):
        from tdcr_nlp.analysis.robustness import solve_scene, sweep_tasks
        from tdcr_nlp.model.problem import ModelOptions
        from tdcr_nlp.solve.backends import SolverOptions

        scene_tasks = sweep_tasks(cfg.scenes, cfg.seed, tuple(cfg.methods), cfg.direct_subset,
                                  ModelOptions(locking=cfg.locking, friction_model=cfg.friction_model),
                                  solver=SolverOptions(compiled=cfg.compiled))
        return solve_scene, scene_tasks, "scene"
    if isinstance(cfg, LockPositionStudyFile):
        from tdcr_nlp.analysis.studies import lock_position_tasks, solve_lock_position

        assert scenario is not None  # a lock-position study has its scenario
        tasks = lock_position_tasks(scenario.robot, d_values=cfg.d_values, lockings=tuple(cfg.lockings),
                                    shapes=tuple(cfg.shapes), configurations=tuple(cfg.configurations),
                                    tau=cfg.tension_N, model=scenario.model, solver=scenario.solver)
        return solve_lock_position, tasks, "run"
    if isinstance(cfg, SpeedAccuracyStudyFile):
        from tdcr_nlp.analysis.speed_accuracy import speed_accuracy_piece

        return speed_accuracy_piece, _speed_accuracy_tasks(study), "scene"
    return None


def run_study(study: Study, out: str | os.PathLike, show_progress: bool = True,
              execution: ExecutorOptions | None = None, resume: bool = False) -> dict[str, Any]:
    """Run a study; write ``rows.csv``, the figure and ``summary.json`` into ``out``; return the summary.

    Studies of independent pieces run through the executor (``execution``: local workers or a Dask
    cluster) with a checkpoint in ``out`` (``resume``: finish an interrupted run); their per-piece times go to
    ``timings.csv`` and the whole run's to ``timings.json``, so ``rows.csv`` and ``summary.json`` do not depend
    on where or in how many sittings the study ran.

    Raises
    ------
    tdcr_nlp.checkpoint.Interrupted
        Ctrl-C; the finished pieces are kept (see :mod:`tdcr_nlp.checkpoint`).
    """
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    cfg, scenario = study.config, study.scenario
    progress = _progress if show_progress else None
    start = time.perf_counter()
    summary: dict[str, Any] = {"name": study.name, "kind": study.kind,
                               "scenario": scenario.source if scenario else [s.source for s in study.scenes] or None}
    timings: dict[str, Any] = {}
    plan = study_pieces(study)
    if plan is not None:
        from tdcr_nlp.checkpoint import run_resumable, write_rows

        execution = execution or ExecutorOptions(workers=1)
        function, pieces, unit = plan
        outputs = run_resumable(study.kind, function, pieces, out, execution, resume=resume, unit=unit,
                                show_progress=show_progress)
        write_rows(out, outputs)
        rows = [row for output in outputs for row in output.rows]
        timings["where"] = execution.where
    if study.kind == "lock_position_compliance":
        save_figure(out / "cmi_vs_lock_position.png", *plot_lock_position_study(rows))
        summary["unlocked_c_shape_cmi_m_N"] = {r["locking"]: r["cmi_m_N"] for r in rows if r["configuration"] == 0}
        summary["paper_unlocked_c_shape_cmi"] = 1.36
        summary["all_converged"] = all(r["success"] for r in rows)
        summary["runs"] = len(rows)
    elif isinstance(cfg, RobustnessStudyFile):
        from tdcr_nlp.analysis.robustness import summarise
        from tdcr_nlp.plotting import plot_robustness

        save_figure(out / "robustness_map.png", *plot_robustness(rows, tuple(cfg.methods)))
        report = summarise(rows)
        summary.update(report)
        summary["all_converged"] = report["scenes_converged_share"] == 1.0
    elif study.kind == "speed_accuracy":
        summary.update(_finish_speed_accuracy(study, rows, out))
    else:
        assert isinstance(cfg, SameShapeStudyFile) and scenario is not None
        rows, pairs_by_locking = [], {}
        for locking in cfg.lockings:
            pairs = same_shape_study(
                scenario.robot,
                d_values=cfg.d_values or [4, 8, 12],
                tau1=cfg.tau1_N,
                tau2=cfg.tau2_N,
                locking=locking,
                model=scenario.model,
                solver=scenario.solver,
                progress=progress,
            )
            pairs_by_locking[locking] = pairs
            rows += [pair.row(locking) for pair in pairs]
            save_figure(out / f"same_shape_{locking}.png", *plot_same_shape(pairs))
        write_csv(out / "rows.csv", rows)
        summary["all_converged"] = all(r["success"] for r in rows)
        summary["pairs"] = rows
    timings["elapsed_s"] = time.perf_counter() - start
    write_json(out / "summary.json", summary)
    write_json(out / "timings.json", timings)
    return {**summary, **timings}
