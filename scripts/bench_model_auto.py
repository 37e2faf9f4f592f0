"""``model: auto`` against the full model: solve time per sequence and the largest disk-position gap.

Run: python scripts/bench_model_auto.py [--repeats 20]
Scenes: the planar S-shape (configs/auto_planar_s_shape.yaml), a planar bend with a tip load, and seed case 1
(3D: auto keeps the full model but drops nothing it needs). Medians after one warm-up run; builds excluded.
"""

from __future__ import annotations

import argparse
import statistics
import time
from pathlib import Path

import numpy as np

from tdcr_nlp.analysis.model_selection import choose_model
from tdcr_nlp.analysis.sequence import SequenceRunner
from tdcr_nlp.scenario import load_scenario

CONFIGS = Path(__file__).resolve().parents[1] / "configs"


def timed(runner, scenario, repeats):
    runner.run(scenario.steps, scenario.environment)
    samples, result = [], None
    for _ in range(repeats):
        start = time.perf_counter()
        result = runner.run(scenario.steps, scenario.environment)
        samples.append(time.perf_counter() - start)
    return statistics.median(samples), result


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=20)
    args = parser.parse_args()
    print("| scene | tolerance [m] | chosen | full [ms] | auto [ms] | speed-up | largest disk gap [m] |")
    print("|---|---|---|---|---|---|---|")
    for name in ("auto_planar_s_shape", "bend_tip_load", "paper_case1"):
        scenario = load_scenario(CONFIGS / f"{name}.yaml")
        for tolerance in (1e-5, 1e-6):
            choice = choose_model(scenario.robot, scenario.steps, scenario.environment, scenario.model, tolerance)
            full_time, full = timed(SequenceRunner(scenario.robot, scenario.model, scenario.solver), scenario,
                                    args.repeats)
            auto_time, auto = timed(SequenceRunner(scenario.robot, choice.options, scenario.solver), scenario,
                                    args.repeats)
            gap = max(float(np.max(np.linalg.norm(a.disk_positions - b.disk_positions, axis=1)))
                      for a, b in zip(full.steps, auto.steps, strict=True))
            o = choice.options
            chosen = (f"{'planar' if o.planar else '3D'}, w={o.rod_points}, gravity "
                      f"{'on' if o.gravity_terms else 'off'}, "
                      f"loads {'on' if o.wrench_terms else 'off'}")
            print(f"| {name} | {tolerance:.0e} | {chosen} | {full_time * 1e3:.2f} | {auto_time * 1e3:.2f} | "
                  f"{full_time / auto_time:.1f}x | {gap:.1e} |")


if __name__ == "__main__":
    main()
