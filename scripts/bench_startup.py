"""Whole-process time of ``tdcr-nlp solve configs/paper_case1.yaml`` with a warm build cache, figures included
(issue 10, item 7; target: at most 0.6 s), with its import time and a breakdown.

Run: python scripts/bench_startup.py [--repeats 7] [--baseline /path/to/other/checkout] [--scenario FILE]

Every figure is measured in fresh interpreters (``python -m tdcr_nlp solve ... --quiet``), one after the other:

* wall time (median of ``--repeats`` runs) and CPU time (user + sys of the process and its children, e.g. the
  figure process, from ``getrusage``), for the command as shipped (figures drawn in a child process beside the
  solve), with ``TDCR_NLP_FIGURE_PROCESS=0`` (figures drawn in the process) and with ``--no-plots``;
* ``python -c "import tdcr_nlp.cli"`` (the command line's imports) and ``python -c pass`` (the interpreter);
* a breakdown of one run in one process (imports, reading the scenario, loading the cached model Functions,
  solving, result.json, result.html, importing matplotlib, drawing the PNGs), wall and CPU per phase; and of
  one with the figures drawn beside the solve (:class:`tdcr_nlp.figure_files.ShapeFigures`), where the last phase
  is the time this process waits for the figure process.

``--baseline DIR`` runs the same commands with ``PYTHONPATH=DIR`` too (e.g. a checkout of main), interleaved with
this checkout's runs, so that both see the same machine load. The build cache is ``$TDCR_NLP_CACHE`` (or a
temporary folder), warmed by one run first. Compiled bytecode is kept in a temporary ``PYTHONPYCACHEPREFIX`` (as an
installed package has its ``.pyc`` files), warmed by the same first run. The machine's load average is printed
before and after: on a shared machine compare CPU times, and wall times only within one run.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
TARGET_S = 0.6

BREAKDOWN = r"""
import json, os, sys, time
from pathlib import Path
marks = [("start", time.perf_counter(), time.process_time())]
def mark(name):
    marks.append((name, time.perf_counter(), time.process_time()))
import numpy, casadi
mark("import numpy, casadi")
import tdcr_nlp.cli
from tdcr_nlp.scenario import load_scenario
from tdcr_nlp.analysis.sequence import SequenceResult, SequenceRunner
from tdcr_nlp.results_io import compliance_record, result_document, settings_record, write_json, write_result_html
from tdcr_nlp.solve.compiled import command_solver_options, set_background_compiles
from tdcr_nlp.solve.disk_cache import set_build_cache
mark("import tdcr_nlp (cli, scenario, runner, results_io)")
out, beside = sys.argv[2], sys.argv[3] == "beside"
set_build_cache(os.environ["TDCR_NLP_CACHE"])
scenario = load_scenario(sys.argv[1])
mark("read the scenario")
if beside:
    from tdcr_nlp.figure_files import ShapeFigures
    figures = ShapeFigures()
    mark("start the figure process")
solver = command_solver_options(scenario.solver, scenario.compiled_given)
runner = SequenceRunner(scenario.robot, scenario.model, solver)
set_background_compiles(False)  # (as the command does, the cores it lacks compiled by the command's runs)
previous = rest = runner.rest_state(scenario.environment)
steps = []
for index, step in enumerate(scenario.steps, start=1):
    previous = runner.step(previous, step, index, scenario.environment, first=index == 1)
    steps.append(previous)
    if beside:
        figures.add(f"shape_step{index}.png", previous, scenario.name)
result = SequenceResult(rest=rest, steps=tuple(steps), build_time_s=runner.build_time_s)
compliance = compliance_record(result.final, solver.compiled) if scenario.compliance else None
mark("load the cached Functions and solve")
write_json(os.path.join(out, "result.json"), result_document(scenario.name, result, [s.locked for s in scenario.steps],
                                                             settings_record(scenario.model, scenario.solver),
                                                             compliance))
mark("result.json")
write_result_html(os.path.join(out, "result.html"), scenario.name, [rest, *steps], compliance)
mark("result.html")
if beside:
    figures.write(Path(out))
    mark("wait for the figure process, write the PNGs")
else:
    import tdcr_nlp.plotting
    mark("import matplotlib (tdcr_nlp.plotting)")
    from tdcr_nlp.plotting import plot_step
    from tdcr_nlp.results_io import save_figure
    for step in steps:
        save_figure(os.path.join(out, f"shape_step{step.index}.png"), plot_step(step, title=scenario.name))
    mark("draw and write the PNGs")
phases = [(name, t - marks[k][1], c - marks[k][2]) for k, (name, t, c) in enumerate(marks[1:])]
print(json.dumps({"phases": phases, "build_time_s": runner.build_time_s, "package": tdcr_nlp.__file__,
                  "solve_time_s": sum(s.solve_time_s for s in [rest, *steps])}))
"""


def _environment(pythonpath: Path, cache: str, pycache: str, extra: dict | None = None) -> dict:
    env = dict(os.environ, PYTHONPATH=str(pythonpath), TDCR_NLP_CACHE=cache, PYTHONPYCACHEPREFIX=pycache,
               OPENBLAS_NUM_THREADS="1")
    env.pop("PYTHONDONTWRITEBYTECODE", None)
    env.update(extra or {})
    return env


def _timed(command: list[str], env: dict) -> tuple[float, float]:
    """``(wall [s], CPU [s] of the process and its children)`` of one run (it must succeed), in the folder of
    the checkout on its ``PYTHONPATH`` (``-m`` and ``-c`` put the current folder first on ``sys.path``)."""
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    start = time.perf_counter()
    done = subprocess.run(command, env=env, cwd=env["PYTHONPATH"], capture_output=True, text=True)
    wall = time.perf_counter() - start
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    if done.returncode != 0:
        raise SystemExit(f"{' '.join(command)} failed ({done.returncode}):\n{done.stderr}")
    return wall, (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=7)
    parser.add_argument("--baseline", type=Path, default=None, help="another checkout to measure alongside")
    parser.add_argument("--scenario", type=Path, default=ROOT / "configs" / "paper_case1.yaml")
    args = parser.parse_args()
    args.scenario = args.scenario.resolve()
    own_cache = tempfile.TemporaryDirectory()
    cache = os.environ.get("TDCR_NLP_CACHE") or own_cache.name
    checkouts = {"this checkout": ROOT} | ({"baseline": args.baseline.resolve()} if args.baseline else {})
    print(f"python {sys.version.split()[0]}, {os.cpu_count()} cores, load average {os.getloadavg()}, "
          f"{time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())}, cache {cache}", flush=True)
    with tempfile.TemporaryDirectory() as work:
        pycache = os.path.join(work, "pycache")
        solve = [sys.executable, "-m", "tdcr_nlp", "solve", str(args.scenario), "--out", os.path.join(work, "out"),
                 "--quiet"]
        variants = {
            "solve (figures beside the solve)": (solve, {}),
            "solve, TDCR_NLP_FIGURE_PROCESS=0 (figures in the process)": (solve, {"TDCR_NLP_FIGURE_PROCESS": "0"}),
            "solve --no-plots": (solve + ["--no-plots"], {}),
            "python -c 'import tdcr_nlp.cli'": ([sys.executable, "-c", "import tdcr_nlp.cli"], {}),
            "python -c pass": ([sys.executable, "-c", "pass"], {}),
        }
        for path in checkouts.values():  # warm the build cache and the bytecode
            _timed(solve, _environment(path, cache, pycache))
            _timed(variants["solve, TDCR_NLP_FIGURE_PROCESS=0 (figures in the process)"][0],
                   _environment(path, cache, pycache, {"TDCR_NLP_FIGURE_PROCESS": "0"}))
        samples: dict[tuple[str, str], list[tuple[float, float]]] = {}
        for _ in range(args.repeats):
            for variant, (command, extra) in variants.items():
                for label, path in checkouts.items():
                    samples.setdefault((variant, label), []).append(
                        _timed(command, _environment(path, cache, pycache, extra)))
        print(f"\n| command ({args.repeats} runs each, interleaved) | checkout | wall median (min-max) | CPU median |")
        print("|---|---|---|---|")
        for (variant, label), runs in samples.items():
            walls, cpus = [w for w, _ in runs], [c for _, c in runs]
            print(f"| {variant} | {label} | {statistics.median(walls):.2f} s ({min(walls):.2f}-{max(walls):.2f}) "
                  f"| {statistics.median(cpus):.2f} s |")
        breakdowns = [(label, path, "here") for label, path in checkouts.items()] + [("this checkout", ROOT, "beside")]
        for number, (label, path, where) in enumerate(breakdowns):
            out = os.path.join(work, f"breakdown-{number}")
            os.makedirs(out, exist_ok=True)
            rows = []
            for _ in range(3):
                done = subprocess.run([sys.executable, "-c", BREAKDOWN, str(args.scenario), out, where], cwd=path,
                                      env=_environment(path, cache, pycache), capture_output=True, text=True)
                if done.returncode != 0:
                    raise SystemExit(done.stderr)
                rows.append(json.loads(done.stdout.splitlines()[-1]))
            print(f"\nbreakdown, {label} ({rows[0]['package']}), figures drawn {where}; one process, median of 3 "
                  "runs; wall / CPU of this process):")
            for k, (name, _, _) in enumerate(rows[0]["phases"]):
                wall = statistics.median(r["phases"][k][1] for r in rows)
                cpu = statistics.median(r["phases"][k][2] for r in rows)
                print(f"  {name:55s} {wall * 1e3:7.0f} ms / {cpu * 1e3:7.0f} ms")
            build = statistics.median(r["build_time_s"] for r in rows)
            print(f"  (of the solve phase: model build/load {build:.3f} s, "
                  f"solve_time_s summed {statistics.median(r['solve_time_s'] for r in rows):.3f} s)")
        whole = statistics.median(w for w, _ in samples[("solve (figures beside the solve)", "this checkout")])
        cpu = statistics.median(c for _, c in samples[("solve (figures beside the solve)", "this checkout")])
    print(f"\nload average after: {os.getloadavg()}")
    print(f"\n| `tdcr-nlp solve {args.scenario.name}`, warm cache, figures and result.html | {whole:.2f} s wall "
          f"(CPU {cpu:.2f} s) | <= {TARGET_S} s | {'met' if whole <= TARGET_S else 'NOT met'} |")
    own_cache.cleanup()


if __name__ == "__main__":
    main()
