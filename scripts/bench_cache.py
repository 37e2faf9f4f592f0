"""Build-cache entries of model cores: size on disk, save time and load time (docs/benchmarks.md).

Run: python scripts/bench_cache.py [--n 16] [--portions 0 1 2] [--rod-length chords exact] [--repeats 5]

For each case the core is built once (not timed), saved through ``FunctionStore`` into a fresh ``DiskCache``
(timed: serialisation, compression if any, checksums, manifest), and loaded back ``--repeats`` times (timed:
manifest and checksum verification, reading, decompression, deserialisation; the median). It uses only the
store's public interface, so the same script measures an older checkout (``PYTHONPATH=<checkout>``).
``--uncompressed`` also times, interleaved with the store's load, the previous layout through the same
``DiskCache``: ``Function.save`` files, then verification and ``Function.load`` (``uncompressed`` columns).
Robot: the seed geometry with ``n`` disks (``tdcr_nlp.model.problem.geometry_key``), default model options.
"""

from __future__ import annotations

import argparse
import os
import platform
import statistics
import tempfile
import time
from pathlib import Path

import casadi as ca

from tdcr_nlp.model.problem import ModelOptions, build_core_uncached, function_names, geometry_key
from tdcr_nlp.robot import seed_robot
from tdcr_nlp.solve.disk_cache import DiskCache, FunctionStore


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--n", type=int, nargs="+", default=[16])
    parser.add_argument("--portions", type=int, nargs="+", default=[0, 1, 2])
    parser.add_argument("--rod-length", nargs="+", default=["chords"])
    parser.add_argument("--locking", default="internal_moment")
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--uncompressed", action="store_true", help="also time the uncompressed layout")
    args = parser.parse_args()
    print(f"# bench_cache: {platform.machine()}, {os.cpu_count()} cores, casadi {ca.__version__}, "
          f"{time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())}, load average {os.getloadavg()[0]:.2f}")
    extra = " uncompressed entry [MB] | save [s] | load [s] |" if args.uncompressed else ""
    print(f"| n | rod_length | locking | portions | entry [MB] | save [s] | load [s] |{extra}\n"
          f"|---|---|---|---|---|---|---|{'---|---|---|' if args.uncompressed else ''}")
    for n in args.n:
        robot = geometry_key(seed_robot(n_disks=n, lock_disks=(0, n // 2, n)))
        for rod_length in args.rod_length:
            options = (ModelOptions(locking=args.locking) if rod_length == "chords"
                       else ModelOptions(locking=args.locking, rod_length=rod_length))
            for portions in args.portions:
                core = build_core_uncached(robot, options, portions)
                names = function_names(robot, options)
                with tempfile.TemporaryDirectory() as folder:
                    store = FunctionStore(DiskCache(folder))
                    start = time.perf_counter()
                    store.save(robot, options, portions, {name: core.functions[name] for name in names})
                    save = time.perf_counter() - start
                    size = sum(p.stat().st_size for p in Path(folder).rglob("*") if p.is_file())
                    cache, files = DiskCache(Path(folder) / "plain"), tuple(f"{name}.casadi" for name in names)
                    if args.uncompressed:
                        start = time.perf_counter()
                        cache.store("functions", "plain", lambda entry, core=core, names=names: [
                            core.functions[name].save(str(entry / f"{name}.casadi")) for name in names])
                        plain_save = time.perf_counter() - start
                        plain_size = sum(p.stat().st_size for p in Path(folder, "plain").rglob("*") if p.is_file())
                    loads, plain_loads = [], []
                    for _ in range(args.repeats):
                        start = time.perf_counter()
                        functions = store.load(robot, options, portions, names)
                        loads.append(time.perf_counter() - start)
                        assert functions is not None and set(functions) == set(names)
                        if args.uncompressed:
                            start = time.perf_counter()
                            entry = cache.lookup("functions", "plain", files)
                            assert entry is not None
                            for name in files:
                                ca.Function.load(str(entry / name))
                            plain_loads.append(time.perf_counter() - start)
                plain = (f" {plain_size / 1e6:.2f} | {plain_save:.2f} | {statistics.median(plain_loads):.3f} |"
                         if args.uncompressed else "")
                print(f"| {n} | {rod_length} | {args.locking} | {portions} | {size / 1e6:.2f} | {save:.2f} | "
                      f"{statistics.median(loads):.3f} |{plain}", flush=True)


if __name__ == "__main__":
    main()
