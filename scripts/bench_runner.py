"""The speed targets of the runner, each printed with its measured figure and whether it is met.

Run: python scripts/bench_runner.py [--compiled] [--repeats 40] [--skip-scaling] [--rod-length exact] [--warm-only]

Figures are medians of ``solve_time_s`` as the runner reports it in result.json (stability included), and of
``time.thread_time`` (CPU time of the calling thread: less sensitive to other processes on a shared machine).
Ratios are measured in the same run. Targets (docs/benchmarks.md):

* seed robot, warm small-change step (rod_axial, gravity, locks {0, 8}, tensions nudged by up to 0.5 %):
  at most 50 us;
* tdcr-modeling's robot (its c++/main.cpp: 2 x 0.2 m, 10 + 10 disks, E = 54 GPa), 20-step ramp
  q_k = k/20 (4, 0, 0, 0, 2, 0) N: at most 40 us per step; a cold step from rest at most 0.3 ms; the tip of its
  C++ PCC model (0.127542, 0.143276, 0.336556) m to 1e-6 m;
* warm step at n = 128 at most 8x the n = 16 one; first build at n = 128 at most 2 s, cached at most 0.2 s;
  a cache entry of the seed robot at most 2 MB;
* the Fig. 7 study after build (60 two-step sequences and the unlocked C-shape, one formulation, compliance
  included): at most 50 ms;
* one exact compliance matrix: at most one warm runner step;
* ``tdcr-nlp solve configs/paper_case1.yaml`` as a whole process with a warm cache, figures included: 0.6 s.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import platform
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import casadi as ca
import numpy as np

from tdcr_nlp.analysis.compliance import compliance
from tdcr_nlp.analysis.sequence import SequenceRunner
from tdcr_nlp.analysis.studies import lock_position_study
from tdcr_nlp.loading import Environment, Step
from tdcr_nlp.model.problem import ModelOptions, build_core, build_statics_problem, geometry_key
from tdcr_nlp.solve.disk_cache import core_key, set_build_cache
from tdcr_nlp.solve.store_beside import wait_for_stores
from tdcr_nlp.robot import Robot, Tendon, seed_robot
from tdcr_nlp.solve.backends import SolverOptions
from tdcr_nlp.solve.compiled import compiler_status, wait_for_background_compiles
from tdcr_nlp.solve.engine import evaluator

GRAVITY = (0.0, 0.0, -9.81)
CPP_TIP = np.array([0.127542, 0.143276, 0.336556])
ROOT = Path(__file__).resolve().parents[1]
rows: list[tuple[str, str, str, bool]] = []


def report(target: str, measured: str, goal: str, met: bool) -> None:
    rows.append((target, measured, goal, met))
    print(f"| {target} | {measured} | {goal} | {'met' if met else 'NOT met'} |", flush=True)


def tdcr_modeling_robot() -> Robot:
    """tdcr-modeling's main.cpp robot: 0.2 + 0.2 m, 10 + 10 disks, pitch radius 10 mm, backbone 1.4 mm,
    E = 54 GPa (G = E / 2.6, i.e. nu = 0.3), tendons at 90, -30, 210 degrees per segment; no rods, no masses."""
    angles = [math.radians(a) for a in (90.0, -30.0, 210.0)]
    tendons = tuple(Tendon(a, 10e-3, 10) for a in angles) + tuple(Tendon(a, 10e-3, 20) for a in angles)
    return Robot(length=0.4, n_disks=20, backbone_diameter=1.4e-3, youngs_modulus=54e9, poisson_ratio=0.3,
                 tendons=tendons)


def warm_steps(robot: Robot, solver: SolverOptions, repeats: int,
               rod_length: str = "chords") -> tuple[float, float, SequenceRunner, object]:
    """Median reported and CPU time [s] of warm small-change steps (rod_axial, gravity, locks {0, n/2})."""
    environment = Environment(GRAVITY)
    runner = SequenceRunner(robot, ModelOptions(locking="rod_axial", rod_length=rod_length), solver)
    middle = robot.n_disks // 2
    base = np.array([0.49, 2.45, 0.49])
    previous = runner.run([Step((0,), (2.94, 0.49, 0.49)), Step((0, middle), tuple(base))], environment).final
    assert previous.success, previous.message
    reported, cpu = [], []
    for k in range(repeats):
        tensions = base * (1.0 + 0.001 * ((k % 10) - 5))
        start = time.thread_time()
        previous = runner.step(previous, Step((0, middle), tuple(tensions)), 3, environment, first=False)
        cpu.append(time.thread_time() - start)
        reported.append(previous.solve_time_s)
        assert previous.success, previous.message
    return statistics.median(reported), statistics.median(cpu), runner, previous


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--compiled", action="store_true", help="solver.compiled: true")
    parser.add_argument("--repeats", type=int, default=40)
    parser.add_argument("--skip-scaling", action="store_true", help="leave out the n = 128 rows (slow builds)")
    parser.add_argument("--rod-length", choices=("chords", "exact"), default="chords",
                        help="model.rod_length of the seed robot's warm step")
    parser.add_argument("--warm-only", action="store_true", help="only the seed robot's warm step and compliance")
    args = parser.parse_args()
    solver = SolverOptions(compiled=args.compiled)
    print(f"machine: {platform.machine()}, {os.cpu_count()} cores, Python {platform.python_version()}, casadi "
          f"{ca.__version__}, {compiler_status() if args.compiled else 'CasADi virtual machine'}; "
          f"{time.strftime('%Y-%m-%d %H:%M')}\n")
    print("| target | measured | goal | |\n|---|---|---|---|")

    # ---- seed robot warm step
    seed = seed_robot(lock_disks=(0, 8, 16))
    warm, warm_cpu, runner, last = warm_steps(seed, solver, args.repeats, args.rod_length)
    report(f"seed robot warm small-change step (rod_length {args.rod_length}), median solve_time_s",
           f"{warm * 1e6:.0f} us (CPU {warm_cpu * 1e6:.0f} us)",
           "<= 50 us", warm <= 50e-6)

    # ---- compliance against a warm step
    compliance(last, solver.compiled)
    samples = []
    for _ in range(args.repeats):
        start = time.perf_counter()
        compliance(last, solver.compiled)
        samples.append(time.perf_counter() - start)
    one = statistics.median(samples)
    report("one exact 6x6 compliance / one warm step", f"{one * 1e6:.0f} us / {warm * 1e6:.0f} us = {one / warm:.2f}",
           "<= 1", one <= warm)
    if args.warm_only:
        return

    # ---- tdcr-modeling robot
    robot = tdcr_modeling_robot()
    q = np.array([4.0, 0.0, 0.0, 0.0, 2.0, 0.0])
    ramp_runner = SequenceRunner(robot, ModelOptions(), solver)
    ramp_runner.run([Step((), tuple(q / 20))])  # build
    ramp = ramp_runner.run([Step((), tuple(q * k / 20)) for k in range(1, 21)])
    per_step = statistics.median(s.solve_time_s for s in ramp.steps)
    report("tdcr-modeling robot, 20-step ramp, median per step", f"{per_step * 1e6:.0f} us (C++ 4.05 ms: "
           f"{4.05e-3 / per_step:.0f}x)", "<= 40 us (100x)", per_step <= 40e-6)
    tip_error = float(np.max(np.abs(ramp.final.tip_position - CPP_TIP)))
    report("tdcr-modeling robot tip vs its C++ PCC", f"{tip_error:.1e} m", "<= 1e-6 m", tip_error <= 1e-6)
    cold = statistics.median(ramp_runner.run([Step((), tuple(q))]).steps[0].solve_time_s for _ in range(5))
    report("tdcr-modeling robot, cold step from rest", f"{cold * 1e3:.2f} ms (C++ 6.2 ms: {6.2e-3 / cold:.0f}x)",
           "<= 0.3 ms (20x)", cold <= 0.3e-3)

    # ---- Fig. 7 study after build
    kwargs = dict(lockings=("internal_moment",), shapes=("C", "S"), configurations=(1, 2), solver=solver)
    lock_position_study(seed_robot(), **kwargs)
    start = time.perf_counter()
    study_rows = lock_position_study(seed_robot(), **kwargs)
    elapsed = time.perf_counter() - start
    report(f"Fig. 7 study after build ({len(study_rows) - 1} sequences + C-shape, compliance)",
           f"{elapsed * 1e3:.0f} ms",
           "<= 50 ms", elapsed <= 50e-3)

    # ---- scaling and builds
    if not args.skip_scaling:
        big = seed_robot(n_disks=128, lock_disks=(0, 64, 128), disk_mass=0.2e-3 * 16 / 128)
        with tempfile.TemporaryDirectory() as cache:
            set_build_cache(cache)
            start = time.perf_counter()
            build_core(geometry_key(big), ModelOptions(), 0)
            first = time.perf_counter() - start  # its entries are written beside (STORE_BESIDE_DISKS)
            start = time.perf_counter()
            wait_for_stores()
            stored_beside = time.perf_counter() - start
            build_core.cache_clear()
            build_statics_problem.cache_clear()
            start = time.perf_counter()
            # what the runner counts as a cached build: the core, and the Functions its VM evaluation loads
            # (a stored core deserialises each on first use)
            evaluator(build_statics_problem(geometry_key(big), ModelOptions(), ()), False)
            cached = time.perf_counter() - start
            build_core(geometry_key(seed), ModelOptions(), 1)
            seed_key = core_key(geometry_key(seed), ModelOptions(), 1)
            sizes = {entry.name: sum(f.stat().st_size for f in entry.rglob("*") if f.is_file())
                     for entry in Path(cache).rglob(seed_key + "*") if entry.is_dir()}
            set_build_cache(None)
        report("first build at n = 128 (unlocked core)",
               f"{first:.2f} s (its entries written beside: {stored_beside:.2f} s more)", "<= 2 s", first <= 2.0)
        report("cached build at n = 128 (the core and the Functions the VM runner loads)", f"{cached:.2f} s",
               "<= 0.2 s", cached <= 0.2)
        entry = max(sizes.values()) if sizes else float("nan")
        report("seed-robot cache entry (one locked portion)", f"{entry / 1e6:.1f} MB", "<= 2 MB", entry <= 2e6)
        warm_big, _, _, _ = warm_steps(big, solver, max(5, args.repeats // 8))
        report("warm step n = 128 / n = 16", f"{warm_big * 1e3:.2f} ms / {warm * 1e3:.2f} ms = {warm_big / warm:.1f}",
               "<= 8", warm_big <= 8 * warm)

    # ---- whole process
    with tempfile.TemporaryDirectory() as out:
        command = [sys.executable, "-m", "tdcr_nlp", "solve", str(ROOT / "configs/paper_case1.yaml"), "--out", out,
                   "--quiet"]
        env = dict(os.environ, PYTHONPATH=str(ROOT))
        subprocess.run(command, check=True, env=env)  # warm the cache (and start compiling its libraries)
        waited = wait_for_background_compiles()
        subprocess.run(command, check=True, env=env)
        samples = []
        for _ in range(5):
            start = time.perf_counter()
            subprocess.run(command, check=True, env=env)
            samples.append(time.perf_counter() - start)
        evaluation = json.loads((Path(out) / "result.json").read_text())["settings"]["solver"]["evaluation"]
    whole = statistics.median(samples)
    report("`tdcr-nlp solve configs/paper_case1.yaml`, warm cache, figures",
           f"{whole:.2f} s (median of 5, min {min(samples):.2f} s; {evaluation}; waited {waited:.0f} s for the "
           "background compile)", "<= 0.6 s", whole <= 0.6)
    print(f"\n{sum(r[3] for r in rows)} of {len(rows)} targets met")


if __name__ == "__main__":
    main()
