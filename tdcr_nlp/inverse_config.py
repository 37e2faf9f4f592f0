"""Inverse-problem configuration files (YAML; their schema is :mod:`tdcr_nlp.inverse_schema`) and running them to
result files (layer 5).

An inverse file names its ``kind``, a ``scenario`` file (relative to the inverse file) that supplies the robot,
model settings, solver and gravity (its sequence is not used), and the kind's own keys. Tensions of a step are
``tensions_N`` [N] or ``tensions_tau`` (multiples of the robot's 90-degree tension, seed VI-C).

``kind: same_shape``   (``tdcr-nlp same-shape``)
    ``sequence`` (the lock layouts sought, their tensions the warm start), ``target_sequence`` (the shape to
    reproduce, forward-solved) or ``target_csv`` (columns ``disk, x_m, y_m, z_m``), optional ``cmi_objective``
    (``min``/``max``) with ``shape_tolerance_m``, ``disk_weights``, ``max_tension_N``, ``gravity_m_s2``.
``kind: plan``         (``tdcr-nlp plan``)
    ``target`` (``tip_position_m``, ``tip_direction``, ``position_tolerance_m``, ``direction_tolerance_deg``),
    ``lock_disks``, ``max_steps``, ``orders``, ``stiffness`` (``max``/``min``/``none``), ``effort_weight``.
``kind: place_locks``  (``tdcr-nlp place-locks``)
    ``shapes``, ``configurations``, ``n_locks``, ``objective`` (``min``/``max``), ``tension_N``, ``max_exhaustive``;
    or a ``task`` of the user's: ``target`` (as for ``plan``) or ``target_sequence`` (its final disk positions,
    within ``shape_tolerance_m``), ``candidate_disks``, ``fixed_locks`` (default ``[0]``, engaged first),
    ``lock_order`` (``proximal_first``/``distal_first``/``every``), ``measure`` (``cmi``/``compliance_along``
    with ``direction``), ``tensions`` (``stiffest``/``least_effort``), ``effort_weight``; ``n_locks`` 1-3.
``kind: calibrate``    (``tdcr-nlp calibrate``)
    ``configurations`` (id -> ``{group, sequence}``), ``measurements_csv`` (columns ``config_id, disk, x_m, y_m,
    z_m``) or ``synthetic`` (``youngs_modulus_Pa``, ``angles_deg``, ``noise_m``, ``seed``), ``holdout``,
    ``gravity_frame`` (``base``/``measurement``), ``method``, ``report_disks``, ``fit_youngs_modulus``,
    ``fit_rotation``.

Problems are reported like scenario problems (every one, with key path, expectation and what was found).
"""

from __future__ import annotations

import csv
import io
import math
import os
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from tdcr_nlp.analysis.executor import ExecutorOptions
from tdcr_nlp.analysis.inverse import (
    InverseOptions,
    PlanTarget,
    calibrate,
    engagement_layouts,
    find_same_shape,
    measurement_records,
    measurements_from_records,
    place_locks,
    plan_actuation,
    synthetic_measurements,
    target_from_sequence,
)
from tdcr_nlp.errors import ModelError, OutputError, ScenarioError
from tdcr_nlp.loading import PULL, RELEASE, Environment, PointWrench, Step
from tdcr_nlp.results_io import check_output_dir, save_figure, to_record, write_csv, write_json, write_text
from tdcr_nlp.scenario import Scenario, read_kinded_file, referenced_scenario
from tdcr_nlp.solve.compiled import command_solver_options
from tdcr_nlp.yaml_reader import read_at_most
from tdcr_nlp.inverse_schema import (COMMAND_KIND, KIND_COMMAND, SCHEMAS, CalibrateFile, InverseFile, InverseStepFile,
                                     PlaceLocksFile, PlanFile, SameShapeFile)

@dataclass(frozen=True)
class InverseConfig:
    """A validated inverse file: its settings, the scenario it takes the robot from, and where it lives."""

    name: str
    kind: str
    config: InverseFile
    scenario: Scenario
    source: str

    @property
    def folder(self) -> Path:
        """The inverse file's folder (relative paths start there)."""
        return Path(self.source).parent

    @property
    def environment(self) -> Environment:
        """Gravity: the file's override or the scenario's."""
        g = self.config.gravity_m_s2
        return self.scenario.environment if g is None else Environment(tuple(g))

    @property
    def options(self) -> InverseOptions:
        """Library options from the file."""
        return InverseOptions(max_tension=self.config.max_tension_N, verbose=self.config.verbose)


def _steps(files: list[InverseStepFile], tau: float) -> list[Step]:
    steps = []
    for s in files:
        tensions = s.tensions_N if s.tensions_N is not None else [tau * t for t in s.tensions_tau or ()]
        steps.append(
            Step(
                locked=tuple(s.locked),
                tensions=tuple(float(t) for t in tensions),
                loads=tuple(PointWrench(w.disk, tuple(w.force_N), tuple(w.moment_Nm)) for w in s.loads),
                friction_direction=None if s.friction_direction is None
                else tuple(PULL if d == "pull" else RELEASE for d in s.friction_direction),
                label=s.label or "",
            )
        )
    return steps


def _step_problems(files: list[InverseStepFile] | None, where: str, robot, lock_disks_only: bool = True) -> list[str]:
    problems = []
    for i, s in enumerate(files or []):
        given = [k for k in ("tensions_N", "tensions_tau") if getattr(s, k) is not None]
        if len(given) != 1:
            problems.append(f"{where}[{i}]: expected exactly one of tensions_N, tensions_tau; found "
                            f"{given or 'neither'}")
        values = s.tensions_N if s.tensions_N is not None else s.tensions_tau
        if values is not None and len(values) != len(robot.tendons):
            problems.append(f"{where}[{i}]: expected {len(robot.tendons)} tensions (one per tendon); found "
                            f"{len(values)}")
        for d in s.locked:
            if not 0 <= d <= robot.n_disks:
                problems.append(f"{where}[{i}].locked: expected disks in 0..{robot.n_disks}; found {d}")
            elif lock_disks_only and d not in robot.lock_disks:
                problems.append(f"{where}[{i}].locked: expected one of the scenario's robot.lock_disks "
                                f"{list(robot.lock_disks)}; found {d}")
        repeated = sorted({d for d in s.locked if s.locked.count(d) > 1})
        if repeated:
            problems.append(f"{where}[{i}].locked: expected distinct disk indices; found {repeated} repeated")
        for k, load in enumerate(s.loads):
            if not 1 <= load.disk <= robot.n_disks:
                problems.append(f"{where}[{i}].loads[{k}].disk: expected a disk in 1..{robot.n_disks}; found "
                                f"{load.disk}")
    return problems


def _task_problems(config: PlaceLocksFile, robot) -> list[str]:
    """Every problem of a ``place-locks`` task (key paths under ``task``)."""
    from tdcr_nlp.analysis.inverse.placement import MAX_TASK_LAYOUTS, task_orders

    task, n, problems = config.task, robot.n_disks, []
    assert task is not None  # called for a file with a task
    if not 1 <= config.n_locks <= 3:
        problems.append(f"n_locks: expected 1, 2 or 3 locks to place for a task; found {config.n_locks}")
    if (task.target is None) == (task.target_sequence is None):
        problems.append("task.target: expected exactly one of task.target, task.target_sequence")
    if task.target is not None and task.target.tip_position_m is None and task.target.tip_direction is None:
        problems.append("task.target: expected tip_position_m and/or tip_direction; found neither")
    # the target shape's own sequence may lock any disk (it only describes the shape to reach)
    problems += _step_problems(task.target_sequence, "task.target_sequence", robot, lock_disks_only=False)
    for where, disks in (("task.fixed_locks", task.fixed_locks), ("task.candidate_disks", task.candidate_disks)):
        for i, d in enumerate(disks):
            if not 0 <= d <= n:
                problems.append(f"{where}[{i}]: expected a disk in 0..{n}; found {d}")
            elif d in disks[:i]:
                problems.append(f"{where}[{i}]: expected distinct disks; found {d} again")
    for i, d in enumerate(task.candidate_disks):
        if d in task.fixed_locks:
            problems.append(f"task.candidate_disks[{i}]: expected a disk that is not a fixed lock; found {d}")
    free = len(set(task.candidate_disks) - set(task.fixed_locks))
    if 1 <= config.n_locks <= 3 and free < config.n_locks:
        problems.append(f"task.candidate_disks: expected at least {config.n_locks} free candidate disks for n_locks; "
                        f"found {free}")
    elif 1 <= config.n_locks <= 3:
        count = len(task_orders(task.candidate_disks, config.n_locks, task.fixed_locks, task.lock_order))
        if count > MAX_TASK_LAYOUTS:
            problems.append(f"task.candidate_disks: expected at most {MAX_TASK_LAYOUTS} layouts to plan; found {count}")
    if task.measure == "compliance_along" and (task.direction is None or not any(task.direction)):
        problems.append("task.direction: expected a non-zero direction for measure compliance_along; found none")
    return problems


def load_inverse(path: str | os.PathLike, expected_kind: str | None = None) -> InverseConfig:
    """Read and validate an inverse file and its scenario.

    Raises
    ------
    ScenarioError
        Every problem of the file (and of its scenario), one line each.
    """
    path = Path(path)
    kind, config, problems = read_kinded_file(path, SCHEMAS, "inverse-problem")
    if expected_kind is not None and kind != expected_kind:
        raise ScenarioError(str(path), [f"kind: expected {expected_kind!r} for this command; found {kind!r}, which "
                                        f"`tdcr-nlp {KIND_COMMAND[kind]} FILE --out DIR` reads"])
    scenario = None
    if config is not None:
        scenario, scenario_problems = referenced_scenario(path.parent, config.scenario, "scenario")
        problems += scenario_problems
    if config is not None and scenario is not None:
        robot = scenario.robot
        if scenario.model.friction_model != "direction_rule":
            problems.append(f"scenario: expected a scenario with model.friction_model 'direction_rule' (the inverse "
                            f"problems are not built for stick-slip friction); found "
                            f"{scenario.model.friction_model!r} in {config.scenario}")
        if robot.rod_friction_coefficient > 0.0:
            problems.append(f"scenario: expected a scenario with robot.rod_friction_coefficient 0 (the inverse "
                            f"problems are not built for rod friction); found {robot.rod_friction_coefficient} "
                            f"in {config.scenario}")
        if isinstance(config, SameShapeFile):
            problems += _step_problems(config.sequence, "sequence", robot)
            problems += _step_problems(config.target_sequence, "target_sequence", robot)
            if (config.target_sequence is None) == (config.target_csv is None):
                problems.append("target_sequence: expected exactly one of target_sequence, target_csv")
            if config.cmi_objective is not None and config.shape_tolerance_m is None:
                problems.append("shape_tolerance_m: expected a tolerance > 0 m with cmi_objective; found none")
            if config.target_csv is not None:
                problems += csv_problems((path.parent / config.target_csv).resolve(), "target_csv", robot.n_disks)
            if config.disk_weights is not None and len(config.disk_weights) != robot.n_disks + 1:
                problems.append(f"disk_weights: expected {robot.n_disks + 1} weights (disks 0..n); found "
                                f"{len(config.disk_weights)}")
        elif isinstance(config, PlanFile):
            if config.target.tip_position_m is None and config.target.tip_direction is None:
                problems.append("target: expected tip_position_m and/or tip_direction; found neither")
            for d in config.lock_disks or []:
                if not 0 <= d <= robot.n_disks:
                    problems.append(f"lock_disks: expected disks in 0..{robot.n_disks}; found {d}")
                elif d not in robot.lock_disks:
                    problems.append(f"lock_disks: expected disks with a lock (the scenario's robot.lock_disks "
                                    f"{list(robot.lock_disks)}); found {d}")
            for i, order in enumerate(config.orders or []):
                for d in order:
                    if d not in (config.lock_disks if config.lock_disks is not None else robot.lock_disks):
                        problems.append(f"orders[{i}]: expected disks of lock_disks; found {d}")
            direction = config.target.tip_direction
            if direction is not None and math.sqrt(sum(v * v for v in direction)) < 1e-12:
                problems.append("target.tip_direction: expected a direction (a nonzero vector); found "
                                f"{list(direction)}")
        elif isinstance(config, PlaceLocksFile) and config.task is not None:
            problems += _task_problems(config, robot)
        elif isinstance(config, PlaceLocksFile):
            if not config.n_locks <= robot.n_disks - 1:
                problems.append(f"n_locks: expected 1..{robot.n_disks - 1}; found {config.n_locks}")
            if len(robot.tendons) != 3:
                problems.append("scenario: expected a robot with 3 tendons (the seed's study tensions); found "
                                f"{len(robot.tendons)}")
        elif isinstance(config, CalibrateFile):
            for key, entry in config.configurations.items():
                problems += _step_problems(entry.sequence, f"configurations.{key}.sequence", robot,
                                           lock_disks_only=False)
            if (config.measurements_csv is None) == (config.synthetic is None):
                problems.append("measurements_csv: expected exactly one of measurements_csv, synthetic")
            for key in config.holdout:
                if key not in config.configurations:
                    problems.append(f"holdout: expected configuration ids; found {key!r}")
            if config.measurements_csv is not None:
                problems += csv_problems((path.parent / config.measurements_csv).resolve(), "measurements_csv",
                                         robot.n_disks, set(config.configurations))
            for i, d in enumerate(config.report_disks or []):
                if not 1 <= d <= robot.n_disks:
                    problems.append(f"report_disks[{i}]: expected a disk in 1..{robot.n_disks}; found {d}")
            if config.holdout and set(config.holdout) >= set(config.configurations):
                problems.append("holdout: expected at least one configuration left to fit; found all held out")
    if problems:
        raise ScenarioError(str(path), problems)
    assert config is not None and scenario is not None  # both are there when nothing is wrong
    return InverseConfig(name=config.name or path.stem, kind=kind, config=config, scenario=scenario, source=str(path))


MAX_CSV_ROWS = 100_000
MAX_CSV_BYTES = 64 * 2**20  # far above MAX_CSV_ROWS rows of disk positions; a device such as /dev/zero stops here


def _csv_text(path: Path) -> str:
    """The CSV file's text; raises ``OSError``, ``UnicodeDecodeError`` or ``csv.Error`` (too long)."""
    data = read_at_most(path, MAX_CSV_BYTES)
    if data is None:
        raise csv.Error(f"more than {MAX_CSV_BYTES // 2**20} MB")
    return data.decode("utf-8")


def _read_csv(path: Path) -> list[dict]:
    return list(csv.DictReader(io.StringIO(_csv_text(path), newline="")))


def csv_problems(path: Path, key: str, n_disks: int, config_ids: set[str] | None = None) -> list[str]:
    """Every problem of a disk-position CSV (``key``: the file's key in the inverse file), one line each, as
    ``key (file), row R, column C: expected ...; found ...`` (row 1 is the header).

    Columns ``disk, x_m, y_m, z_m`` (and ``config_id`` when ``config_ids`` is given): disks are integers
    0..n_disks, each at most once per configuration; coordinates finite numbers within 1000 m. A same-shape
    target (no ``config_ids``) needs every disk 0..n once.
    """
    where = f"{key} ({path})"
    try:
        reader = csv.DictReader(io.StringIO(_csv_text(path), newline=""))
        header = reader.fieldnames or []
        rows = []
        for row in reader:
            rows.append(row)
            if len(rows) > MAX_CSV_ROWS:
                return [f"{where}: expected at most {MAX_CSV_ROWS} rows; found more"]
    except FileNotFoundError:
        return [f"{key}: expected an existing CSV file; found no file {path}"]
    except (OSError, UnicodeDecodeError, csv.Error) as error:
        return [f"{key}: expected a readable UTF-8 CSV file {path}; found {error}"]
    columns = (("config_id",) if config_ids is not None else ()) + ("disk", "x_m", "y_m", "z_m")
    missing = [c for c in columns if c not in header]
    if missing:
        return [f"{where}, row 1: expected the columns {', '.join(columns)}; found {', '.join(header) or 'no header'}"
                f" (missing {', '.join(missing)})"]
    problems: list[str] = []
    seen: dict[str, set[int]] = {}
    for number, row in enumerate(rows, start=2):
        config = (row.get("config_id") or "") if config_ids is not None else ""
        if config_ids is not None and config not in config_ids:
            problems.append(f"{where}, row {number}, column config_id: expected one of the configurations "
                            f"{', '.join(sorted(config_ids))}; found {config!r}")
        text = (row.get("disk") or "").strip()
        try:
            disk = int(text)
        except ValueError:
            disk = None
            problems.append(f"{where}, row {number}, column disk: expected an integer in 0..{n_disks}; found {text!r}")
        if disk is not None:
            if not 0 <= disk <= n_disks:
                problems.append(f"{where}, row {number}, column disk: expected an integer in 0..{n_disks}; found "
                                f"{disk}")
            elif disk in seen.setdefault(config, set()):
                problems.append(f"{where}, row {number}, column disk: expected each disk once"
                                f"{' per configuration' if config_ids is not None else ''}; found disk {disk} again")
            else:
                seen[config].add(disk)
        for column in ("x_m", "y_m", "z_m"):
            text = (row.get(column) or "").strip()
            try:
                value = float(text)
                ok = math.isfinite(value) and abs(value) <= 1e3
            except ValueError:
                ok = False
            if not ok:
                problems.append(f"{where}, row {number}, column {column}: expected a finite number within +-1000 m; "
                                f"found {text!r}")
    if config_ids is None:
        absent = sorted(set(range(n_disks + 1)) - seen.get("", set()))
        if absent and not problems:
            shown = ", ".join(map(str, absent[:10])) + (", ..." if len(absent) > 10 else "")
            problems.append(f"{where}: expected a row for every disk 0..{n_disks}; found none for disk(s) {shown}")
    elif not rows:
        problems.append(f"{where}: expected measurement rows; found none")
    return problems


def run_inverse(config: InverseConfig, out: str | os.PathLike, show_progress: bool = True,
                execution: ExecutorOptions | None = None) -> dict[str, Any]:
    """Run an inverse file; write ``result.json`` (and CSV/PNG files) into ``out``; return the summary.

    Independent pieces (lock orders of a plan, placements) run through the executor (``execution``; default
    this process).

    The summary has ``success`` (the CLI's exit code 0/1) and a one-line ``summary``.

    Raises
    ------
    ScenarioError
        For input the library rejects (``ModelError``), e.g. a target file with the wrong shape.
    """
    out = Path(out)
    cfg, scenario = config.config, config.scenario
    robot, model = scenario.robot, scenario.model
    solver = command_solver_options(scenario.solver, scenario.compiled_given)  # unset: compiled where cached
    tau = robot.ninety_degree_tension()
    progress = (lambda i, n, m: print(f"[{i:3d}/{n}] {m}", file=sys.stderr, flush=True)) if show_progress else None
    start = time.perf_counter()
    document: dict[str, Any] = {"name": config.name, "kind": config.kind, "source": config.source,
                                "scenario": scenario.source}
    try:
        if isinstance(cfg, SameShapeFile):
            if cfg.target_sequence is not None:
                target = target_from_sequence(robot, _steps(cfg.target_sequence, tau), config.environment, model,
                                              solver)
            else:
                assert cfg.target_csv is not None  # load_inverse checked: a target_sequence or a target_csv
                rows = _read_csv((config.folder / cfg.target_csv).resolve())
                target = np.zeros((robot.n_disks + 1, 3))
                for row in rows:
                    target[int(row["disk"])] = [float(row["x_m"]), float(row["y_m"]), float(row["z_m"])]
            same = find_same_shape(
                robot, target, _steps(cfg.sequence, tau), environment=config.environment,
                cmi_objective=cfg.cmi_objective, shape_tolerance=cfg.shape_tolerance_m,
                disk_weights=None if cfg.disk_weights is None else np.array(cfg.disk_weights), model=model,
                solver=solver, options=config.options,
            )
            document["result"] = to_record(same)
            if same.verification is not None:  # the found sequence, interactive
                from tdcr_nlp.inverse_report import sequence_page

                write_text(out / "result.html", sequence_page(config.name, same.verification))
            summary = (f"same shape: {'ok' if same.success else 'FAILED'}; worst disk "
                       f"{same.verified_max_disk_error_m * 1e3:.3g} mm "
                       f"(start {same.initial_max_disk_error_m * 1e3:.3g} mm), CMI {same.cmi:.4g} m/N; "
                       f"{same.message}")
            success = same.success
        elif isinstance(cfg, PlanFile):
            t = cfg.target
            plan_target = PlanTarget(
                tip_position=None if t.tip_position_m is None else tuple(t.tip_position_m),
                tip_direction=None if t.tip_direction is None else tuple(t.tip_direction),
                position_tolerance=t.position_tolerance_m,
                direction_tolerance=math.radians(t.direction_tolerance_deg),
            )
            plan = plan_actuation(
                robot, plan_target, lock_disks=None if cfg.lock_disks is None else tuple(cfg.lock_disks),
                max_steps=cfg.max_steps, stiffness=cfg.stiffness,
                effort_weight=cfg.effort_weight, orders=None if cfg.orders is None else [tuple(o) for o in cfg.orders],
                environment=config.environment,
                model=model, solver=solver, options=config.options, progress=progress, execution=execution,
            )
            document["result"] = to_record(plan)
            write_csv(out / "alternatives.csv", [
                {"rank": a.rank, "order": " ".join(map(str, a.order)), "feasible": a.feasible,
                 "tip_error_m": a.tip_error_m,
                 "cmi_m_N": a.cmi, "effort": a.effort, "score": a.score,
                 "tensions_N": "; ".join(" ".join(f"{v:.6g}" for v in row) for row in a.tensions), "message": a.message}
                for a in plan.alternatives])
            best = plan.best
            first = plan.alternatives[0] if plan.alternatives else None
            from tdcr_nlp.inverse_report import ranked_page  # the best (or closest) plan, interactive

            page = ranked_page(config.name, robot=robot, first=first, layouts=first.layouts if first else (),
                               feasible=best is not None, why=plan.message, environment=config.environment,
                               model=model, solver=solver)
            if page is not None:
                write_text(out / "result.html", page)
            summary = (f"plan: {'ok' if plan.success else 'FAILED'}; " + (
                f"best order {list(best.order)}, tip error {best.tip_error_m * 1e3:.3g} mm, CMI {best.cmi:.4g} m/N"
                if best else plan.message))
            success = plan.success
        elif isinstance(cfg, PlaceLocksFile) and cfg.task is not None:
            result, summary = _run_task_placement(config, out, progress, execution, solver)
            document["result"] = to_record(result)
            success = result.success
        elif isinstance(cfg, PlaceLocksFile):
            placement = place_locks(robot, tuple(cfg.shapes), tuple(cfg.configurations), n_locks=cfg.n_locks,
                                 objective=cfg.objective, tau=cfg.tension_N,
                                 max_exhaustive=cfg.max_exhaustive, model=model, solver=solver, progress=progress,
                                 execution=execution)
            document["result"] = to_record(placement)
            write_csv(out / "rows.csv", placement.rows())
            from tdcr_nlp.plotting import plot_lock_placement

            save_figure(out / "cmi_landscape.png", plot_lock_placement(placement))
            from tdcr_nlp.inverse_report import placement_page

            write_text(out / "result.html", placement_page(config.name, robot=robot, result=placement,
                                                           tau=cfg.tension_N, model=model, solver=solver))
            summary = "place locks: " + "; ".join(f"{s}-shape configuration {c}: disks {list(b.disks)} CMI {b.cmi:.4g}"
                                                  for (s, c), b in placement.optima.items())
            success = placement.success
        else:
            steps = {key: _steps(entry.sequence, tau) for key, entry in cfg.configurations.items()}
            groups = {key: entry.group or "all" for key, entry in cfg.configurations.items()}
            measurement_frame = cfg.gravity_frame == "measurement"
            if cfg.synthetic is not None:
                syn = cfg.synthetic
                measurements = synthetic_measurements(
                    robot, steps, syn.youngs_modulus_Pa, np.radians(syn.angles_deg), noise_std=syn.noise_m,
                    environment=config.environment, gravity_in_measurement_frame=measurement_frame, seed=syn.seed,
                    model=model, solver=solver,
                )
                document["synthetic"] = syn.model_dump()
            else:
                assert cfg.measurements_csv is not None  # load_inverse checked: synthetic or a CSV
                measurements = measurements_from_records(_read_csv((config.folder / cfg.measurements_csv).resolve()))
            calibration = calibrate(
                robot, steps, measurements, holdout=tuple(cfg.holdout), environment=config.environment,
                gravity_in_measurement_frame=measurement_frame, fit_youngs_modulus=cfg.fit_youngs_modulus,
                fit_rotation=cfg.fit_rotation, report_disks=cfg.report_disks, groups=groups, model=model,
                method=cfg.method, solver=solver, options=config.options,
            )
            document["result"] = to_record(calibration)
            if cfg.synthetic is not None:
                write_csv(out / "measurements.csv", measurement_records(measurements))
            write_text(out / "error_table.md", calibration.table_markdown() + "\n")
            from tdcr_nlp.inverse_report import calibration_page

            write_text(out / "result.html", calibration_page(config.name, calibration, measurements))
            summary = (f"calibrate: {'ok' if calibration.success else 'FAILED'}; E = "
                       f"{calibration.youngs_modulus / 1e9:.4f} GPa, "
                       f"angles ({', '.join(f'{a:.4f}' for a in np.degrees(calibration.angles))}) deg, held-out RMS "
                       f"{calibration.test_rms_m * 1e3:.3g} mm")
            success = calibration.success
    except ModelError as error:
        raise ScenarioError(config.source, [f"(input): {error}"]) from None
    document["elapsed_s"] = time.perf_counter() - start
    document["success"] = bool(success)
    write_json(out / "result.json", document)
    return {"success": bool(success), "summary": summary, "elapsed_s": document["elapsed_s"]}


def _run_task_placement(config: InverseConfig, out: Path, progress, execution, solver):
    """``place-locks`` with a ``task``: ranked layouts (rows.csv), landscape and best shapes (PNG); ``solver``: the
    command's solver options (:func:`run_inverse`'s)."""
    from tdcr_nlp.analysis.inverse.placement import place_locks_for_task
    from tdcr_nlp.inverse_report import ranked_page
    from tdcr_nlp.plotting import plot_layout_shapes, plot_task_landscape

    cfg, scenario = config.config, config.scenario
    assert isinstance(cfg, PlaceLocksFile) and cfg.task is not None  # called for a place-locks task
    task, robot = cfg.task, scenario.robot
    if task.target is not None:
        t = task.target
        target = PlanTarget(tip_position=None if t.tip_position_m is None else tuple(t.tip_position_m),
                            tip_direction=None if t.tip_direction is None else tuple(t.tip_direction),
                            position_tolerance=t.position_tolerance_m,
                            direction_tolerance=math.radians(t.direction_tolerance_deg))
    else:
        assert task.target_sequence is not None  # load_inverse checked: exactly one of target, target_sequence
        shape = target_from_sequence(robot, _steps(task.target_sequence, robot.ninety_degree_tension()),
                                     config.environment, scenario.model, solver)
        target = PlanTarget(disk_positions=shape, position_tolerance=task.shape_tolerance_m)
    result = place_locks_for_task(
        robot, target, tuple(task.candidate_disks), n_locks=cfg.n_locks, fixed_locks=tuple(task.fixed_locks),
        lock_order=task.lock_order,
        measure=task.measure, direction=None if task.direction is None else tuple(task.direction),
        objective=cfg.objective, tensions=task.tensions,
        effort_weight=task.effort_weight, environment=config.environment, model=scenario.model, solver=solver,
        options=config.options, progress=progress, execution=execution,
    )
    write_csv(out / "layouts.csv", result.rows())
    save_figure(out / "landscape.png", plot_task_landscape(result))
    save_figure(out / "best_layouts.png", plot_layout_shapes(result))
    feasible = sum(c.feasible for c in result.layouts)
    best = result.best
    first = result.layouts[0] if result.layouts else None  # the best (or closest) layout, interactive
    page = ranked_page(config.name, robot=robot, first=first, layouts=engagement_layouts(first.order) if first else (),
                       feasible=best is not None, why=first.reason if first else "", environment=config.environment,
                       model=scenario.model, solver=solver)
    if page is not None:
        write_text(out / "result.html", page)
    summary = (f"place locks for the task: {feasible} of {len(result.layouts)} layouts feasible; " +
               (f"best {list(best.order)}, {task.measure} {best.measure:.4g} m/N" if best else
                "none feasible: " + (result.layouts[0].reason if result.layouts else "no layout")))
    return result, summary


def inverse_command(args) -> int:
    """``tdcr-nlp same-shape|plan|place-locks|calibrate CONFIG --out DIR``: exit 0 ok, 1 not solved, 2 bad input."""
    try:
        config = load_inverse(args.config, COMMAND_KIND[args.command])
        out = check_output_dir(args.out, ("result.json", "result.html"))
        summary = run_inverse(config, out, show_progress=not args.quiet, execution=getattr(args, "execution", None))
    except (ScenarioError, OutputError) as error:
        print(str(error), file=sys.stderr)
        return 2
    if not args.quiet:
        print(f"{config.name}: {summary['summary']} ({summary['elapsed_s']:.1f} s)")
        print(f"wrote {Path(args.out) / 'result.json'}")
    return 0 if summary["success"] else 1
