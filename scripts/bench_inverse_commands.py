"""Whole-process time of the inverse commands against issue 11's targets (warm build cache):
``same-shape`` at most 1 s, ``plan`` at most 2 s, ``calibrate`` at most 2 s.

    python scripts/bench_inverse_commands.py [--repeats 3] [--commands same-shape plan calibrate]
        [--warm-up] [--compare-to DIR]

Each run is ``python -m tdcr_nlp CMD configs/inverse/X.yaml --out DIR --quiet`` in a fresh process, with the
build cache of ``$TDCR_NLP_CACHE`` (or ``~/.cache/tdcr_nlp``); ``--warm-up`` runs each command once first, so
the cache is warm. Printed per command: the median wall time, the CPU time of the process and its workers
(user + system, from ``getrusage(RUSAGE_CHILDREN)``), the load average before and after (the machine may be
shared: CPU time is the steadier figure), and met / not met against the target. With ``--compare-to DIR``
(folders ``DIR/<command>/result.json`` from an earlier run) it also reports the largest difference of any
number in ``result.json`` (timings aside). Figures go in docs/benchmarks.md.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
COMMANDS = {
    "same-shape": ("configs/inverse/same_shape_vi_b.yaml", 1.0),
    "plan": ("configs/inverse/plan_tip.yaml", 2.0),
    "calibrate": ("configs/inverse/calibrate_synthetic.yaml", 2.0),
}


def _numbers(a, b, path=""):
    """Yield ``(path, |a - b|, relative difference)`` of every number of two result documents (timings aside:
    ``*time_s*`` and ``elapsed_s``);
    a structural difference yields ``(path, inf, inf)``."""
    if isinstance(a, dict) and isinstance(b, dict):
        if set(a) != set(b):
            yield path, math.inf, math.inf
        for key in a.keys() & b.keys():
            if "time_s" not in key and key != "elapsed_s":  # timings
                yield from _numbers(a[key], b[key], f"{path}.{key}")
    elif isinstance(a, list) and isinstance(b, list):
        if len(a) != len(b):
            yield path, math.inf, math.inf
        for i, (x, y) in enumerate(zip(a, b, strict=False)):  # a length difference is reported above
            yield from _numbers(x, y, f"{path}[{i}]")
    elif isinstance(a, bool) or isinstance(b, bool) or isinstance(a, str) or a is None:
        if a != b:
            yield path, math.inf, math.inf
    elif isinstance(a, (int, float)) and isinstance(b, (int, float)):
        if not (math.isnan(a) and math.isnan(b)) and a != b:
            diff = abs(a - b)
            yield path, diff, diff / max(abs(a), abs(b))
    elif a != b:
        yield path, math.inf, math.inf


def run_once(command: str, config: str, out: Path) -> tuple[float, float, int]:
    """Wall time [s], CPU time [s] (user + system of the process and its workers) and exit code of one run."""
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    start = time.perf_counter()
    proc = subprocess.run([sys.executable, "-m", "tdcr_nlp", command, config, "--out", str(out), "--quiet"],
                          cwd=ROOT, capture_output=True, text=True,
                          env={**os.environ, "PYTHONPATH": str(ROOT), "OPENBLAS_NUM_THREADS": "1"})
    wall = time.perf_counter() - start
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    if proc.returncode not in (0, 1):
        print(proc.stderr[-2000:], file=sys.stderr)
    return wall, cpu, proc.returncode


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--commands", nargs="+", default=list(COMMANDS), choices=list(COMMANDS))
    parser.add_argument("--warm-up", action="store_true", help="run each command once first (warms the cache)")
    parser.add_argument("--compare-to", default=None, help="folder with <command>/result.json of an earlier run")
    parser.add_argument("--out", default=None, help="where the runs write (default: a temporary folder)")
    args = parser.parse_args()
    folder = Path(args.out or tempfile.mkdtemp(prefix="bench_inverse_commands_"))
    print(f"machine: {os.cpu_count()} cores, Python {sys.version.split()[0]}; "
          f"{time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())}; outputs in {folder}")
    print("| command | wall median [s] (runs) | CPU median [s] | target | met | load before -> after | answers |")
    print("|---|---|---|---|---|---|---|")
    for command in args.commands:
        config, target = COMMANDS[command]
        out = folder / command
        if args.warm_up:
            run_once(command, config, out)
        load_before = os.getloadavg()[0]
        walls, cpus, codes = [], [], set()
        for _ in range(args.repeats):
            wall, cpu, code = run_once(command, config, out)
            walls.append(wall)
            cpus.append(cpu)
            codes.add(code)
        load_after = os.getloadavg()[0]
        wall, cpu = statistics.median(walls), statistics.median(cpus)
        answers = "-"
        if args.compare_to:
            reference = json.loads((Path(args.compare_to) / command / "result.json").read_text())
            found = json.loads((out / "result.json").read_text())
            diffs = list(_numbers(reference, found))
            worst_abs = max((d[1] for d in diffs), default=0.0)
            worst_rel = max((d[2] for d in diffs), default=0.0)
            answers = "identical" if not diffs else f"max abs {worst_abs:.2g}, max rel {worst_rel:.2g}"
        runs = ", ".join(f"{w:.1f}" for w in walls)
        print(f"| `{command}` | {wall:.2f} ({runs}) | {cpu:.2f} | <= {target:g} s | "
              f"{'met' if wall <= target else 'not met'} | {load_before:.2f} -> {load_after:.2f} | {answers} |"
              + ("" if codes <= {0} else f" exit {sorted(codes)}"))


if __name__ == "__main__":
    main()
