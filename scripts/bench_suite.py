"""Where the test suite's time goes (docs/benchmarks.md "Default test suite time, session 2").

Run: python scripts/bench_suite.py [--out DIR] [pytest arguments, e.g. -m slow]

Runs ``python -m pytest -q -p no:cacheprovider`` (pyproject's options: the default suite on every core) with an
empty build cache (a fresh ``TDCR_NLP_CACHE`` in ``--out``) and ``OPENBLAS_NUM_THREADS=1``, and a plugin that
records, per test phase, the wall time and the CPU time (user + system) of the worker and of the child processes
it waited for. Prints the whole run's wall and CPU time (``getrusage`` of every process the run started, which
the load of other jobs changes far less than the wall time) with the load average before and after, then per
worker, per test file and the slowest tests. The records stay in ``DIR/times.<worker>.jsonl``.
"""

from __future__ import annotations

import argparse
import collections
import json
import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

PLUGIN = '''
import json, os, resource, time
import pytest

_OUT = os.environ["BENCH_SUITE_OUT"]
_CPU = {}


def _cpu():
    own, kids = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(resource.RUSAGE_CHILDREN)
    return own.ru_utime + own.ru_stime + kids.ru_utime + kids.ru_stime


def _phase(item, when):
    start = _cpu()
    yield
    _CPU[(item.nodeid, when)] = _cpu() - start


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_setup(item):
    yield from _phase(item, "setup")


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_call(item):
    yield from _phase(item, "call")


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_teardown(item, nextitem):
    yield from _phase(item, "teardown")


def pytest_runtest_logreport(report):
    worker = os.environ.get("PYTEST_XDIST_WORKER")
    if worker is None and hasattr(report, "node"):  # the controller's copy of a worker's report
        return
    with open(os.path.join(_OUT, f"times.{worker or 'main'}.jsonl"), "a") as handle:
        handle.write(json.dumps({"id": report.nodeid, "when": report.when, "wall": report.duration,
                                 "cpu": _CPU.get((report.nodeid, report.when), 0.0), "stop": time.time()}) + "\\n")
'''


def summarise(out: Path, top: int) -> None:
    """Per worker, per file and the ``top`` slowest tests (CPU) from the records in ``out``."""
    per_file: dict = collections.defaultdict(lambda: [0.0, 0.0])
    per_test: dict = collections.defaultdict(lambda: [0.0, 0.0, 0.0, 0.0])  # setup, call, teardown CPU; wall
    for path in sorted(out.glob("times.*.jsonl")):
        records = [json.loads(line) for line in path.read_text().splitlines()]
        wall, cpu = sum(r["wall"] for r in records), sum(r["cpu"] for r in records)
        span = max(r["stop"] for r in records) - min(r["stop"] - r["wall"] for r in records)
        print(f"worker {path.name.split('.')[1]}: tests' wall {wall:.1f} s, CPU {cpu:.1f} s, "
              f"first start to last stop {span:.1f} s")
        for r in records:
            per_file[r["id"].split("::")[0]][0] += r["wall"]
            per_file[r["id"].split("::")[0]][1] += r["cpu"]
            per_test[r["id"]][("setup", "call", "teardown").index(r["when"])] += r["cpu"]
            per_test[r["id"]][3] += r["wall"]
    print("per file: wall s, CPU s")
    for name, (wall, cpu) in sorted(per_file.items(), key=lambda item: -item[1][1]):
        print(f"  {wall:7.1f} {cpu:6.1f}  {name}")
    print(f"slowest {top} tests: CPU s (setup/call/teardown), wall s")
    for name, (s, c, t, wall) in sorted(per_test.items(), key=lambda item: -sum(item[1][:3]))[:top]:
        print(f"  {s + c + t:6.1f} ({s:.1f}/{c:.1f}/{t:.1f}) {wall:6.1f}  {name}")


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=None, help="folder for the records (default: a new one)")
    parser.add_argument("--top", type=int, default=30, help="how many of the slowest tests to list")
    args, pytest_args = parser.parse_known_args()
    out = args.out or Path(tempfile.mkdtemp(prefix="bench_suite_"))
    out.mkdir(parents=True, exist_ok=True)
    (out / "bench_suite_plugin.py").write_text(PLUGIN)
    pythonpath = os.pathsep.join([str(out), str(ROOT)] + [p for p in os.environ.get("PYTHONPATH", "").split(
        os.pathsep) if p])
    env = dict(os.environ, PYTHONPATH=pythonpath, OPENBLAS_NUM_THREADS="1", BENCH_SUITE_OUT=str(out),
               TDCR_NLP_CACHE=str(out / "build-cache"))
    load_before, start = os.getloadavg(), time.perf_counter()
    code = subprocess.call([sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", "-p",
                            "bench_suite_plugin", *pytest_args], cwd=ROOT, env=env)
    wall, usage, load_after = time.perf_counter() - start, resource.getrusage(resource.RUSAGE_CHILDREN), os.getloadavg()
    print(f"exit {code}: wall {wall:.1f} s, CPU {usage.ru_utime + usage.ru_stime:.1f} s (user {usage.ru_utime:.1f},"
          f" system {usage.ru_stime:.1f}); load average before {load_before[0]:.2f} {load_before[1]:.2f}"
          f" {load_before[2]:.2f}, after {load_after[0]:.2f} {load_after[1]:.2f} {load_after[2]:.2f}")
    summarise(out, args.top)
    print(f"records in {out}")
    return code


if __name__ == "__main__":
    sys.exit(main())
