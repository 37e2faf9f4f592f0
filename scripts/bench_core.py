"""Benchmark of the core model: build time, cold and warm solve time per step of seed case 1.

Run: python scripts/bench_core.py [--repeats 50]

* build: the symbolic problems of case 1's layouts (no lock, locks {0, 8}) from scratch, plus the Newton
  rootfinder objects;
* raw Newton solve per step: "cold" from the straight configuration, "warm" from the solution of the same
  step at 95 % of its tensions (a nearby state, as in a sequence or a control loop);
* runner step: what ``SequenceRunner.step`` costs (continuation with predictor, stability check, outputs).

Medians over ``--repeats`` calls after one warm-up call; wall-clock time on this machine.
"""

from __future__ import annotations

import argparse
import os
import platform
import statistics
import time
from functools import partial

import casadi as ca
import numpy as np

from tdcr_nlp.analysis.sequence import SequenceRunner, step_parameters, step_problem
from tdcr_nlp.loading import Environment, Step
from tdcr_nlp.model.problem import ModelOptions, build_statics_problem
from tdcr_nlp.robot import seed_robot
from tdcr_nlp.solve.backends import NewtonSolver


def median_time(fn, repeats: int) -> float:
    fn()
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        times.append(time.perf_counter() - start)
    return statistics.median(times)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=50)
    args = parser.parse_args()
    robot = seed_robot()
    environment = Environment((0.0, 0.0, -9.81))
    steps = [Step((0,), (2.94, 0.49, 0.49)), Step((0, 8), (0.49, 2.45, 0.49))]
    print(f"machine: {platform.machine()}, {os.cpu_count()} cores, {platform.python_implementation()} "
          f"{platform.python_version()}, casadi {ca.__version__}; date {time.strftime('%Y-%m-%d')}")
    for locking in ("internal_moment", "rod_axial"):
        model = ModelOptions(locking=locking)
        build_statics_problem.cache_clear()
        start = time.perf_counter()
        problems = [build_statics_problem(robot, model, layout) for layout in ((), (0,), (0, 8))]
        newton = NewtonSolver()
        for problem in problems:
            newton.solver_for(problem)
        build = time.perf_counter() - start
        runner = SequenceRunner(robot, model)
        result = runner.run(steps, environment)
        assert result.success, "case 1 did not converge"
        print(f"\n[{locking}] build (3 layouts + rootfinders): {build:.2f} s")
        print("step | raw Newton cold [ms] (iters) | raw Newton warm [ms] (iters) | runner step [ms] | substeps")
        previous = result.rest
        for step_result, step in zip(result.steps, steps, strict=True):
            problem = step_problem(step_result)
            p = step_parameters(problem, step_result)
            x0 = np.zeros(problem.n_x)
            cold = median_time(partial(newton.attempt, problem, x0, p), args.repeats)
            _, cold_attempt = newton.attempt(problem, x0, p)
            blocks = problem.parameter_blocks
            near = blocks.with_block(p, "tensions", 0.95 * blocks.get(p, "tensions"))
            x_near, _ = newton.attempt(problem, step_result.x, near)
            warm = median_time(partial(newton.attempt, problem, x_near, p), args.repeats)
            _, warm_attempt = newton.attempt(problem, x_near, p)
            runner_time = median_time(
                partial(runner.step, previous, step, step_result.index, environment, step_result.index == 1),
                max(5, args.repeats // 5),
            )
            print(f"{step_result.index} | {cold * 1e3:.2f} ({cold_attempt.iterations}) | {warm * 1e3:.2f} "
                  f"({warm_attempt.iterations}) | {runner_time * 1e3:.2f} | {step_result.substeps}")
            previous = step_result


if __name__ == "__main__":
    main()
