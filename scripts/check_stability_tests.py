"""The cheap stability tests against the full eigenvalue test on every step of the robustness sweep.

Run: python scripts/check_stability_tests.py [--scenes 1000] [--seed 2026]

The scenes are those of configs/studies/robustness.yaml (the same seed and draws, the default chain with
continuous loading). For every solved step (rest states included) it prints which test decided (symmetric
part, Lyapunov matrix of an earlier state, eigenvalues) and counts the steps where the verdict differs from
the full eigenvalue test (it must be none: the cheap tests are exact sufficient conditions).
"""

from __future__ import annotations

import argparse
import collections
import sys
import time

import numpy as np

from tdcr_nlp.analysis.robustness import random_scene
from tdcr_nlp.analysis.sequence import SequenceRunner


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenes", type=int, default=1000)
    parser.add_argument("--seed", type=int, default=2026)
    args = parser.parse_args()
    rng = np.random.default_rng(args.seed)
    decided = collections.Counter()
    disagreements = []
    start = time.perf_counter()
    for index in range(args.scenes):
        scene = random_scene(rng, index)
        result = SequenceRunner(scene.robot).run(scene.steps, scene.environment)
        for step in (result.rest,) + result.steps:
            if not step.success:
                continue
            decided[step.stability.decided_by] += 1
            if step.stability.stable != step.stability.eigenvalue_test():
                disagreements.append((index, step.index, step.stability.decided_by))
        if (index + 1) % 100 == 0:
            print(f"{index + 1}/{args.scenes} scenes, {time.perf_counter() - start:.0f} s", file=sys.stderr, flush=True)
    total = sum(decided.values())
    print(f"{total} solved steps (rest states included) of {args.scenes} scenes, seed {args.seed}")
    for name, count in decided.most_common():
        print(f"  decided by {name}: {count} ({count / total:.1%})")
    print(f"verdicts that differ from the full eigenvalue test: {len(disagreements)}")
    for scene, step, by in disagreements[:20]:
        print(f"  scene {scene} step {step} ({by})")
    return 1 if disagreements else 0


if __name__ == "__main__":
    sys.exit(main())
