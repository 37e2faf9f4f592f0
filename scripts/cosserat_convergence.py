"""PCC vs Cosserat on the seed robot, and the Cosserat model's grid convergence (docs/model.md section 14).

Run: python scripts/cosserat_convergence.py [--quick]

Scenes (seed robot, the defaults of docs/model.md section 1, frictionless, unlocked, tendon 1 at the 90 degree tension
``tau = pi E I_tot / (2 L r)``, 50 g pretension on no tendon):

* ``bend``: the tension alone, no gravity;
* ``bend+gravity``: the same with gravity along -z (disk weights, lock mechanisms included);
* ``bend+tip load``: the same without gravity, plus a 5 g weight (0.049 N along -z) at the tip disk.

For each scene:

* Cosserat grid convergence: tip position error of RK4 multiple shooting and Gauss-Legendre collocation
  (d = 2, 3) for N = 1, 2, 4, (8) intervals per disk spacing against the finest collocation grid, and the
  observed order ``log2(e(N) / e(2N))`` (expected 4 for RK4 and 2 d for collocation);
* the PCC model (``run_sequence``, internal_moment formulation, nothing locked) against that reference: tip
  gap, largest disk-centre gap, tip bending angles;
* the effect of the rods' ``1 / (1 - r_b kappa cos)`` stiffness factor on the Cosserat tip.

Then the PCC-vs-Cosserat gap for n = 8, 16, 32 disks at the same length (it falls as the disk spacing
squared) and the locked case 1 (configs/paper_case1.yaml) without gravity (locks {0, 8}, rod_axial in both models).
Finer grids are warm-started from the coarser solution of the same scene (``resample_from``).
"""

from __future__ import annotations

import argparse
import math
import time

import numpy as np

from tdcr_nlp.analysis.sequence import run_sequence
from tdcr_nlp.loading import Environment, PointWrench, Step
from tdcr_nlp.model.cosserat import CosseratOptions, build_cosserat_problem
from tdcr_nlp.solve.cosserat import cosserat_two_step, solution_parameters, solution_problem, solve_cosserat
from tdcr_nlp.model.problem import ModelOptions
from tdcr_nlp.robot import seed_robot

GRAVITY = (0.0, 0.0, -9.81)
TIP_WEIGHT = 0.005 * 9.81  # 5 g [N]


def tip_angle_deg(frames: np.ndarray) -> float:
    """Angle [deg] between the tip disk's axis and the base z axis."""
    return math.degrees(math.acos(float(np.clip(frames[-1, 2, 2], -1.0, 1.0))))


def scenes(robot):
    """(name, tensions [N], wrenches (n, 6), gravity, PCC steps, PCC environment)."""
    tau = robot.ninety_degree_tension()
    tensions = (tau, 0.0, 0.0)
    no_wrench = np.zeros((robot.n_disks, 6))
    tip = np.zeros((robot.n_disks, 6))
    tip[-1, 2] = -TIP_WEIGHT
    return [
        ("bend", tensions, no_wrench, (0.0, 0.0, 0.0), [Step((0,), tensions)], Environment()),
        ("bend+gravity", tensions, no_wrench, GRAVITY, [Step((0,), tensions)], Environment(GRAVITY)),
        (
            "bend+tip load",
            tensions,
            tip,
            (0.0, 0.0, 0.0),
            [Step((0,), tensions, loads=(PointWrench(robot.n_disks, force=(0.0, 0.0, -TIP_WEIGHT)),))],
            Environment(),
        ),
    ]


def solve_on_grids(robot, grids, tensions, wrenches, gravity):
    """Solve one scene on each grid (finer grids of one scheme warm-started from the coarser one)."""
    results = {}
    previous = {}
    for label, options in grids:
        key = (options.scheme, options.collocation_degree)
        problem = build_cosserat_problem(robot, options)
        x0 = None
        if key in previous:
            coarse = previous[key]
            coarse_problem = solution_problem(coarse)
            x0 = problem.resample_from(coarse_problem, coarse.x, solution_parameters(coarse_problem, coarse))
        sol = solve_cosserat(robot, tensions, wrenches=wrenches, gravity=gravity, options=options, x0=x0)
        if not sol.success:
            raise RuntimeError(f"{label}: {sol.message}")
        results[label] = sol
        previous[key] = sol
    return results


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="coarser grids only (N <= 4, reference d=3 N=4)")
    args = parser.parse_args()

    robot = seed_robot()
    length = robot.length
    n_values = (1, 2, 4) if args.quick else (1, 2, 4, 8)
    reference_n = 4 if args.quick else 8
    grids = []
    for scheme, degree in (("rk4", 3), ("collocation", 2), ("collocation", 3)):
        for n_sub in n_values:
            if scheme == "collocation" and degree == 3 and n_sub == reference_n:
                continue
            label = f"{'rk4' if scheme == 'rk4' else f'gauss{degree}'} N={n_sub}"
            options = CosseratOptions(intervals_per_subsegment=n_sub, scheme=scheme, collocation_degree=degree)
            grids.append((label, options))
    reference_label = f"gauss3 N={reference_n}"
    ref_options = CosseratOptions(intervals_per_subsegment=reference_n, scheme="collocation", collocation_degree=3)
    grids.append((reference_label, ref_options))

    start = time.perf_counter()
    for options in (o for _, o in grids):
        build_cosserat_problem(robot, options)
    print(f"seed robot: L = {length} m, n = {robot.n_disks}, tau_90 = {robot.ninety_degree_tension():.4f} N, "
          f"E I_tot = {robot.bending_stiffness_total:.4e} N m^2")
    print(f"symbolic builds of {len(grids)} grids: {time.perf_counter() - start:.1f} s\n")

    for name, tensions, wrenches, gravity, steps, environment in scenes(robot):
        print(f"=== scene: {name}")
        t0 = time.perf_counter()
        results = solve_on_grids(robot, grids, tensions, wrenches, gravity)
        solve_time = time.perf_counter() - t0
        reference = results[reference_label]
        print(f"Cosserat reference ({reference_label}): tip {np.round(1e3 * reference.tip_position, 4)} mm, "
              f"bend {tip_angle_deg(reference.disk_frames):.4f} deg; all grids solved in {solve_time:.1f} s")
        print(f"{'grid':>12} {'tip error [m]':>14} {'order':>7} {'iters':>6} {'solve [s]':>9}")
        for scheme_prefix in ("rk4", "gauss2", "gauss3"):
            previous = None
            for n_sub in n_values:
                label = f"{scheme_prefix} N={n_sub}"
                if label not in results or label == reference_label:
                    continue
                sol = results[label]
                error = float(np.linalg.norm(sol.tip_position - reference.tip_position))
                order = "" if previous is None or error == 0 else f"{math.log2(previous / error):7.2f}"
                print(f"{label:>12} {error:14.3e} {order:>7} {sol.iterations:6d} {sol.solve_time_s:9.3f}")
                previous = error
        t0 = time.perf_counter()
        pcc = run_sequence(robot, steps, environment).final
        pcc_time = time.perf_counter() - t0
        if not pcc.success:
            print(f"PCC failed: {pcc.message}")
            continue
        gaps = np.linalg.norm(pcc.disk_frames[:, :3, 3] - reference.disk_frames[:, :3, 3], axis=1)
        print(f"PCC vs Cosserat: tip gap {1e3 * gaps[-1]:.3f} mm ({100 * gaps[-1] / length:.2f} % of L), "
              f"largest disk gap {1e3 * gaps.max():.3f} mm (disk {int(gaps.argmax())}); tip bend PCC "
              f"{tip_angle_deg(pcc.disk_frames):.3f} deg vs Cosserat {tip_angle_deg(reference.disk_frames):.3f} deg "
              f"(PCC solve {pcc_time:.2f} s)")
        no_factor = solve_cosserat(
            robot, tensions, wrenches=wrenches, gravity=gravity,
            options=CosseratOptions(intervals_per_subsegment=4, rod_curvature_factor=False),
        )
        with_factor = results["rk4 N=4"]
        effect = np.linalg.norm(no_factor.tip_position - with_factor.tip_position)
        print(f"rods' stiffness factor: tip moves {1e3 * effect:.4f} mm when it is left out (rk4 N=4)\n")

    print("=== disk count at the same L (unlocked 90 degree bend, no gravity; Cosserat rk4 with 64 intervals)")
    previous = None
    for n_disks in (8, 16, 32):
        dense = seed_robot(n_disks=n_disks, lock_disks=(0, n_disks))
        tau = dense.ninety_degree_tension()
        pcc = run_sequence(dense, [Step((0,), (tau, 0.0, 0.0))]).final
        cos = solve_cosserat(dense, (tau, 0.0, 0.0), options=CosseratOptions(intervals_per_subsegment=64 // n_disks))
        gap = float(np.linalg.norm(pcc.disk_frames[-1, :3, 3] - cos.tip_position))
        ratio = "" if previous is None else f", ratio to the previous {previous / gap:.2f}"
        print(f"n = {n_disks:2d}: PCC vs Cosserat tip gap {1e3 * gap:7.3f} mm ({100 * gap / length:.2f} % of L), "
              f"bend PCC {tip_angle_deg(pcc.disk_frames):.3f} deg vs Cosserat {tip_angle_deg(cos.disk_frames):.3f} deg"
              f"{ratio}")
        previous = gap
    print()

    print("=== locked case 1 without gravity: ({0}, tau1), ({0, 8}, tau2), rod_axial")
    tau1, tau2 = (2.94, 0.49, 0.49), (0.49, 2.45, 0.49)
    t0 = time.perf_counter()
    first, second = cosserat_two_step(robot, tau1, tau2, lock=(0, 8))
    cos_time = time.perf_counter() - t0
    pcc = run_sequence(robot, [Step((0,), tau1), Step((0, 8), tau2)], Environment(), ModelOptions(locking="rod_axial"))
    for index, cos_step in ((0, first), (1, second)):
        gap = np.linalg.norm(pcc.steps[index].disk_frames[-1, :3, 3] - cos_step.tip_position)
        print(f"step {index + 1}: Cosserat {cos_step.method} ({cos_step.iterations} iterations, "
              f"{cos_step.solve_time_s:.2f} s), PCC vs Cosserat tip gap {1e3 * gap:.3f} mm "
              f"({100 * gap / length:.2f} % of L)")
    print(f"rod forces [N]: Cosserat {np.round(second.rod_forces.ravel(), 4)}, "
          f"PCC {np.round(pcc.steps[1].rod_forces.ravel(), 4)}; two-step total {cos_time:.2f} s")


if __name__ == "__main__":
    main()
