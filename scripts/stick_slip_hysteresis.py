"""Hysteresis of stick-slip friction at the tendon holes (docs/model.md section 3.4): the tip's x position
against tendon 0's tension, loaded from rest and unloaded through the same values, for several friction
coefficients, on the seed robot (16 disks, no gravity). Prints each loop's width and writes the figure.

    python scripts/stick_slip_hysteresis.py [--out docs/figures/stick_slip_hysteresis.png]
"""

from __future__ import annotations

import argparse
import time

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from tdcr_nlp.analysis.stick_slip import hysteresis_loop  # noqa: E402
from tdcr_nlp.robot import seed_robot  # noqa: E402


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", default="docs/figures/stick_slip_hysteresis.png")
    parser.add_argument("--levels", type=int, default=8, help="tension levels per branch")
    args = parser.parse_args()
    figure, axes = plt.subplots(figsize=(6.4, 4.4))
    for mu, colour in ((0.0, "black"), (0.1, "tab:blue"), (0.2, "tab:orange"), (0.3, "tab:red")):
        robot = seed_robot(friction_coefficient=mu)
        tau = robot.ninety_degree_tension()
        levels = np.linspace(0.0, 1.5, args.levels) * tau
        start = time.perf_counter()
        loop = hysteresis_loop(robot, 0, levels)
        elapsed = time.perf_counter() - start
        print(f"mu = {mu:.1f}: converged {loop.success}, loop width {loop.width * 1e3:.3f} mm, {elapsed:.1f} s")
        axes.plot(levels, loop.loading[:, 0] * 1e3, "-o", color=colour, ms=3, label=f"mu = {mu:.1f} loading")
        axes.plot(levels, loop.unloading[:, 0] * 1e3, "--s", color=colour, ms=3, label=f"mu = {mu:.1f} unloading")
    axes.set_xlabel("tension of tendon 0 [N]")
    axes.set_ylabel("tip x [mm]")
    axes.set_title("stick-slip friction at the tendon holes: load, then unload")
    axes.legend(fontsize=7, ncol=2)
    axes.grid(alpha=0.3)
    figure.tight_layout()
    figure.savefig(args.out, dpi=150)
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
