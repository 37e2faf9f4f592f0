"""Speed against accuracy: every model variant and solver on a fixed set of scenes, timed and
compared with the finest Cosserat grid (layer 4).

For each scene (a robot, a sequence, an environment) and each PCC variant (arcs per disk spacing, rod points,
locking formulation, planar reduction) and solver, the sequence is solved once (warm-up: builds and solver
construction), then ``repeats`` more times; the row records the median wall time per step, iterations, success,
and the final step's tip error and largest disk-position error against the reference: the Cosserat rod
(:mod:`tdcr_nlp.model.cosserat`) on its finest grid, solved through the same locked-length rule
(:func:`tdcr_nlp.solve.cosserat.cosserat_sequence`; locked rods as ``rod_axial``). Cosserat grids are rows
too. ``internal_moment`` rows on locked scenes include the formulations' model difference (docs/model.md section 6).
"""

from __future__ import annotations

import statistics
import time
from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from tdcr_nlp.analysis.executor import PieceOutput, Progress
from tdcr_nlp.analysis.sequence import SequenceRunner
from tdcr_nlp.loading import Environment, Step
from tdcr_nlp.model.cosserat import CosseratOptions
from tdcr_nlp.model.options import ModelOptions
from tdcr_nlp.solve.cosserat import CosseratSolution, cosserat_sequence
from tdcr_nlp.robot import Robot
from tdcr_nlp.solve.backends import SolverOptions



@dataclass(frozen=True)
class Scene:
    """A named robot, sequence and environment (frictionless: the Cosserat reference has no friction)."""

    name: str
    robot: Robot
    steps: tuple[Step, ...]
    environment: Environment


@dataclass(frozen=True)
class Variant:
    """A PCC model variant with a label for tables and charts."""

    label: str
    options: ModelOptions


def _errors(disk_positions: np.ndarray, reference: np.ndarray) -> tuple[float, float]:
    gaps = np.linalg.norm(disk_positions - reference, axis=1)
    return float(gaps[-1]), float(np.max(gaps))


def speed_accuracy_study(
    scenes: list[Scene],
    variants: list[Variant],
    solvers: list[tuple[str, SolverOptions]],
    cosserat_grids: list[tuple[str, CosseratOptions]],
    reference: CosseratOptions,
    *,
    repeats: int = 3,
    all_solvers_for: tuple[str, ...] = (),
    progress: Progress | None = None,
) -> list[dict]:
    """One tidy row per (scene, model, solver); see the module docstring.

    ``all_solvers_for`` lists the variant labels run with every solver; the others run with the first solver.
    """
    rows: list[dict[str, Any]] = []
    total = len(scenes) * (1 + len(cosserat_grids)
                           + sum(len(solvers) if v.label in all_solvers_for else 1 for v in variants))
    done = 0

    def tick(message: str) -> None:
        nonlocal done
        done += 1
        if progress:
            progress(done, total, message)

    for scene in scenes:
        start = time.perf_counter()
        ref = cosserat_sequence(scene.robot, scene.steps, scene.environment, reference)
        ref_ok = len(ref) == len(scene.steps) and all(s.success for s in ref)
        ref_positions = ref[-1].disk_positions if ref_ok else None
        tick(f"{scene.name}: Cosserat reference {'ok' if ref_ok else 'FAILED'} ({time.perf_counter() - start:.1f} s)")
        base = {"scene": scene.name, "steps": len(scene.steps), "reference_ok": ref_ok}
        for label, grid in cosserat_grids:
            cosserat_sequence(scene.robot, scene.steps, scene.environment, grid)  # warm-up (builds)
            times: list[float] = []
            solutions: list[CosseratSolution] = []
            for _ in range(repeats):
                t0 = time.perf_counter()
                solutions = cosserat_sequence(scene.robot, scene.steps, scene.environment, grid)
                times.append(time.perf_counter() - t0)
            ok = len(solutions) == len(scene.steps) and all(s.success for s in solutions)
            tip, disk = (_errors(solutions[-1].disk_positions, ref_positions) if ok and ref_positions is not None
                         else (float("nan"),) * 2)
            rows.append({**base, "model": label, "family": "cosserat", "locking": "rod_axial", "solver": "newton",
                         "compiled": False, "success": ok, "iterations": sum(s.iterations for s in solutions),
                         "time_per_step_s": statistics.median(times) / len(scene.steps),
                         "tip_error_m": tip, "max_disk_error_m": disk, "unknowns": solutions[-1].x.size})
            tick(f"{scene.name}: {label} tip error {tip:.2e} m")
        for variant in variants:
            chosen = solvers if variant.label in all_solvers_for else solvers[:1]
            for solver_label, solver_options in chosen:
                runner = SequenceRunner(scene.robot, variant.options, solver_options)
                result = runner.run(scene.steps, scene.environment)  # warm-up
                times = []
                for _ in range(repeats):
                    t0 = time.perf_counter()
                    result = runner.run(scene.steps, scene.environment)
                    times.append(time.perf_counter() - t0)
                ok = result.success and len(result.steps) == len(scene.steps)
                tip, disk = (_errors(result.final.disk_positions, ref_positions) if ok and ref_positions is not None
                             else (float("nan"),) * 2)
                rows.append({**base, "model": variant.label, "family": "pcc", "locking": variant.options.locking,
                             "solver": solver_label, "compiled": runner.ran_compiled(result.final), "success": ok,
                             "iterations": sum(s.iterations for s in result.steps),
                             "time_per_step_s": statistics.median(times) / len(scene.steps),
                             "tip_error_m": tip, "max_disk_error_m": disk, "unknowns": result.final.x.size})
                tick(f"{scene.name}: {variant.label} / {solver_label}: tip error {tip:.2e} m, "
                     f"{rows[-1]['time_per_step_s'] * 1e3:.2f} ms per step")
    return rows


TIMING_COLUMNS = ("time_per_step_s",)  # what depends on the machine (and on what else runs there)


@dataclass(frozen=True)
class SpeedAccuracyTask:
    """One scene of the study with everything it is run with (a piece for the executor)."""

    scene: Scene
    variants: tuple
    solvers: tuple
    cosserat_grids: tuple
    reference: CosseratOptions
    repeats: int
    all_solvers_for: tuple


def speed_accuracy_piece(task: SpeedAccuracyTask) -> PieceOutput:
    """:func:`speed_accuracy_study` of one scene. The rows keep their timings (they are the study's data);
    the timing file gets the scene's wall time."""
    start = time.perf_counter()
    rows = speed_accuracy_study([task.scene], list(task.variants), list(task.solvers), list(task.cosserat_grids),
                                task.reference, repeats=task.repeats, all_solvers_for=task.all_solvers_for)
    ok = sum(r["success"] for r in rows)
    return PieceOutput(tuple(rows), {"scene": task.scene.name, "piece_time_s": time.perf_counter() - start},
                       f"{task.scene.name}: {ok} of {len(rows)} runs converged")


def pareto_front(points: list[tuple[float, float]]) -> list[int]:
    """Indices of the points not dominated in (time, error), both minimised, sorted by time."""
    order = sorted(range(len(points)), key=lambda i: (points[i][0], points[i][1]))
    front, best = [], float("inf")
    for i in order:
        if points[i][1] < best:
            front.append(i)
            best = points[i][1]
    return front


def default_variants(locked: bool, constant_curvature_applies: bool = False) -> list[Variant]:
    """PCC variants: arcs 1/2/4, the virtual-work balance (``VW``, with its default exact rod lengths; on locked
    scenes also with chords, ``VW chords``, w = 10: docs/benchmarks.md "Second-order PCC: the cost per step"),
    rod points 2..20 (locked scenes), both formulations; constant curvature where it applies (unlocked,
    frictionless, no gravity or loads, tendons ending at the tip)."""
    variants = [Variant("CC", ModelOptions(constant_curvature=True))] if constant_curvature_applies else []
    for locking in ("internal_moment", "rod_axial"):
        short = "IM" if locking == "internal_moment" else "RA"
        variants.append(Variant(f"PCC {short}", ModelOptions(locking=locking)))
        for arcs in (2, 4):
            variants.append(Variant(f"PCC x{arcs} arcs {short}",
                                    ModelOptions(locking=locking, arcs_per_subsegment=arcs)))
        variants.append(Variant(f"PCC VW {short}", ModelOptions(locking=locking, balance="virtual_work")))
        if locked:
            variants.append(Variant(f"PCC VW chords {short}",
                                    ModelOptions(locking=locking, balance="virtual_work", rod_length="chords")))
            for w in (2, 5, 20):
                variants.append(Variant(f"PCC w={w} {short}", ModelOptions(locking=locking, rod_points=w)))
    return variants


def with_label(options: ModelOptions, **changes) -> ModelOptions:
    """``options`` with ``changes`` (a helper for configs)."""
    return replace(options, **changes)
