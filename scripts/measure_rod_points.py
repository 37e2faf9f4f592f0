"""Measure how far disk positions move with the rod-length discretisation ``rod_points`` (w).

Run: python scripts/measure_rod_points.py [--points 1 2 ... exact]
For every shipped locked scenario and both locking formulations, the largest disk-position distance [m]
of any step between ``rod_points = w`` and ``rod_points = 20`` (``exact``: ``rod_length: exact``). The printed
table is what ``tdcr_nlp.analysis.model_selection.ROD_POINTS_TIP_DEVIATION_M`` and ``EXACT_TIP_DEVIATION_M``
hold (``model: auto`` uses them).
"""

from __future__ import annotations

import argparse
from dataclasses import replace
from pathlib import Path

import numpy as np

from tdcr_nlp.analysis.sequence import run_sequence
from tdcr_nlp.scenario import load_scenario

CONFIGS = Path(__file__).resolve().parents[1] / "configs"
NAMES = ("paper_case1", "paper_case2", "paper_case3", "paper_case1_tip_weight", "paper_case2_tip_weight",
         "paper_case1_friction", "two_segment")
POINTS = ("1", "2", "3", "4", "6", "8", "10", "15", "exact")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--points", nargs="+", choices=POINTS, default=list(POINTS))
    points = parser.parse_args().points
    deviation = dict.fromkeys(points, 0.0)
    for name in NAMES:
        scenario = load_scenario(CONFIGS / f"{name}.yaml")
        for locking in ("internal_moment", "rod_axial"):
            def run(w, scenario=scenario, locking=locking):
                options = (replace(scenario.model, locking=locking, rod_length="exact") if w == "exact"
                           else replace(scenario.model, locking=locking, rod_points=int(w)))
                return run_sequence(scenario.robot, scenario.steps, scenario.environment, options, scenario.solver)
            reference = run("20")
            for w in points:
                result = run(w)
                assert result.success and reference.success
                gap = max(float(np.max(np.linalg.norm(a.disk_positions - b.disk_positions, axis=1)))
                          for a, b in zip(result.steps, reference.steps, strict=True))
                deviation[w] = max(deviation[w], gap)
    print("| rod_points | largest disk-position deviation from rod_points = 20 [m] |\n|---|---|")
    for w in points:
        print(f"| {w} | {deviation[w]:.2e} |")


if __name__ == "__main__":
    main()
