"""Whole-process time of the inverse commands against issue 11's targets (warm build cache):
``same-shape`` at most 1 s, ``plan`` at most 2 s, ``calibrate`` at most 2 s.

    python scripts/bench_inverse_commands.py [--repeats 3] [--commands same-shape plan calibrate]
        [--warm-up] [--compare-to DIR] [--baseline CHECKOUT [--baseline-cache DIR]] [--page-time]

Each run is ``python -m tdcr_nlp CMD configs/inverse/X.yaml --out DIR --quiet`` in a fresh process, with the
build cache of ``$TDCR_NLP_CACHE`` (or ``~/.cache/tdcr_nlp``); ``--warm-up`` runs each command once first, so
the cache is warm. Printed per command: the median wall time, the CPU time of the process and its workers
(user + system, from ``getrusage(RUSAGE_CHILDREN)``), the load average before and after (the machine may be
shared: CPU time is the steadier figure), and met / not met against the target. With ``--compare-to DIR``
(folders ``DIR/<command>/result.json`` from an earlier run) it also reports the largest difference of any
number in ``result.json`` (timings aside). With ``--baseline CHECKOUT`` (e.g. an exported main) every command
also runs from that checkout (``PYTHONPATH=CHECKOUT``, its build cache ``--baseline-cache``, default the same),
alternating with this one (ABBA), and its answers are compared with this checkout's: on a shared machine the
load drifts less between alternating runs than between two separate series. ``--page-time`` adds, per command
and checkout, one run in one process that times importing ``tdcr_nlp.inverse_report`` (after what the command
imports before its page) and the page function (``result.html``), wall and CPU. Figures go in docs/benchmarks.md.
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

from tdcr_nlp.solve.compiled import wait_for_background_compiles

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


def _environment(root: Path, cache: str | None) -> dict:
    return {**os.environ, "PYTHONPATH": str(root), "OPENBLAS_NUM_THREADS": "1",
            **({"TDCR_NLP_CACHE": cache} if cache else {})}


def run_once(command: str, config: str, out: Path, root: Path = ROOT,
             cache: str | None = None) -> tuple[float, float, int]:
    """Wall time [s], CPU time [s] (user + system of the process and its workers) and exit code of one run from
    the checkout ``root`` (build cache ``cache``, default ``$TDCR_NLP_CACHE``)."""
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    start = time.perf_counter()
    proc = subprocess.run([sys.executable, "-m", "tdcr_nlp", command, config, "--out", str(out), "--quiet"],
                          cwd=root, capture_output=True, text=True, env=_environment(root, cache))
    wall = time.perf_counter() - start
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    if proc.returncode not in (0, 1):
        print(proc.stderr[-2000:], file=sys.stderr)
    return wall, cpu, proc.returncode


PAGE_TIME = """
import json, sys, time
command, config, out = sys.argv[1:4]
from tdcr_nlp.cli import main
import tdcr_nlp.inverse_config  # what the command imports before its page
wall, cpu = time.perf_counter(), time.process_time()
import tdcr_nlp.inverse_report as report
found = {"import": [time.perf_counter() - wall, time.process_time() - cpu], "page": [0.0, 0.0]}
def timed(function):
    def run(*args, **kwargs):
        wall, cpu = time.perf_counter(), time.process_time()
        page = function(*args, **kwargs)
        found["page"][0] += time.perf_counter() - wall
        found["page"][1] += time.process_time() - cpu
        return page
    return run
for name in ("sequence_page", "ranked_page", "placement_page", "calibration_page"):  # what the commands call
    setattr(report, name, timed(getattr(report, name)))
code = main([command, config, "--out", out, "--quiet"])
found["plotting imported"] = sorted({"plotly", "matplotlib"} & set(sys.modules))
print(json.dumps(found))
"""


def page_time(command: str, config: str, out: Path, root: Path = ROOT, cache: str | None = None) -> dict:
    """``{"import": [wall, cpu], "page": [wall, cpu], "plotting imported": [...]}`` [s] of one run in one process:
    importing ``tdcr_nlp.inverse_report`` and writing the page (:data:`PAGE_TIME`)."""
    proc = subprocess.run([sys.executable, "-c", PAGE_TIME, command, config, str(out)], cwd=root, capture_output=True,
                          text=True, env=_environment(root, cache))
    if proc.returncode != 0:
        print(proc.stderr[-2000:], file=sys.stderr)
        return {}
    return json.loads(proc.stdout.splitlines()[-1])


def _answers(reference: dict, found: dict) -> str:
    """"identical", or the largest absolute and relative difference of two result documents (the file paths
    ``scenario`` and ``source`` compared by file name: they name the checkout)."""
    reference, found = dict(reference), dict(found)
    for key in ("scenario", "source"):
        if isinstance(reference.get(key), str) and isinstance(found.get(key), str) \
                and Path(reference[key]).name == Path(found[key]).name:
            reference.pop(key)
            found.pop(key)
    diffs = list(_numbers(reference, found))
    if not diffs:
        return "identical"
    return f"max abs {max(d[1] for d in diffs):.2g}, max rel {max(d[2] for d in diffs):.2g}"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--commands", nargs="+", default=list(COMMANDS), choices=list(COMMANDS))
    parser.add_argument("--warm-up", action="store_true", help="run each command once first (warms the cache)")
    parser.add_argument("--compare-to", default=None, help="folder with <command>/result.json of an earlier run")
    parser.add_argument("--out", default=None, help="where the runs write (default: a temporary folder)")
    parser.add_argument("--baseline", type=Path, default=None, help="another checkout, run alternating with this one")
    parser.add_argument("--baseline-cache", default=None, help="the baseline's build cache (default: the same)")
    parser.add_argument("--page-time", action="store_true", help="also time result.html in one process")
    args = parser.parse_args()
    folder = Path(args.out or tempfile.mkdtemp(prefix="bench_inverse_commands_"))
    checkouts = {"": (ROOT, None)}
    if args.baseline:
        checkouts["baseline"] = (args.baseline.resolve(), args.baseline_cache)
    print(f"machine: {os.cpu_count()} cores, Python {sys.version.split()[0]}; "
          f"{time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())}; outputs in {folder}"
          + (f"; baseline {checkouts['baseline'][0]}, alternating" if args.baseline else ""))
    print("| command | wall median [s] (runs) | CPU median [s] | target | met | load before -> after | answers |")
    print("|---|---|---|---|---|---|---|")
    pages = []
    for command in args.commands:
        config, target = COMMANDS[command]
        outs = {name: folder / (f"{name}-{command}" if name else command) for name in checkouts}
        if args.warm_up:
            for name, (root, cache) in checkouts.items():
                run_once(command, config, outs[name], root, cache)
                waited = wait_for_background_compiles(root=Path(cache) if cache else None)
                if waited > 1.0:
                    print(f"({command}: waited {waited:.0f} s for the background compile of its warm-up run)",
                          flush=True)
        load_before = os.getloadavg()[0]
        walls = {name: [] for name in checkouts}
        cpus = {name: [] for name in checkouts}
        codes = {name: set() for name in checkouts}
        for repeat in range(args.repeats):
            order = list(checkouts) if repeat % 2 == 0 else list(reversed(checkouts))  # ABBA
            for name in order:
                root, cache = checkouts[name]
                wall, cpu, code = run_once(command, config, outs[name], root, cache)
                walls[name].append(wall)
                cpus[name].append(cpu)
                codes[name].add(code)
        load_after = os.getloadavg()[0]
        for name in checkouts:
            wall, cpu = statistics.median(walls[name]), statistics.median(cpus[name])
            answers = "-"
            found = json.loads((outs[name] / "result.json").read_text())
            if name:  # the baseline against this checkout
                answers = _answers(found, json.loads((outs[""] / "result.json").read_text())) + " to this checkout"
            elif args.compare_to:
                answers = _answers(json.loads((Path(args.compare_to) / command / "result.json").read_text()), found)
            runs = ", ".join(f"{w:.1f}" for w in walls[name])
            label = f"`{command}`" + (f" ({name})" if name else "")
            print(f"| {label} | {wall:.2f} ({runs}) | {cpu:.2f} | <= {target:g} s | "
                  f"{'met' if wall <= target else 'not met'} | {load_before:.2f} -> {load_after:.2f} | {answers} |"
                  + ("" if codes[name] <= {0} else f" exit {sorted(codes[name])}"), flush=True)
        if args.page_time:
            for name, (root, cache) in checkouts.items():
                pages.append((command, name, os.getloadavg()[0],
                              page_time(command, config, folder / f"page-{name or 'this'}-{command}", root, cache)))
    if pages:
        print("\n| command | import inverse_report: wall / CPU [s] | result.html: wall / CPU [s] | plotting imported "
              "| load |\n|---|---|---|---|---|")
        for command, name, load, found in pages:
            if found:
                (import_wall, import_cpu), (page_wall, page_cpu) = found["import"], found["page"]
                print(f"| `{command}`{f' ({name})' if name else ''} | {import_wall:.2f} / {import_cpu:.2f} "
                      f"| {page_wall:.2f} / {page_cpu:.2f} | "
                      f"{', '.join(found['plotting imported']) or 'none'} | {load:.2f} |")


if __name__ == "__main__":
    main()
