"""The largest tendon tension that docs/model.md's release-direction capstan rule can hold (the robustness study's
failures).

Under the rule, a released tendon's tension grows along it, ``t_out = t_in exp(mu beta)`` at every hole, so
the more the robot bends the more the tendon pulls: above some tension the loading path folds and no stable
equilibrium is left. This script finds that tension for one tendon on the seed robot (no gravity, unlocked,
loaded from rest in the release direction) by bisection on whether the sequence runner converges, for
several friction coefficients, and prints it next to the continuous-rod bound ``2 / (pi mu)`` (where
``theta' = (r tau / EI) exp(mu theta)`` stops having a solution; in docs/model.md's discrete model the fold
comes earlier).

    python scripts/release_limit.py [--mu 0.1 0.2 0.3] [--bisections 10]
"""

from __future__ import annotations

import argparse
import math
import time
from dataclasses import replace

from tdcr_nlp.analysis.robustness import total_bend_deg
from tdcr_nlp.analysis.sequence import SequenceRunner, step_problem
from tdcr_nlp.loading import RELEASE, PULL, Environment, Step
from tdcr_nlp.model.problem import ModelOptions
from tdcr_nlp.robot import seed_robot


def holds(robot, ratio: float) -> tuple[bool, float, float | None]:
    """Does the release-direction tendon at ``ratio`` times the 90-degree tension reach a stable equilibrium
    (snap-throughs included)? The total bend ``sum |k| L/n`` [deg] there, and where a snap-through began."""
    tau = ratio * robot.ninety_degree_tension()
    step = Step((), (tau, 0.0, 0.0), friction_direction=(RELEASE, PULL, PULL))
    result = SequenceRunner(robot, ModelOptions()).run((step,), Environment((0.0, 0.0, 0.0)))
    if not result.success:
        return False, float("nan"), None
    return True, total_bend_deg(step_problem(result.final), result.final.x), result.final.snap_through_at


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--mu", type=float, nargs="+", default=[0.1, 0.2, 0.3])
    parser.add_argument("--bisections", type=int, default=10)
    args = parser.parse_args()
    print("| mu | largest held tension / tau_90 | total bend there (deg) | smooth path folds at (tau / tau_90) | "
          "continuous-rod bound 2/(pi mu) |")
    print("|---|---|---|---|---|")
    for mu in args.mu:
        robot = replace(seed_robot(), friction_coefficient=mu, disk_mass=0.0)
        start = time.perf_counter()
        low, high, bend, fold = 0.0, 4.0, float("nan"), None
        ok, b, snap = holds(robot, high)
        if ok:
            print(f"| {mu:g} | > {high:g} | {b:.1f} | {'-' if snap is None else f'{snap * high:.3f}'} | "
                  f"{2 / (math.pi * mu):.2f} |")
            continue
        for _ in range(args.bisections):
            middle = 0.5 * (low + high)
            ok, b, snap = holds(robot, middle)
            if ok:
                low, bend = middle, b
                fold = snap * middle if snap is not None else fold
            else:
                high = middle
        folds = "none below" if fold is None else f"{fold:.3f}"
        print(f"| {mu:g} | {low:.3f}-{high:.3f} | {bend:.1f} | {folds} | {2 / (math.pi * mu):.2f} |"
              f"  ({time.perf_counter() - start:.0f} s)", flush=True)


if __name__ == "__main__":
    main()
