"""Benchmark and demonstration of the inverse problems; prints markdown tables, writes a PNG.

Run: python scripts/bench_inverse.py [--out DIR] [--quick] [--formulations]

* same shape (seed VI-B): the pair ({0}, (tau, 0, 0)), ({0, d}, 2 (0, tau, tau)) as target, the tensions of
  ({16}, ?), ({d, 16}, ?) found by the NLP for d = 4, 8, 12 (no gravity), started from the seed's swap;
  recovery of a target made by a known sequence from another start; the CMI range within 0.5 mm (d = 8);
* planning: a tip reached only by a locked sequence, all lock orders of {0, 8, 16} up to two steps;
* lock placement: exhaustive CMI landscape over d for the C/S recipes, checked against lock_position_study,
  drawn to DIR/lock_placement_landscape.png;
* calibration: synthetic data (E = 49 GPa, rotation (1, -2, 3) deg, 0.5 mm noise) of 15 configurations of the
  seed's three cases, 3 held out; Gauss-Newton (IFT) and, with --formulations, full-space IPOPT;
* --formulations: the CMI phase with the exact Hessian (lifted sensitivities) against limited memory, and the
  full-space IPOPT calibration (minutes, several GB of memory).

Times: wall clock on this machine (2 shared cores: read them as upper bounds); "build" is the symbolic NLP
plus the IPOPT object (cached afterwards), "solve" one IPOPT call.
"""

from __future__ import annotations

import argparse
import os
import platform
import time
from pathlib import Path

import casadi as ca
import numpy as np

from tdcr_nlp.analysis.inverse import (
    InverseOptions,
    PlanTarget,
    calibrate,
    find_same_shape,
    place_locks,
    plan_actuation,
    synthetic_measurements,
    target_from_sequence,
)
from tdcr_nlp.analysis.studies import lock_position_study
from tdcr_nlp.loading import Environment, Step
from tdcr_nlp.model.inverse_nlp import build_sequence_nlp, nlp_spec
from tdcr_nlp.model.problem import ModelOptions
from tdcr_nlp.plotting import plot_lock_placement
from tdcr_nlp.results_io import save_figure
from tdcr_nlp.robot import seed_robot

MM = 1e3


def table(header: list[str], rows: list[list]) -> str:
    """A markdown table."""
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    lines += ["| " + " | ".join(str(c) for c in row) + " |" for row in rows]
    return "\n".join(lines)


def bench_same_shape(robot, quick: bool) -> None:
    tau = robot.ninety_degree_tension()
    print("\n## Same shape, other stiffness (seed VI-B), no gravity\n")
    rows = []
    for d in (4, 8, 12):
        target = target_from_sequence(robot, [Step((0,), (tau, 0.0, 0.0)), Step((0, d), (0.0, 2 * tau, 2 * tau))])
        result = find_same_shape(robot, target, [Step((16,), (0.0, 2 * tau, 2 * tau)), Step((d, 16), (tau, 0.0, 0.0))])
        phase = result.phases[0]
        rows.append([
            d, "yes" if result.success else "NO: " + result.message, f"{result.initial_max_disk_error_m * MM:.4f}",
            f"{result.nlp_max_disk_error_m * MM:.2e}", f"{result.verified_max_disk_error_m * MM:.2e}",
            f"{result.verified_rms_disk_error_m * MM:.2e}", f"{result.cmi:.4g}",
            " / ".join("(" + ", ".join(f"{t:.3f}" for t in row) + ")" for row in result.tensions),
            phase.iterations, f"{phase.build_time_s:.2f}", f"{phase.solve_time_s * 1e3:.0f}",
        ])
    print(table(["d", "success", "swap (seed) max disk gap [mm]", "NLP max [mm]", "verified max [mm]",
                 "verified RMS [mm]", "CMI [m/N]",
                 "tensions step 1 / step 2 [N]", "IPOPT it", "build [s]", "solve [ms]"], rows))
    known = [Step((16,), (0.49, 2.45, 0.49)), Step((8, 16), (2.94, 0.49, 0.49))]
    target = target_from_sequence(robot, known)
    result = find_same_shape(robot, target, [Step((16,), (1.0, 1.0, 0.0)), Step((8, 16), (1.0, 0.0, 1.0))])
    print(f"\nrecovery of ({{16}}, (0.49, 2.45, 0.49)), ({{8, 16}}, (2.94, 0.49, 0.49)) from (1, 1, 0), (1, 0, 1) N: "
          f"success {result.success}, start {result.initial_max_disk_error_m * MM:.2f} mm -> verified max disk error "
          f"{result.verified_max_disk_error_m:.2e} m, tensions {np.round(result.tensions, 4).tolist()} N "
          f"({result.phases[0].iterations} iterations, {result.phases[0].solve_time_s * 1e3:.0f} ms)")
    if quick:
        return
    d = 8
    target = target_from_sequence(robot, [Step((0,), (tau, 0.0, 0.0)), Step((0, d), (0.0, 2 * tau, 2 * tau))])
    start = [Step((16,), (0.0, 2 * tau, 2 * tau)), Step((d, 16), (tau, 0.0, 0.0))]
    rows = []
    for objective in (None, "min", "max"):
        result = find_same_shape(robot, target, start, cmi_objective=objective,
                                 shape_tolerance=0.5e-3 if objective else None)
        last = result.phases[-1]
        rows.append([str(objective), result.success, f"{result.verified_max_disk_error_m * MM:.4f}",
                     f"{result.cmi:.5f}",
                     " / ".join("(" + ", ".join(f"{t:.3f}" for t in row) + ")" for row in result.tensions),
                     last.iterations, f"{last.build_time_s:.2f}", f"{last.solve_time_s:.2f}"])
    print(f"\nCMI range within 0.5 mm of the d = {d} target (configuration 2 layouts; limited-memory Hessian):\n")
    print(table(["CMI objective", "success", "verified max disk error [mm]", "CMI [m/N]", "tensions [N]",
                 "IPOPT it (last phase)", "build [s]", "solve [s]"], rows))


def bench_plan(quick: bool) -> None:
    robot = seed_robot(lock_disks=(0, 8, 16), disk_mass=0.0)
    tau = robot.ninety_degree_tension()
    tip = target_from_sequence(robot, [Step((0,), (tau, 0.0, 0.0)), Step((0, 8), (0.0, 2 * tau, 2 * tau))])[-1]
    print(f"\n## Planning: tip ({', '.join(f'{v * MM:.2f}' for v in tip)}) mm, locks {{0, 8, 16}}, up to 2 steps, "
          "stiffest\n")
    start = time.perf_counter()
    plan = plan_actuation(robot, PlanTarget(tip_position=tuple(tip)), stiffness="none" if quick else "max")
    elapsed = time.perf_counter() - start
    rows = []
    for a in plan.alternatives:
        rows.append([a.rank, list(a.order), "yes" if a.feasible else "no", f"{a.tip_error_m * MM:.3f}", f"{a.cmi:.4g}",
                     f"{a.effort:.2f}",
                     f"{a.score:.3f}", " / ".join("(" + ", ".join(f"{t:.2f}" for t in row) + ")" for row in a.tensions),
                     " + ".join(f"{p.iterations} it {p.solve_time_s:.2f} s" for p in a.phases), a.message[:80]])
    print(table(["rank", "order", "feasible", "tip error [mm]", "CMI [m/N]", "effort", "score", "tensions [N]",
                 "IPOPT phases", "message"], rows))
    print(f"\nplan success {plan.success}; build {plan.build_time_s:.1f} s, solve {plan.solve_time_s:.1f} s, total "
          f"{elapsed:.1f} s")
    far = plan_actuation(robot, PlanTarget(tip_position=(0.0, 0.0, 0.3)), stiffness="none")
    print(f"out-of-reach target (0, 0, 300) mm: success {far.success}: {far.message[:160]}")


def bench_placement(out: Path) -> None:
    robot = seed_robot(disk_mass=0.0)
    print("\n## Compliance-optimal lock placement (one intermediate lock, seed recipes)\n")
    start = time.perf_counter()
    result = place_locks(robot, n_locks=1)
    elapsed = time.perf_counter() - start
    rows = lock_position_study(robot, lockings=("internal_moment",))
    table_rows = []
    for (shape, configuration), best in result.optima.items():
        study = {r["d"]: r["cmi_m_N"] for r in rows if r["shape"] == shape and r["configuration"] == configuration}
        agree = max(abs(c.cmi / study[c.disks[0]] - 1) for c in result.candidates if c.shape == shape
                    and c.configuration == configuration)
        table_rows.append([shape, configuration, best.disks[0], f"{best.cmi:.4g}", min(study, key=study.get),
                           f"{agree:.1e}"])
    print(table(["shape", "configuration", "best d", "CMI [m/N]", "best d (lock_position_study)",
                 "max rel. CMI difference"], table_rows))
    png = save_figure(out / "lock_placement_landscape.png", plot_lock_placement(result))
    start2 = time.perf_counter()
    two = place_locks(robot, n_locks=2, shapes=("C", "S"), configurations=(1,))
    print(f"\nexhaustive over d: {len(result.candidates)} runs in {elapsed:.1f} s; two locks (configuration 1): "
          + ", ".join(f"{s}: {list(b.disks)} CMI {b.cmi:.4g}" for (s, _), b in two.optima.items())
          + f" ({len(two.candidates)} runs, {time.perf_counter() - start2:.1f} s); landscape: {png}")
    save_figure(out / "lock_placement_two_locks.png", plot_lock_placement(two))


def calibration_data(n_configs: int = 15):
    robot = seed_robot(lock_disks=(0, 4, 8, 12, 16))
    rng = np.random.default_rng(11)
    configs, groups = {}, {}
    for i in range(n_configs):
        t1 = tuple(0.49 + rng.uniform(0.0, 2.5, 3) * (rng.uniform(size=3) < 0.6))
        t2 = tuple(0.49 + rng.uniform(0.0, 2.5, 3) * (rng.uniform(size=3) < 0.6))
        kind = i % 3
        key = f"case{kind + 1}_{i:02d}"
        if kind == 0:
            configs[key] = [Step((0,), t1), Step((0, 8), t2)]
        elif kind == 1:
            configs[key] = [Step((16,), t1), Step((8, 16), t2)]
        else:
            configs[key] = [Step((0,), t1), Step((0, 4), t2), Step((0, 4, 12), tuple(0.49 + rng.uniform(0.0, 2.0, 3)))]
        groups[key] = f"case {kind + 1}"
    return robot, configs, groups


def bench_calibration(formulations: bool) -> None:
    robot, configs, groups = calibration_data()
    gravity = Environment((0.0, 0.0, -9.81))
    true_e, true_angles = 49e9, np.radians([1.0, -2.0, 3.0])
    data = synthetic_measurements(robot, configs, true_e, true_angles, noise_std=0.5e-3, environment=gravity, seed=5)
    holdout = tuple(k for i, k in enumerate(configs) if i % 5 == 4)
    print(f"\n## Calibration: {len(configs)} configurations ({len(holdout)} held out), true E = {true_e / 1e9:g} GPa, "
          f"rotation (1, -2, 3) deg, 0.5 mm noise, start E = {robot.youngs_modulus / 1e9:g} GPa\n")
    rows = []
    results = {}
    for method in ("gauss_newton", "ipopt") if formulations else ("gauss_newton",):
        start = time.perf_counter()
        result = calibrate(robot, configs, data, holdout=holdout, environment=gravity, groups=groups, method=method)
        results[method] = result
        rows.append([method, result.success, f"{result.youngs_modulus / 1e9:.4f}",
                     f"{(result.youngs_modulus / true_e - 1) * 100:+.3f}",
                     ", ".join(f"{v:+.4f}" for v in np.degrees(result.angles - true_angles)),
                     f"{result.train_rms_m * MM:.3f}",
                     f"{result.test_rms_m * MM:.3f}", result.fit.iterations, f"{result.fit.build_time_s:.1f}",
                     f"{result.fit.solve_time_s:.2f}",
                     f"{time.perf_counter() - start:.1f}"])
    print(table(["method", "success", "E [GPa]", "E error [%]", "angle errors [deg]", "train RMS [mm]",
                 "held-out RMS [mm]", "iterations",
                 "build [s]", "fit solve [s]", "total [s]"], rows))
    print("\nHeld-out errors, % of L (seed Table I layout):\n")
    print(results["gauss_newton"].table_markdown())


def bench_formulations() -> None:
    robot = seed_robot(lock_disks=(0, 4, 8, 12, 16), disk_mass=0.0)
    tau = robot.ninety_degree_tension()
    d = 8
    target = target_from_sequence(robot, [Step((0,), (tau, 0.0, 0.0)), Step((0, d), (0.0, 2 * tau, 2 * tau))])
    start = [Step((16,), (0.0, 2 * tau, 2 * tau)), Step((d, 16), (tau, 0.0, 0.0))]
    print("\n## CMI phase formulations (d = 8, highest CMI within 0.5 mm)\n")
    rows = []
    # ("solve", "exact") is left out: third derivatives through the symbolic solve took 120 s to build and, with the
    # other solvers of this process alive, exhausted 22 GB of memory here.
    for form, hessian in (("solve", "limited-memory"), ("lifted", "limited-memory"), ("lifted", "exact")):
        options = InverseOptions(compliance_form=form, compliance_hessian=hessian)
        spec = nlp_spec(robot, ModelOptions(), (((16,), (d, 16)),), compliance=True, compliance_form=form)
        nlp = build_sequence_nlp(spec)
        result = find_same_shape(robot, target, start, cmi_objective="max", shape_tolerance=0.5e-3, options=options)
        phase = result.phases[-1]
        rows.append([form, hessian, nlp.n_w, nlp.constraints.size, result.success, f"{result.cmi:.6f}",
                     phase.iterations,
                     f"{phase.build_time_s:.1f}", f"{phase.solve_time_s:.2f}"])
    print(table(["compliance form", "Hessian", "unknowns", "constraints", "success", "CMI [m/N]", "iterations",
                 "build [s]", "solve [s]"], rows))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", default="results/bench_inverse", help="directory for the landscape PNGs")
    parser.add_argument("--quick", action="store_true", help="skip the CMI phases (planning by effort only)")
    parser.add_argument("--formulations", action="store_true",
                        help="also exact-Hessian CMI phases and full-space calibration (minutes)")
    args = parser.parse_args()
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    print(f"machine: {platform.machine()}, {os.cpu_count()} cores, Python {platform.python_version()}, casadi "
          f"{ca.__version__}; "
          f"date {time.strftime('%Y-%m-%d')}")
    total = time.perf_counter()
    bench_same_shape(seed_robot(lock_disks=(0, 4, 8, 12, 16), disk_mass=0.0), args.quick)
    bench_plan(args.quick)
    bench_placement(out)
    bench_calibration(args.formulations)
    if args.formulations:
        bench_formulations()
    print(f"\ntotal {time.perf_counter() - total:.0f} s")


if __name__ == "__main__":
    main()
