"""Robustness map: a seeded random sweep of scenes, each solved by the default solver chain with
continuous loading, and each step re-solved directly (warm from the previous step, and cold from straight)
by every back-end, to show where methods fail and whether direct solves land on the continuation's branch.

Scenes: the seed robot with locks at {0, 4, 8, 12, 16}; 1-4 steps, each engaging a random subset of the lock
disks (so locks engage and release); tensions up to twice the 90-degree tension on a random non-empty subset
of tendons; gravity on or off; friction 0-0.3; sometimes a tip load of up to 50 mN in a random direction.

A failed step is followed by an equilibrium census at its final loads (:func:`equilibrium_census`: Newton from
many constant-curvature shapes, each root's stability), which tells a model without a stable equilibrium there
from a method that missed one.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, replace

import numpy as np

from tdcr_nlp.analysis.executor import PieceOutput, Progress
from tdcr_nlp.analysis.sequence import SequenceRunner, carry_over, stability, step_parameters
from tdcr_nlp.loading import Environment, PointWrench, Step
from tdcr_nlp.model.problem import ModelOptions, StaticsProblem
from tdcr_nlp.robot import Robot, seed_robot
from tdcr_nlp.solve.backends import METHODS, SolverChain, SolverOptions, chain_backend

LOCK_DISKS = (0, 4, 8, 12, 16)


@dataclass(frozen=True)
class RandomScene:
    """One random scene of the sweep."""

    index: int
    robot: Robot
    steps: tuple[Step, ...]
    environment: Environment
    tension_ratio: float  # largest tension over the 90-degree tension


def random_scene(rng: np.random.Generator, index: int, base: Robot | None = None) -> RandomScene:
    """Draw one scene (see the module docstring)."""
    base = base or seed_robot(lock_disks=LOCK_DISKS)
    robot = replace(base, friction_coefficient=float(rng.uniform(0.0, 0.3)) if rng.random() < 0.7 else 0.0)
    tau = base.ninety_degree_tension()
    n_tendons = len(base.tendons)
    steps, largest = [], 0.0
    for e in range(int(rng.integers(1, 5))):
        count = int(rng.integers(0, 4))
        locked = tuple(sorted(rng.choice(base.lock_disks, size=count, replace=False).tolist())) if count else ()
        active = rng.random(n_tendons) < 0.6
        if not active.any():
            active[rng.integers(n_tendons)] = True
        tensions = np.where(active, rng.uniform(0.0, 2.0 * tau, n_tendons), 0.0)
        largest = max(largest, float(tensions.max()))
        loads: tuple[PointWrench, ...] = ()
        if rng.random() < 0.3:
            direction = rng.normal(size=3)
            force = tuple(float(v) for v in direction / np.linalg.norm(direction) * rng.uniform(0.0, 0.05))
            loads = (PointWrench(base.n_disks, force=force),)
        steps.append(Step(locked, tuple(float(t) for t in tensions), loads=loads, label=f"random step {e + 1}"))
    gravity = (0.0, 0.0, -9.81) if rng.random() < 0.5 else (0.0, 0.0, 0.0)
    return RandomScene(index, robot, tuple(steps), Environment(gravity), largest / tau)


def total_bend_deg(problem: StaticsProblem, x: np.ndarray) -> float:
    """``sum_j |(kx, ky)_j| L / n`` [deg] over the arcs (the in-plane curvature alone when planar)."""
    q = np.asarray(x[: problem.n_q])
    per_arc = np.abs(q) if problem.options.planar else np.linalg.norm(q.reshape(-1, 3)[:, :2], axis=1)
    return float(np.degrees(np.sum(per_arc) * problem.robot.length / per_arc.size))


def _bend_angle(frames: np.ndarray) -> float:
    z = frames[-1][:3, 2]
    return float(np.degrees(np.arccos(np.clip(z[2], -1.0, 1.0))))


@dataclass(frozen=True)
class Census:
    """Equilibria a multi-start search found at one parameter vector.

    Attributes
    ----------
    starts : int
        Constant-curvature starting shapes tried.
    equilibria : int
        Distinct equilibria found (scaled distance above 1e-6).
    stable : int
        How many of them are stable.
    stable_bends_deg : tuple of float
        Total bending ``sum |k| L/n`` [deg] of each stable one.
    """

    starts: int
    equilibria: int
    stable: int
    stable_bends_deg: tuple[float, ...]


def equilibrium_census(
    problem: StaticsProblem,
    p: np.ndarray,
    bends_deg: tuple[float, ...] = tuple(range(30, 1000, 60)),
    directions_deg: tuple[float, ...] = tuple(range(0, 360, 30)),
    compiled: bool | str = False,
) -> Census:
    """Every equilibrium at ``p`` that Newton (30 iterations at most) reaches from constant-curvature shapes
    (total bend ``bends_deg`` in the directions ``directions_deg``, internal moments zero), and whether each
    is stable: does the model have a stable equilibrium there at all? ``compiled``: Newton's Functions as
    compiled C (``SolverOptions.compiled``; the same values bit for bit)."""
    chain = SolverChain(SolverOptions(fallback=(), max_iterations=30, compiled=compiled))
    length = problem.robot.length
    found: list[np.ndarray] = []
    stable_bends: list[float] = []
    for bend in np.radians(bends_deg):
        for direction in np.radians(directions_deg):
            x0 = np.zeros(problem.n_x)
            if problem.options.planar:  # one in-plane curvature per arc
                x0[: problem.n_q] = np.cos(direction) * bend / length
            else:
                x0[: problem.n_q] = np.tile([np.cos(direction), np.sin(direction), 0.0],
                                            problem.n_q // 3) * bend / length
            solution = chain.solve(problem, x0, p)
            if not solution.success or any(problem.scaled_norm(solution.x - y) < 1e-6 for y in found):
                continue
            found.append(solution.x)
            if stability(problem, solution.x, p).stable:
                stable_bends.append(total_bend_deg(problem, solution.x))
    return Census(len(bends_deg) * len(directions_deg), len(found), len(stable_bends), tuple(stable_bends))


DIRECT_TOLERANCE, DIRECT_MAX_ITERATIONS = 1e-10, 100  # the direct solves' back-end settings


@dataclass(frozen=True)
class SceneTask:
    """One piece of the sweep: a scene, the methods of its direct solves (none beyond ``direct_subset``)."""

    scene: RandomScene
    methods: tuple[str, ...]
    model: ModelOptions
    solver: SolverOptions = SolverOptions()  # of the continuation (compiled or not: the same answers)


def sweep_tasks(
    n_scenes: int = 1000,
    seed: int = 2026,
    methods: tuple[str, ...] = METHODS,
    direct_subset: int = 250,
    model: ModelOptions = ModelOptions(),
    *,
    solver: SolverOptions = SolverOptions(),
) -> list[SceneTask]:
    """The sweep's pieces, one per scene, drawn in order from one seeded generator (so they do not depend on
    where or in which order they are solved); ``solver``: the continuation's settings."""
    rng = np.random.default_rng(seed)
    base = seed_robot(lock_disks=LOCK_DISKS)
    return [SceneTask(random_scene(rng, index, base), tuple(methods) if index < direct_subset else (), model, solver)
            for index in range(n_scenes)]


def solve_scene(task: SceneTask) -> PieceOutput:
    """One scene: the default chain's continuation result per step and, when ``task.methods`` is not empty,
    each method's direct warm and cold solve of every step; a failed step gets an equilibrium census.

    No solver state passes from one scene to the next, so a row does not depend on the scenes solved before
    it in the same process: the direct solves' back-ends come from
    :func:`~tdcr_nlp.solve.backends.chain_backend`, which makes the stateful one (chord, which keeps its
    Jacobian between calls) per scene and shares the stateless ones within the process (their solver objects
    are costly; the runner's chain shares the same ones).
    """
    scene = task.scene
    index = scene.index
    compiled = task.solver.compiled  # the direct solves and the census evaluate as the continuation does
    backends = {name: chain_backend(name, DIRECT_TOLERANCE, DIRECT_MAX_ITERATIONS, compiled) for name in task.methods}
    runner = SequenceRunner(scene.robot, task.model, task.solver)
    start = time.perf_counter()
    result = runner.run(scene.steps, scene.environment)
    elapsed = time.perf_counter() - start
    previous = result.rest
    rows = []
    for step_result, step in zip(result.steps, scene.steps, strict=True):
        problem = runner.problem(step_result.locked)
        p = step_parameters(problem, step_result)
        row = {
            "scene": index, "step": step_result.index, "steps": len(scene.steps),
            "locked": " ".join(map(str, step_result.locked)),
            "tension_ratio": float(max(step.tensions) / scene.robot.ninety_degree_tension()),
            "friction": scene.robot.friction_coefficient, "gravity": bool(scene.environment.gravity[2] != 0.0),
            "tip_load": bool(step.loads), "bend_angle_deg": _bend_angle(step_result.disk_frames),
            "continuation_success": step_result.success, "residual_norm": step_result.residual_norm,
            "stable": step_result.stability.stable, "method": step_result.method,
            "substeps": step_result.substeps, "message": step_result.message if not step_result.success else "",
        }
        if backends and previous.success:
            x_warm = carry_over(runner.problem(previous.locked), previous.x, problem)
            for name, backend in backends.items():
                for start_name, x0 in (("warm", x_warm), ("cold", np.zeros(problem.n_x))):
                    x, attempt = backend.attempt(problem, x0, p)
                    same = attempt.success and step_result.success and problem.scaled_norm(x - step_result.x) < 1e-6
                    row[f"{name}_{start_name}_success"] = attempt.success
                    row[f"{name}_{start_name}_same_branch"] = bool(same)
        if not step_result.success:  # does the model have a stable equilibrium there at all?
            census = equilibrium_census(problem, p, compiled=compiled)
            row.update(census_starts=census.starts, census_equilibria=census.equilibria, census_stable=census.stable)
        rows.append(row)
        previous = step_result
        if not step_result.success:
            break
    ok = all(r["continuation_success"] for r in rows)
    return PieceOutput(tuple(rows), {"scene": index, "sequence_time_s": elapsed,
                                     "piece_time_s": time.perf_counter() - start},
                       f"scene {index}: {'ok' if ok else 'FAILED'}")


def robustness_sweep(
    n_scenes: int = 1000,
    seed: int = 2026,
    *,
    methods: tuple[str, ...] = METHODS,
    direct_subset: int = 250,
    model: ModelOptions = ModelOptions(),
    progress: Progress | None = None,
) -> list[dict]:
    """One row per (scene, step), in this process: :func:`solve_scene` of every :func:`sweep_tasks` piece.
    (The CLI runs the same pieces through :mod:`tdcr_nlp.analysis.executor`.)"""
    rows: list[dict] = []
    for task in sweep_tasks(n_scenes, seed, methods, direct_subset, model):
        rows += solve_scene(task).rows
        index = task.scene.index
        if progress and (index + 1) % 50 == 0:
            converged = sum(r["continuation_success"] for r in rows) / max(len(rows), 1)
            progress(index + 1, n_scenes, f"{converged:.1%} of steps converged so far")
    return rows


def summarise(rows: list[dict]) -> dict:
    """Success shares and the failed scenes with their reasons."""
    scenes = sorted({r["scene"] for r in rows})
    failed_rows = [r for r in rows if not r["continuation_success"]]  # one per failed scene (it stops there)
    without_stable = [r["scene"] for r in failed_rows if r.get("census_stable", 1) == 0]
    shares = {}
    for key in rows[0]:
        if key.endswith("_success") and key != "continuation_success":
            sel = [r for r in rows if key in r]
            shares[key] = sum(r[key] for r in sel) / len(sel)
            branch = key.replace("_success", "_same_branch")
            shares[branch] = sum(r[branch] for r in sel) / len(sel)
    finite_residuals = [r["residual_norm"] for r in rows if r["continuation_success"]]
    return {
        "scenes": len(scenes),
        "steps": len(rows),
        "scenes_converged_share": 1.0 - len(failed_rows) / len(scenes),
        "largest_residual_of_converged_steps": max(finite_residuals) if finite_residuals else None,
        "unstable_steps": sum(not r["stable"] for r in rows if r["continuation_success"]),
        "failed_scenes": [
            {"scene": r["scene"], "step": r["step"], "reason": r["message"],
             "census": {k: r[f"census_{k}"] for k in ("starts", "equilibria", "stable") if f"census_{k}" in r}}
            for r in failed_rows
        ],
        "failed_scenes_without_any_stable_equilibrium": without_stable,
        "converged_share_of_scenes_with_a_stable_equilibrium": (
            (len(scenes) - len(failed_rows)) / (len(scenes) - len(without_stable)) if len(scenes) > len(without_stable)
            else None
        ),
        "direct_solve_shares": shares,
    }
