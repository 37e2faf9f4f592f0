"""Speed benchmarks: per-step solves cold and warm, scaling with n, compiled vs VM, compliance,
the Fig. 7 study, batched solves, the tdcr-modeling robot, build times (first and cached).

Run: python scripts/bench_speed.py [--sizes 16 32 64 128] [--compiled-sizes 16] [--repeats 30]
Prints markdown tables (wall-clock medians after one warm-up call) for docs/benchmarks.md.

Definitions
* cold: Newton (CasADi ``newton``) from the straight configuration to the step's loads, no continuation;
* warm Newton: from the solution at 99 % of the tensions;
* warm chord: ChordNewtonSolver from the same start, keeping its Jacobian from the previous call (as in a
  sequence or a control loop);
* scene: the seed robot (docs/model.md section 1) bent by one tendon at the 90-degree tension, gravity -z, and the
  locked case-1 step 2 for n = 16. For n > 16 the disk mass is 0.2 g x 16 / n (the same total weight): 128 disks
  of 0.2 g weigh 0.25 N, more than this backbone's self-weight buckling load (about 7.84 E I / L^3 = 0.15 N).
"""

from __future__ import annotations

import argparse
import math
import os
import platform
import statistics
import tempfile
import time

import casadi as ca
import numpy as np

from tdcr_nlp.analysis.compliance import compliance
from tdcr_nlp.analysis.sequence import SequenceRunner, step_parameters, step_problem
from tdcr_nlp.analysis.studies import lock_position_study
from tdcr_nlp.loading import Environment, Step
from tdcr_nlp.model.jacobian import total_instructions  # the MX Jacobian and its SX factors
from tdcr_nlp.model.problem import ModelOptions, build_core, build_statics_problem, geometry_key
from tdcr_nlp.solve.disk_cache import set_build_cache
from tdcr_nlp.robot import Robot, Tendon, seed_robot
from tdcr_nlp.analysis.continuation import continue_along
from tdcr_nlp.solve.backends import ChordNewtonSolver, NewtonSolver, SolverChain, SolverOptions
from tdcr_nlp.solve.batch import BatchSolver
from tdcr_nlp.solve.compiled import compiled_functions, compiler_status

GRAVITY = np.array([0.0, 0.0, -9.81])


def median_time(fn, repeats: int) -> float:
    fn()
    samples = []
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        samples.append(time.perf_counter() - start)
    return statistics.median(samples)


def tdcr_modeling_robot() -> Robot:
    """The robot of tdcr-modeling's public main.cpp: 0.2 + 0.2 m, 10 + 10 disks, 10 mm pitch radius,
    backbone radius 0.7 mm, E = 54 GPa; tendons at 90, -30, 210 deg per segment; no rods, no masses."""
    angles = [math.radians(a) for a in (90.0, -30.0, 210.0)]
    tendons = tuple(Tendon(a, 10e-3, 10) for a in angles) + tuple(Tendon(a, 10e-3, 20) for a in angles)
    return Robot(length=0.4, n_disks=20, backbone_diameter=1.4e-3, youngs_modulus=54e9, poisson_ratio=0.3,
                 tendons=tendons)


def solve_times(problem, p, repeats: int, compiled: bool) -> dict:
    newton, chord = NewtonSolver(compiled=compiled), ChordNewtonSolver(compiled=compiled)
    x0 = np.zeros(problem.n_x)
    x_sol, attempt = newton.attempt(problem, x0, p)
    cold_ok = attempt.success
    if not cold_ok:  # the direct cold solve fails: reach the solution by continuous loading instead
        unloaded = problem.parameter_blocks.with_block(p, "tensions", np.zeros(len(problem.robot.tendons)))
        report = continue_along(problem, SolverChain(), x0, unloaded, p)
        assert report.success, report.message
        x_sol = report.x
    near = problem.parameter_blocks.with_block(p, "tensions", 0.99 * problem.parameter_blocks.get(p, "tensions"))
    x_near, _ = newton.attempt(problem, x_sol, near)
    cold = median_time(lambda: newton.attempt(problem, x0, p), repeats) if cold_ok else float("nan")
    warm = median_time(lambda: newton.attempt(problem, x_near, p), repeats)
    warm_chord = median_time(lambda: chord.attempt(problem, x_near, p), repeats)
    _, chord_attempt = chord.attempt(problem, x_near, p)
    _, warm_attempt = newton.attempt(problem, x_near, p)
    return {"cold": cold, "cold_iter": attempt.iterations if cold_ok else "FAILED", "warm": warm,
            "warm_iter": warm_attempt.iterations,
            "chord": warm_chord, "chord_iter": chord_attempt.iterations, "chord_ok": chord_attempt.success,
            "x": x_sol}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sizes", type=int, nargs="+", default=[16, 32, 64, 128])
    parser.add_argument("--compiled-sizes", type=int, nargs="*", default=[16])
    parser.add_argument("--repeats", type=int, default=30)
    args = parser.parse_args()
    print(f"machine: {platform.machine()}, {os.cpu_count()} cores, Python {platform.python_version()}, "
          f"casadi {ca.__version__}, {compiler_status()}; {time.strftime('%Y-%m-%d %H:%M')}\n")

    # ---- scaling with n (unlocked 90-degree bend with gravity)
    print("| n | unknowns | build [s] | Jacobian instructions | eval | cold Newton [ms] (iter) | warm Newton [ms] "
          "(iter) | warm chord [ms] (iter) |")
    print("|---|---|---|---|---|---|---|---|")
    scaling = []
    for n in args.sizes:
        robot = seed_robot(n_disks=n, lock_disks=(), disk_mass=0.2e-3 * 16 / n)  # same total disk mass
        start = time.perf_counter()
        problem = build_statics_problem(robot, ModelOptions(), ())
        build = time.perf_counter() - start
        p = problem.parameters([robot.ninety_degree_tension(), 0.0, 0.0], gravity=GRAVITY)
        repeats = max(3, args.repeats // (n // 16) ** 2)
        for compiled in ([False, True] if n in args.compiled_sizes else [False]):
            if compiled:
                start = time.perf_counter()
                info = compiled_functions(problem)
                build_c = time.perf_counter() - start
            t = solve_times(problem, p, repeats, compiled)
            label = (f"compiled ({'cached' if compiled and info.from_cache else 'compile'} {build_c:.1f} s)"
                     if compiled else "VM")
            print(f"| {n} | {problem.n_x} | {build:.2f} | {total_instructions(problem.residual_jacobian)} | {label} | "
                  f"{t['cold'] * 1e3:.3f} ({t['cold_iter']}) | {t['warm'] * 1e3:.3f} ({t['warm_iter']}) | "
                  f"{t['chord'] * 1e3:.3f} ({t['chord_iter']}{'' if t['chord_ok'] else ', FAILED'}) |", flush=True)
            if not compiled:
                scaling.append((n, t["cold"], t["chord"], t["warm"]))
    if len(scaling) >= 2:
        ns = np.log([s[0] for s in scaling])
        warm_exp = np.polyfit(ns, np.log([s[3] for s in scaling]), 1)[0]
        chord_exp = np.polyfit(ns, np.log([s[2] for s in scaling]), 1)[0]
        print(f"\nfitted exponent t ~ n^k (VM, n = {[s[0] for s in scaling]}): warm Newton k = {warm_exp:.2f}, "
              f"warm chord k = {chord_exp:.2f}")

    # ---- build time: first and cached (disk), seed robot, case-1 cores
    with tempfile.TemporaryDirectory() as cache:
        set_build_cache(cache)
        key = geometry_key(seed_robot())
        start = time.perf_counter()
        build_core(key, ModelOptions(), 0), build_core(key, ModelOptions(), 1)
        first = time.perf_counter() - start
        build_core.cache_clear()
        start = time.perf_counter()
        build_core(key, ModelOptions(), 0), build_core(key, ModelOptions(), 1)
        cached = time.perf_counter() - start
        set_build_cache(None)
    print(f"\nbuild of the seed robot's model (no lock + one portion): first {first:.2f} s, cached on disk "
          f"{cached:.2f} s")

    # ---- locked step and compliance (n = 16)
    robot = seed_robot()
    runner = SequenceRunner(robot)
    result = runner.run([Step((0,), (2.94, 0.49, 0.49)), Step((0, 8), (0.49, 2.45, 0.49))], Environment(tuple(GRAVITY)))
    step = result.final
    print("\n| case-1 step 2 (locked {0, 8}, n = 16) | cold Newton [ms] | warm Newton [ms] | warm chord [ms] | "
          "compliance [ms] |")
    print("|---|---|---|---|---|")
    for compiled in [False, True] if 16 in args.compiled_sizes else [False]:
        problem_ = step_problem(step)
        t = solve_times(problem_, step_parameters(problem_, step), args.repeats, compiled)
        comp = median_time(lambda: compliance(step), args.repeats)
        print(f"| {'compiled' if compiled else 'VM'} | {t['cold'] * 1e3:.3f} | {t['warm'] * 1e3:.3f} | "
              f"{t['chord'] * 1e3:.3f} | {comp * 1e3:.3f} |")

    # ---- Fig. 7 study after build
    for method in ("newton", "chord"):
        for locking in ("internal_moment", "rod_axial"):
            kwargs = dict(lockings=(locking,), shapes=("C", "S"), configurations=(1, 2),
                          solver=SolverOptions(method=method))
            lock_position_study(robot, **kwargs)  # builds
            start = time.perf_counter()
            rows = lock_position_study(robot, **kwargs)
            elapsed = time.perf_counter() - start
            ok = all(r["success"] for r in rows)
            print(f"\nFig. 7 study after build ({len(rows) - 1} two-step sequences + unlocked, {locking}, {method}): "
                  f"{elapsed * 1e3:.0f} ms, all converged: {ok}")

    # ---- batched solves
    problem = build_statics_problem(robot, ModelOptions(), ())
    rng = np.random.default_rng(1)
    scenes = np.array([problem.parameters(rng.uniform(0.0, 1.5, 3), gravity=GRAVITY) for _ in range(64)])
    newton = NewtonSolver()
    start = time.perf_counter()
    for p in scenes:
        newton.attempt(problem, np.zeros(problem.n_x), p)
    loop = time.perf_counter() - start
    print("\n| 64 cold scenes, n = 16 | total [ms] | per scene [ms] |\n|---|---|---|")
    print(f"| Python loop of Newton solves | {loop * 1e3:.1f} | {loop / 64 * 1e3:.2f} |")
    for threads in (1, 2):
        batch = BatchSolver(threads=threads)
        batch.solve(problem, np.zeros(problem.n_x), scenes)
        res = batch.solve(problem, np.zeros(problem.n_x), scenes)
        print(f"| map, {threads} thread(s) | {res.solve_time_s * 1e3:.1f} | {res.solve_time_s / 64 * 1e3:.2f} |"
              + ("" if res.success.all() else " (some failed)"))

    # ---- tdcr-modeling robot
    robot = tdcr_modeling_robot()
    problem = build_statics_problem(robot, ModelOptions(), ())
    p = problem.parameters([4.0, 0.0, 0.0, 0.0, 2.0, 0.0])
    print("\n| tdcr-modeling robot (20 disks, 60 unknowns, q = (4, 0, 0, 0, 2, 0) N) | cold [ms] | warm Newton [ms] | "
          "warm chord [ms] | speed-up vs 5.7 ms warm |")
    print("|---|---|---|---|---|")
    for compiled in [False, True] if 16 in args.compiled_sizes else [False]:
        t = solve_times(problem, p, args.repeats, compiled)
        best = min(t["warm"], t["chord"])
        print(f"| {'compiled' if compiled else 'VM'} | {t['cold'] * 1e3:.3f} | {t['warm'] * 1e3:.3f} | "
              f"{t['chord'] * 1e3:.3f} | {5.7e-3 / best:.0f}x |")
    frames = problem.frames(t["x"])
    print("tip position [m]:", np.array2string(frames[-1][:3, 3], precision=6),
          " segment-1 end (disk 10) [m]:", np.array2string(frames[10][:3, 3], precision=6))


if __name__ == "__main__":
    main()
