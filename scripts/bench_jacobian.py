"""The structured residual Jacobian against the dense ``ca.jacobian(r, x)``, n = 16 .. 128 (docs/benchmarks.md).

Prints, per disk count and Jacobian form: first build time, instruction counts (the Function and every
sub-Function it calls, each counted once), the on-disk size of every cached Function (the cache entry; in
brackets zlib-compressed) and its load time, and the median evaluation time of ``residual`` and ``residual_jacobian`` in
the CasADi VM and compiled
(``ca.CodeGenerator`` + gcc -O1, as tdcr_nlp.solve.compiled). Robot: the seed geometry with n disks, locks
(0, n/2, n) engaged (two portions, internal_moment), friction 0.1 and gravity: the largest graph the runner uses.

    python scripts/bench_jacobian.py [--n 16 32 64 128] [--dense-max 64] [--compiled-max 32] [--rod-length exact]
"""

from __future__ import annotations

import argparse
import os
import platform
import statistics
import subprocess
import sys
import tempfile
import time
import zlib
from pathlib import Path

import casadi as ca
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from tdcr_nlp.model.problem import (  # noqa: E402
    FUNCTION_NAMES, ROD_LENGTHS, ModelOptions, build_core_uncached, dense_reference_core, geometry_key,
)
from tdcr_nlp.model.jacobian import total_instructions  # noqa: E402
from tdcr_nlp.robot import seed_robot  # noqa: E402


def median_time(function: ca.Function, args: list, repeats: int) -> float:
    """Median wall time [us] of one call through a FunctionBuffer (no Python conversion overhead)."""
    buffer, trigger = function.buffer()
    values = [np.asarray(a, dtype=float) for a in args]
    for i, v in enumerate(values):
        buffer.set_arg(i, memoryview(v))
    outputs = [np.zeros(function.nnz_out(i)) for i in range(function.n_out())]
    for i, o in enumerate(outputs):
        buffer.set_res(i, memoryview(o))
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        trigger()
        times.append(time.perf_counter() - start)
    return 1e6 * statistics.median(times)


def compiled(function: ca.Function, folder: str) -> tuple[ca.Function, float]:
    """``function`` as generated C compiled with gcc -O1 (and the compile time [s])."""
    start = time.perf_counter()
    name = function.name()
    generator = ca.CodeGenerator(f"{name}.c")
    generator.add(function)
    generator.generate(folder + os.sep)
    library = os.path.join(folder, f"{name}.so")
    subprocess.run(["gcc", "-O1", "-fPIC", "-shared", os.path.join(folder, f"{name}.c"), "-o", library], check=True)
    return ca.external(name, library), time.perf_counter() - start


def state(core, robot, seed: int = 1) -> tuple[np.ndarray, np.ndarray]:
    """A bent locked state with friction and gravity."""
    rng = np.random.default_rng(seed)
    x = rng.uniform(-3.0, 3.0, core.n_x)
    blocks = core.parameter_blocks
    p = np.zeros(blocks.size)
    p[blocks.slices["tensions"]] = [2.0, 0.5, 0.5]
    p[blocks.slices["friction_direction"]] = 1.0
    p[blocks.slices["friction_coefficient"]] = 0.1
    p[blocks.slices["gravity"]] = [0.0, 0.0, -9.81]
    p[blocks.slices["disk_masses"]] = 2e-4
    p[blocks.slices["youngs_modulus"]] = robot.youngs_modulus
    n = robot.n_disks
    masks = np.zeros((2, n))
    masks[0, : n // 2], masks[1, n // 2:] = 1.0, 1.0
    p[blocks.slices["portion_masks"]] = masks.ravel()
    clamped = np.zeros(n + 1)
    clamped[[0, n // 2, n]] = 1.0
    p[blocks.slices["clamped"]] = clamped
    p[blocks.slices["locked_lengths"]] = robot.length / 2
    return x, p


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--n", type=int, nargs="+", default=[16, 32, 64, 128])
    parser.add_argument("--dense-max", type=int, default=64, help="largest n for the dense reference")
    parser.add_argument("--compiled-max", type=int, default=32, help="largest n compiled (structured)")
    parser.add_argument("--repeats", type=int, default=200)
    parser.add_argument("--rod-length", choices=ROD_LENGTHS, default="chords", help="model.rod_length")
    args = parser.parse_args()
    print(f"# bench_jacobian: {platform.node()} {platform.processor() or platform.machine()}, "
          f"{os.cpu_count()} cores, casadi {ca.__version__}, {time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())}, "
          f"rod_length {args.rod_length}")
    print("| n | n_x | Jacobian | first build s | instructions J (r) | cache entry MB (zlib) | load s | "
          "VM r / J us | compiled r / J us (compile s) |")
    print("|---|---|---|---|---|---|---|---|---|")
    options = ModelOptions(rod_length=args.rod_length)
    rows = {}
    for n in args.n:
        robot = seed_robot(n_disks=n, lock_disks=(0, n // 2, n), friction_coefficient=0.1)
        key = geometry_key(robot)
        for form in ("structured", "dense"):
            if form == "dense" and n > args.dense_max:
                continue
            start = time.perf_counter()
            build_core = build_core_uncached if form == "structured" else dense_reference_core
            core = build_core(key, options, 2)
            build = time.perf_counter() - start
            jac, res = core.functions["residual_jacobian"], core.functions["residual"]
            size = packed = 0
            with tempfile.TemporaryDirectory() as folder:
                for name in FUNCTION_NAMES:
                    core.functions[name].save(os.path.join(folder, name + ".casadi"))
                    data = Path(folder, name + ".casadi").read_bytes()
                    size, packed = size + len(data), packed + len(zlib.compress(data, 6))
                start = time.perf_counter()
                for name in FUNCTION_NAMES:
                    ca.Function.load(os.path.join(folder, name + ".casadi"))
                load = time.perf_counter() - start
            x, p = state(core, robot)
            vm = (median_time(res, [x, p], args.repeats), median_time(jac, [x, p], args.repeats))
            comp = "-"
            if n <= args.compiled_max and (form == "structured" or n == args.n[0]):
                with tempfile.TemporaryDirectory() as folder:
                    cres, _ = compiled(res, folder)
                    cjac, seconds = compiled(jac, folder)
                    comp = (f"{median_time(cres, [x, p], args.repeats):.0f} / "
                            f"{median_time(cjac, [x, p], args.repeats):.0f} ({seconds:.0f})")
                    if form == "structured":
                        diff = np.max(np.abs(cjac(x, p)[0].full() - jac(x, p)[0].full()))
                        assert diff <= 1e-9 * np.max(np.abs(jac(x, p)[0].full())), diff
            rows[(n, form)] = jac(x, p)[0].full()
            print(f"| {n} | {core.n_x} | {form} | {build:.2f} | {total_instructions(jac)} ({res.n_instructions()}) | "
                  f"{size / 1e6:.1f} ({packed / 1e6:.1f}) | {load:.3f} | {vm[0]:.0f} / {vm[1]:.0f} | {comp} |",
                  flush=True)
        if (n, "dense") in rows:
            a, b = rows[(n, "structured")], rows[(n, "dense")]
            print(f"|   | | max rel. difference structured vs dense | {np.max(np.abs(a - b)) / np.max(np.abs(b)):.1e} "
                  "| | | | | |")


if __name__ == "__main__":
    main()
