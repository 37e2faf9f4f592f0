"""``result.html`` of the inverse commands (layer 5): the answer's forward sequences, drawn by :mod:`tdcr_nlp.report`.

``same-shape``: the verified sequence; ``plan`` and ``place-locks`` with a ``task``: the best plan's or
layout's sequence (without a feasible one, the closest candidate's, marked); ``place-locks`` with the seed
recipe: the optimal placement of every shape and configuration, one after the other on the slider;
``calibrate``: every configuration as predicted with the fitted values, the measured disks drawn beside the
last step. Where the command ranks by compliance (all but ``calibrate``), the last step's tip compliance
ellipsoid and CMI are shown. The forward runs are the ones the answers were verified with (re-run here where
the answer does not keep them); nothing else is solved."""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from tdcr_nlp.analysis.inverse.calibration import CalibrationResult
from tdcr_nlp.analysis.inverse.placement import PlacementResult, placement_run, placement_task
from tdcr_nlp.analysis.sequence import SequenceResult, run_sequence
from tdcr_nlp.loading import Step
from tdcr_nlp.report import ReportRun, runs_page
from tdcr_nlp.results_io import compliance_record


def _compliance(result: SequenceResult) -> dict | None:
    """The last step's ``compliance_record``, or None where it did not converge or the Jacobian is singular."""
    if not (result.steps and result.final.success):
        return None
    try:
        record = compliance_record(result.final)
    except np.linalg.LinAlgError:
        return None
    return record if np.isfinite(record["cmi"]) else None


def _run(label: str, result: SequenceResult, notes: tuple = ()) -> ReportRun:
    return ReportRun(label, [result.rest, *result.steps], _compliance(result), notes=notes)


def sequence_page(name: str, result: SequenceResult) -> str:
    """The page of one found sequence (``same-shape``'s verification), with its last step's compliance."""
    return runs_page(name, [_run("", result)])


def layouts_page(name: str, *, robot, layouts, tensions, environment, model, solver, notes: tuple = ()) -> str:
    """The page of a found lock sequence (``plan``, ``place-locks`` with a task): its forward run, the
    verification the answer passed, with the robot's lock mechanisms extended to the layouts' disks; ``notes``
    are extra (quantity, value) rows of every step's table."""
    locks = tuple(sorted(set(robot.lock_disks) | {d for layout in layouts for d in layout}))
    steps = [Step(tuple(layout), tuple(max(float(t), 0.0) for t in row))
             for layout, row in zip(layouts, tensions, strict=True)]
    result = run_sequence(replace(robot, lock_disks=locks), steps, environment, model, solver)
    return runs_page(name, [_run("", result, notes)])


def ranked_page(name: str, *, robot, first, layouts, feasible: bool, why: str, environment, model,
                solver) -> str | None:
    """The page of ``plan`` or ``place-locks`` with a task: the first-ranked candidate ``first`` (its
    ``tensions``, engaged through ``layouts``), which is the answer when ``feasible``; otherwise the closest
    candidate, marked as no answer with ``why`` in every step's table. None (no page) when there is no
    candidate or its tensions are not finite (nothing to run)."""
    if first is None or not np.all(np.isfinite(first.tensions)):
        return None
    notes = () if feasible else (("answer", f"NONE FEASIBLE: the closest candidate is shown ({why})"),)
    return layouts_page(name, robot=robot, layouts=layouts, tensions=first.tensions, environment=environment,
                        model=model, solver=solver, notes=notes)


def placement_page(name: str, *, robot, result: PlacementResult, tau: float | None, model, solver) -> str:
    """The page of ``place-locks`` with the seed recipe: each (shape, configuration) optimum's sequence."""
    runs = []
    for (shape, configuration), best in result.optima.items():
        _steps, run = placement_run(placement_task(robot, shape, configuration, best.disks, tau, model=model,
                                                   solver=solver))
        label = f"{shape}-shape configuration {configuration}, locks {list(best.disks)}"
        objective = "lowest" if result.objective == "min" else "highest"
        runs.append(_run(label, run, (("placement", f"{objective} CMI {best.cmi:.6g} m/N ({result.method} search)"),)))
    return runs_page(name, runs)


def calibration_page(name: str, result: CalibrationResult, measurements) -> str:
    """The page of ``calibrate``: every configuration predicted with the fitted values and its measured disks
    (``measurements``: config_id -> rows (disk, x, y, z) [m] in the measurement frame, drawn in the base frame
    through the fitted rotation), held-out ones marked."""
    fitted = (f"E = {result.youngs_modulus / 1e9:.4f} GPa, angles "
              f"({', '.join(f'{a:.4f}' for a in np.degrees(result.angles))}) deg")
    runs = []
    for key, prediction in result.predictions.items():
        rows = np.asarray(measurements[key], dtype=float)
        disks = rows[:, 0].astype(int)
        measured = rows[:, 1:] @ np.asarray(result.rotation)  # R^T m, row-wise: base frame
        record = result.per_configuration.get(key)
        role = "held out" if key in result.test_ids else "fitted"
        notes = [("fitted values", fitted)]
        if record is not None:
            notes.append(("measured disks", f"{len(disks)} ({role}), RMS error {record['rms_m'] * 1e3:.3g} mm, "
                                            f"largest {record['max_m'] * 1e3:.3g} mm"))
            model_points = prediction.final.disk_positions[disks]
            text = [f"disk {d} measured ({role}): {np.linalg.norm(p - m) * 1e3:.3g} mm from the model"
                    for d, p, m in zip(disks, model_points, measured, strict=True)]
        else:
            notes.append(("measured disks", f"{len(disks)} ({role}); the prediction did not converge"))
            text = [f"disk {d} measured ({role})" for d in disks]
        runs.append(ReportRun(f"{key} ({role})", [prediction.rest, *prediction.steps], None, measured, tuple(text),
                              tuple(notes)))
    return runs_page(name, runs)
