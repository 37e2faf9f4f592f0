"""Cost of the virtual-work balance against docs/model.md's proximal one (docs/benchmarks.md "Second-order PCC").

Run: python scripts/bench_balance.py [--repeats 40] [--arcs 1,2] [--rod-length chords|exact|default]

Per balance and arcs per disk spacing, on the seed robot (16 disks, gravity): the symbolic build (no disk
cache), one ``residual_jacobian`` evaluation, a warm small-change step of the unlocked 3D bend (tensions
(1.96, 0.49, 2.94) N nudged by up to 0.5 %, internal_moment) and the same with locks {0, 8} (rod_axial, and
internal_moment: the virtual-work rows' locked-length multiplier term, docs/model.md section 4.1); medians of
``time.thread_time`` (CPU time of this thread) and of the runner's reported ``solve_time_s``. The SX instruction
counts are those of the locked internal_moment build (one portion): residual and structured Jacobian. After the
table, each ``virtual_work`` row's warm-step CPU time over MODEL.md PCC's (``proximal``, one arc, chords w = 10,
the ``--baseline-rod-length``) for the three kinds of step, and whether issue 13's 1.3x holds.
"""

from __future__ import annotations

import argparse
import os
import platform
import statistics
import tempfile
import time
from dataclasses import replace

os.environ["TDCR_NLP_CACHE"] = tempfile.mkdtemp(prefix="bench_balance_")  # a cold build every run

import casadi as ca  # noqa: E402
import numpy as np  # noqa: E402

from tdcr_nlp.analysis.sequence import SequenceRunner  # noqa: E402
from tdcr_nlp.loading import Environment, Step  # noqa: E402
from tdcr_nlp.model.jacobian import total_instructions  # noqa: E402
from tdcr_nlp.model.problem import ModelOptions, build_statics_problem  # noqa: E402
from tdcr_nlp.robot import seed_robot  # noqa: E402

GRAVITY = Environment((0.0, 0.0, -9.81))
BEND = np.array([1.96, 0.49, 2.94])


def warm_step(runner: SequenceRunner, layout: tuple, repeats: int) -> tuple[float, float]:
    """Median CPU and reported time [s] of warm steps with the tensions nudged around ``BEND``."""
    first = [Step((0,), (2.45, 1.47, 0.49))]
    if len(layout) > 1:
        first.append(Step(layout, tuple(BEND)))
    previous = runner.run(first, GRAVITY).final
    assert previous.success, previous.message
    cpu, reported = [], []
    for k in range(repeats):
        tensions = BEND * (1.0 + 0.001 * ((k % 10) - 5))
        start = time.thread_time()
        previous = runner.step(previous, Step(layout, tuple(tensions)), len(first), GRAVITY, first=False)
        cpu.append(time.thread_time() - start)
        reported.append(previous.solve_time_s)
        assert previous.success, previous.message
    return statistics.median(cpu), statistics.median(reported)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=40)
    parser.add_argument("--arcs", default="1,2")
    parser.add_argument("--rod-length", default="default", choices=("chords", "exact", "default"),
                        help="docs/model.md section 6.1, for every model of the run (default: each balance's own)")
    parser.add_argument("--baseline-rod-length", default="chords", choices=("chords", "exact"),
                        help="rod lengths of the MODEL.md PCC baseline of the ratios (chords: seed (15))")
    args = parser.parse_args()
    robot = seed_robot()
    baseline_options = ModelOptions(rod_length=args.baseline_rod_length)
    kinds = (("internal_moment", (0,)), ("rod_axial", (0, 8)), ("internal_moment", (0, 8)))
    baseline = tuple(warm_step(SequenceRunner(robot, replace(baseline_options, locking=locking)), layout,
                               args.repeats)[0] for locking, layout in kinds)
    ratios = []
    print(f"machine: {platform.machine()}, Python {platform.python_version()}, casadi {ca.__version__}, "
          f"{time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())}, load average {os.getloadavg()[0]:.2f}, "
          f"rod_length {args.rod_length}")
    print("| balance | arcs | build [s] | residual_jacobian [us] | warm step unlocked [us] (reported) "
          "| warm step locked rod_axial [us] (reported) | warm step locked internal_moment [us] (reported) "
          "| locked IM residual / Jacobian [SX instructions] |")
    print("|---|---|---|---|---|---|---|---|")
    for arcs in (int(a) for a in args.arcs.split(",")):
        for balance in ("proximal", "virtual_work"):
            rod_length = None if args.rod_length == "default" else args.rod_length  # None: the balance's own
            options = ModelOptions(balance=balance, arcs_per_subsegment=arcs, rod_length=rod_length)
            start = time.perf_counter()
            problem = build_statics_problem(robot, options, (0,))
            build = time.perf_counter() - start
            x = np.full(problem.n_x, 0.5)
            p = problem.parameters(tuple(BEND), gravity=(0.0, 0.0, -9.81))
            jacobian = problem.residual_jacobian
            jacobian(x, p)
            samples = []
            for _ in range(args.repeats):
                start = time.thread_time()
                jacobian(x, p)
                samples.append(time.thread_time() - start)
            unlocked = warm_step(SequenceRunner(robot, options), (0,), args.repeats)
            locked = warm_step(SequenceRunner(robot, replace(options, locking="rod_axial")), (0, 8), args.repeats)
            moment = warm_step(SequenceRunner(robot, options), (0, 8), args.repeats)
            locked_im = build_statics_problem(robot, options, (0, 8)).core.functions
            sizes = (locked_im["residual"].n_instructions(), total_instructions(locked_im["residual_jacobian"]))
            print(f"| {balance} | {arcs} | {build:.2f} | {1e6 * statistics.median(samples):.0f} "
                  f"| {1e6 * unlocked[0]:.0f} ({1e6 * unlocked[1]:.0f}) | {1e6 * locked[0]:.0f} "
                  f"({1e6 * locked[1]:.0f}) | {1e6 * moment[0]:.0f} ({1e6 * moment[1]:.0f}) "
                  f"| {sizes[0] / 1e3:.1f}k / {sizes[1] / 1e3:.0f}k |",
                  flush=True)
            if balance == "virtual_work":
                ratios.append((arcs, [step[0] / base for step, base in zip((unlocked, locked, moment), baseline,
                                                                            strict=True)]))
    print(f"\nwarm-step CPU over MODEL.md PCC's (proximal, 1 arc, {args.baseline_rod_length}; "
          f"{', '.join(f'{1e6 * b:.0f}' for b in baseline)} us):")
    print("| virtual_work arcs | unlocked | locked rod_axial | locked internal_moment | 1.3x |")
    print("|---|---|---|---|---|")
    for arcs, values in ratios:
        verdict = "met" if max(values) <= 1.3 else "not met"
        print(f"| {arcs} | " + " | ".join(f"{v:.2f}" for v in values) + f" | {verdict} |")


if __name__ == "__main__":
    main()
