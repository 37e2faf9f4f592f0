"""Tip difference between the two locking formulations on the shipped seed cases.

Run: python scripts/compare_locking.py
Prints, for every step of each shipped paper case, the tip positions under ``internal_moment`` and
``rod_axial`` and their distance [mm] (docs/model.md section 6: they are different models and differ by
1.6-11 mm at the tip in the paper's 3D cases).
"""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np

from tdcr_nlp.analysis.sequence import run_sequence
from tdcr_nlp.scenario import load_scenario

CONFIGS = Path(__file__).resolve().parents[1] / "configs"


def main() -> None:
    print("| scenario | step | locked | tip internal_moment [mm] | tip rod_axial [mm] | distance [mm] |")
    print("|---|---|---|---|---|---|")
    for name in ("paper_case1", "paper_case2", "paper_case3", "paper_case1_tip_weight", "paper_case2_tip_weight",
                 "paper_case1_friction"):
        scenario = load_scenario(CONFIGS / f"{name}.yaml")
        results = {
            locking: run_sequence(scenario.robot, scenario.steps, scenario.environment,
                                  replace(scenario.model, locking=locking), scenario.solver)
            for locking in ("internal_moment", "rod_axial")
        }
        for a, b in zip(results["internal_moment"].steps, results["rod_axial"].steps, strict=True):
            ta, tb = a.tip_position * 1e3, b.tip_position * 1e3
            def fmt(t):
                return "(" + ", ".join(f"{v:.2f}" for v in t) + ")"
            print(f"| {name} | {a.index} | {list(a.locked)} | {fmt(ta)} | {fmt(tb)} | {np.linalg.norm(ta - tb):.2f} |")


if __name__ == "__main__":
    main()
