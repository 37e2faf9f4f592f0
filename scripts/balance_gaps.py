"""Gap to the Cosserat reference of both balances on the speed-accuracy study's scenes, and their cost.

docs/benchmarks.md "Second-order PCC: internal moments as multipliers" and "Second-order PCC: the cost per step".

Run: python scripts/balance_gaps.py [--scenes paper_case1,...] [--references FILE.npz] [--repeats 5]
     python scripts/balance_gaps.py --arcs 1,2,4,8 [--locking internal_moment,rod_axial] [--vw-rod-length exact]

Per scene of configs/studies/speed_accuracy.yaml (16 disks, one arc per spacing): the final step's tip gap and
largest disk gap to the study's reference (Cosserat rod, Gauss-Legendre degree 3, 4 intervals per spacing,
locked rods as ``rod_axial``) of ``proximal`` (MODEL.md PCC, chords w = 10) and ``virtual_work`` (its default exact
rod lengths, and with ``rod_length: chords``), with both lockings; Newton iterations of the whole sequence and its
CPU time per step (median over ``--repeats`` runs of ``time.process_time``, after a warm-up run that builds; the
steps start from the previous step's solution, as in the study). Per row the gap and the cost relative to MODEL.md
PCC's (same locking), and whether issue 13's targets hold: gap at most half, cost at most 1.3x.
``--references`` keeps the reference disk positions between runs (they take 0.2-33 s per scene). With ``--arcs``:
instead, per scene, both balances with that many arcs per disk spacing (``--locking``; ``proximal`` with chords,
``virtual_work`` with ``--vw-rod-length``), the tip gap and largest disk gap to the reference, the successive tip
differences (the self-convergence that needs no reference) with their observed orders, and the CPU time of the
first run (which builds).
"""

from __future__ import annotations

import argparse
import os
import platform
import statistics
import time
from dataclasses import replace
from pathlib import Path

import casadi as ca
import numpy as np

from tdcr_nlp.analysis.sequence import run_sequence
from tdcr_nlp.model.cosserat import CosseratOptions
from tdcr_nlp.scenario import load_scenario
from tdcr_nlp.solve.cosserat import cosserat_sequence

CONFIGS = Path(__file__).resolve().parent.parent / "configs"
SCENES = ("bend_90", "unlocked_3d_bend", "bend_tip_load", "paper_case1", "paper_case2", "paper_case3")
REFERENCE = CosseratOptions(scheme="collocation", collocation_degree=3, intervals_per_subsegment=4)
VARIANTS = (("PCC", "proximal", "chords"), ("PCC VW", "virtual_work", "exact"),
            ("PCC VW chords", "virtual_work", "chords"))
GAP_TARGET, COST_TARGET = 0.5, 1.3  # issue 13: at most half MODEL.md PCC's gap at no more than 1.3x its cost per step


def convergence(scenario, reference: np.ndarray, arcs: list, locking: str, vw_rod_length: str) -> None:
    """Print the convergence rows of one scene (see the module docstring)."""
    for balance in ("proximal", "virtual_work"):
        tips, gaps = [], []
        rod_length = vw_rod_length if balance == "virtual_work" else "chords"
        for k in arcs:
            options = replace(scenario.model, locking=locking, balance=balance, arcs_per_subsegment=k,
                              rod_length=rod_length)
            start = time.process_time()
            result = run_sequence(scenario.robot, scenario.steps, scenario.environment, options)
            cpu = time.process_time() - start
            tips.append(result.final.disk_positions[-1])
            gaps.append(float(np.linalg.norm(tips[-1] - reference[-1])))
            disk_gap = float(np.max(np.linalg.norm(result.final.disk_positions - reference, axis=1)))
            change = float(np.linalg.norm(tips[-1] - tips[-2])) if len(tips) > 1 else float("nan")
            previous = float(np.linalg.norm(tips[-2] - tips[-3])) if len(tips) > 2 else float("nan")
            gap_order = np.log2(gaps[-2] / gaps[-1]) if len(gaps) > 1 else float("nan")
            print(f"| {scenario.name} | {locking} | {balance} | {rod_length} | {k} | {1e3 * gaps[-1]:.3f} "
                  f"| {1e3 * disk_gap:.3f} | {gap_order:.2f} | {1e3 * change:.3f} | {np.log2(previous / change):.2f} "
                  f"| {cpu:.2f} |"
                  + ("" if result.success else " FAILED"), flush=True)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenes", default=",".join(SCENES))
    parser.add_argument("--references", default=None, help="an .npz file to read and extend")
    parser.add_argument("--repeats", type=int, default=5, help="timed runs per row (the median is given)")
    parser.add_argument("--arcs", default=None, help="arcs per disk spacing, e.g. 1,2,4,8: the convergence table")
    parser.add_argument("--locking", default="internal_moment", help="with --arcs: one locking or a comma list")
    parser.add_argument("--vw-rod-length", default="exact", choices=("chords", "exact"),
                        help="with --arcs: virtual_work's rod lengths (proximal: chords)")
    args = parser.parse_args()
    references = dict(np.load(args.references)) if args.references and os.path.exists(args.references) else {}
    print(f"machine: {platform.machine()}, Python {platform.python_version()}, casadi {ca.__version__}, "
          f"{time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())}, load average {os.getloadavg()[0]:.2f}")
    if args.arcs:
        print("| scene | locking | balance | rod lengths | arcs | tip gap [mm] | max disk gap [mm] | gap order "
              "| tip change [mm] | change order | CPU, first run (builds) [s] |")
        print("|---|---|---|---|---|---|---|---|---|---|---|")
    else:
        print("| scene | locking | model | tip gap [mm] | max disk gap [mm] | gap / PCC's | Newton iterations "
              "| CPU per step [ms] | cost / PCC's | half the gap | 1.3x the cost |")
        print("|---|---|---|---|---|---|---|---|---|---|---|")
    for name in args.scenes.split(","):
        scenario = load_scenario(CONFIGS / f"{name}.yaml")
        if name not in references:
            reference = cosserat_sequence(scenario.robot, scenario.steps, scenario.environment, REFERENCE)
            if not all(step.success for step in reference):
                print(f"| {name} | reference failed |")
                continue
            references[name] = reference[-1].disk_positions
            if args.references:
                np.savez(args.references, **references)
        if args.arcs:
            for locking in args.locking.split(","):
                convergence(scenario, references[name], [int(a) for a in args.arcs.split(",")], locking,
                            args.vw_rod_length)
            continue
        for locking in ("internal_moment", "rod_axial"):
            base, base_cpu = None, None
            for label, balance, rod_length in VARIANTS:
                options = replace(scenario.model, locking=locking, balance=balance, rod_length=rod_length)
                run_sequence(scenario.robot, scenario.steps, scenario.environment, options)  # builds
                samples = []
                for _ in range(args.repeats):
                    start = time.process_time()
                    result = run_sequence(scenario.robot, scenario.steps, scenario.environment, options)
                    samples.append((time.process_time() - start) / len(scenario.steps))
                cpu = statistics.median(samples)
                gaps = np.linalg.norm(result.final.disk_positions - references[name], axis=1)
                base = gaps[-1] if base is None else base
                base_cpu = cpu if base_cpu is None else base_cpu
                verdicts = ("", "") if balance == "proximal" else (
                    "met" if gaps[-1] <= GAP_TARGET * base else "not met",
                    "met" if cpu <= COST_TARGET * base_cpu else "not met")
                print(f"| {name} | {locking} | {label} | {1e3 * gaps[-1]:.3f} | {1e3 * gaps.max():.3f} "
                      f"| {gaps[-1] / base:.2f} | {sum(s.iterations for s in result.steps)} | {1e3 * cpu:.1f} "
                      f"| {cpu / base_cpu:.2f} | {verdicts[0]} | {verdicts[1]} |"
                      + ("" if result.success else " FAILED"), flush=True)


if __name__ == "__main__":
    main()
