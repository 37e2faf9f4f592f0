"""CPU time of a locked ``rod_axial`` sequence on the seed robot without and with rod friction (docs/model.md
section 3.5; figures in docs/benchmarks.md "Rod friction").

Seed robot (16 disks, gravity), steps: ({16}, (0.49, 3.43, 0.49) N), ({8, 16}, (0.49, 0.49, 2.94) N),
({0, 8, 16}, same), ({0, 8, 16}, (2.0, 0.49, 0.49) N plus a 0.3 N tip force along y). One process per run (so
every run builds its cores: no disk cache); prints the process CPU time (user + sys, builds included), the
symbolic build time the runner counts, the tip and the active-set passes of each step.

    python scripts/bench_rod_friction.py [--mu-rod 0 0.3] [--repeats 2]
    python scripts/bench_rod_friction.py --jacobian [--mu-rod 0 0.3]   (one residual Jacobian, 8 and 16 disks)
"""

from __future__ import annotations

import argparse
import os
import resource
import subprocess
import sys
from dataclasses import replace
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))


def one_run(mu_rod: float) -> None:
    from tdcr_nlp.analysis.sequence import SequenceRunner
    from tdcr_nlp.loading import Environment, PointWrench, Step
    from tdcr_nlp.model.problem import ModelOptions
    from tdcr_nlp.robot import seed_robot

    robot = replace(seed_robot(), rod_friction_coefficient=mu_rod)
    steps = [Step((16,), (0.49, 3.43, 0.49)), Step((8, 16), (0.49, 0.49, 2.94)), Step((0, 8, 16), (0.49, 0.49, 2.94)),
             Step((0, 8, 16), (2.0, 0.49, 0.49), loads=(PointWrench(16, (0.0, 0.3, 0.0)),))]
    runner = SequenceRunner(robot, ModelOptions(locking="rod_axial"))
    before = resource.getrusage(resource.RUSAGE_SELF)
    result = runner.run(steps, Environment(gravity=(0.0, 0.0, -9.81)))
    after = resource.getrusage(resource.RUSAGE_SELF)
    cpu = after.ru_utime - before.ru_utime + after.ru_stime - before.ru_stime
    tip = ", ".join(f"{1e3 * v:.2f}" for v in result.final.tip_position)
    passes = [s.message.split("increments, ")[-1].split(" active")[0] if "active-set" in s.message else "-"
              for s in result.steps]
    print(f"mu_rod = {mu_rod:g}: success {result.success}, CPU {cpu:.2f} s (build, wall {runner.build_time_s:.2f} s), "
          f"tip ({tip}) mm, active-set passes per step {passes}")


def jacobian_times(mu_values: list[float]) -> None:
    """CPU time of one ``residual_jacobian`` call (mean of 20) at a random state, locks (0, n/2, n), n = 8, 16."""
    import time

    import numpy as np

    from tdcr_nlp.model.problem import ModelOptions, build_statics_problem
    from tdcr_nlp.robot import seed_robot

    for n in (8, 16):
        for mu in mu_values:
            robot = replace(seed_robot(n_disks=n, lock_disks=(0, n // 2, n)), rod_friction_coefficient=mu)
            problem = build_statics_problem(robot, ModelOptions(locking="rod_axial"), (0, n // 2, n))
            x = np.random.default_rng(0).uniform(-1, 1, problem.n_x) * 0.1
            sub = problem.rod_lengths_per_subsegment(x)
            p = problem.parameters(tensions=np.ones(3),
                                   locked_lengths=np.array([sub[: n // 2].sum(0), sub[n // 2 :].sum(0)]))
            problem.residual_jacobian(x, p)
            start = time.process_time()
            for _ in range(20):
                problem.residual_jacobian(x, p)
            print(f"n = {n}, mu_rod = {mu:g}: n_x = {problem.n_x}, residual_jacobian "
                  f"{(time.process_time() - start) / 20 * 1e3:.2f} ms CPU")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--mu-rod", type=float, nargs="+", default=[0.0, 0.3])
    parser.add_argument("--repeats", type=int, default=2)
    parser.add_argument("--jacobian", action="store_true", help="time one residual Jacobian instead")
    parser.add_argument("--one", type=float, help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.jacobian:
        print("load average", os.getloadavg())
        jacobian_times(args.mu_rod)
        return
    if args.one is not None:
        one_run(args.one)
        return
    print("load average", os.getloadavg())
    env = {**os.environ, "OPENBLAS_NUM_THREADS": "1"}
    env.pop("TDCR_NLP_CACHE", None)
    for _ in range(args.repeats):
        for mu in args.mu_rod:
            subprocess.run([sys.executable, __file__, "--one", str(mu)], check=True, env=env)
    print("load average", os.getloadavg())


if __name__ == "__main__":
    main()
