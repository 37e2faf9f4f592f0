"""Command line of tdcr_nlp: solve, study, same-shape, plan, place-locks, calibrate, validate, cache.

Exit codes (every command):
  0    success
  1    a step or problem did not converge; the results are written, the failure marked in them
  2    invalid input or an unusable output path: every problem printed, nothing solved or written
  3    internal error: one line (run again with --debug for the traceback); results written if any exist
  130  interrupted (Ctrl-C): one line saying where it stopped; what had finished is kept
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import sys
import tempfile
import warnings
from collections.abc import Callable
from pathlib import Path

import numpy as np

from tdcr_nlp.solve.disk_cache import CacheWarning
from tdcr_nlp.entry import START_INTERRUPTED
from tdcr_nlp.errors import OutputError, ScenarioError, counted_interrupts, interrupt_count

EXIT_OK, EXIT_NOT_CONVERGED, EXIT_INVALID, EXIT_INTERNAL, EXIT_INTERRUPTED = 0, 1, 2, 3, 130


class _Session:
    """What the running command has done, for the one line printed when it is interrupted or crashes.

    ``where`` says what it is doing; ``salvage`` (set once results exist) writes whatever is in hand and
    returns where it went.
    """

    def __init__(self) -> None:
        self.where = "starting"
        self.kept = ""
        self.salvage: Callable[[str], str] | None = None


SESSION = _Session()


def _use_build_cache(args: argparse.Namespace) -> Path | None:
    """Keep built model Functions on disk (``$TDCR_NLP_CACHE`` or ``~/.cache/tdcr_nlp``) unless ``--no-cache``;
    returns the cache folder (None: no cache), which worker processes are given too."""
    from tdcr_nlp.solve.disk_cache import default_root, set_build_cache, set_disabled, usable_root

    if getattr(args, "no_cache", False):
        set_disabled(True)
        set_build_cache(None)
        return None
    root = usable_root(default_root())
    set_disabled(root is None)
    set_build_cache(root)
    return root


def _write_or_rescue(path: Path, document: dict) -> tuple[Path, bool]:
    """Write ``document`` to ``path``; when that fails, to a file in the temporary folder (named on stderr).

    Returns ``(where it went, whether that is path)``.
    """
    from tdcr_nlp.results_io import write_json

    try:
        return write_json(path, document), True
    except OSError as error:
        fallback = Path(tempfile.gettempdir()) / f"tdcr_nlp_{path.parent.name or 'result'}_{os.getpid()}_{path.name}"
        print(f"error: cannot write {path} ({error.strerror or error}); the results are kept in {fallback}",
              file=sys.stderr)
        try:
            return write_json(fallback, document), False
        except OSError:
            print(json.dumps(document), flush=True)
            return Path("<stdout>"), False


def _remove_stale_figures(out: Path, keep: set[str]) -> None:
    """Remove ``shape_step*.png`` left in ``out`` by an earlier run with more steps."""
    for figure in out.glob("shape_step*.png"):
        if figure.name not in keep:
            figure.unlink(missing_ok=True)


def solve_command(args: argparse.Namespace) -> int:
    """Validate, solve and write ``result.json`` (and figures) for one scenario."""
    from tdcr_nlp.results_io import check_output_dir
    from tdcr_nlp.scenario import load_scenario

    SESSION.where = f"reading {args.scenario}"
    try:
        scenario = load_scenario(args.scenario)
        out = check_output_dir(args.out, ("result.json", "result.html"))
    except (ScenarioError, OutputError) as error:
        print(str(error), file=sys.stderr)
        return EXIT_INVALID

    from tdcr_nlp.figure_files import ShapeFigures

    _use_build_cache(args)
    figures = None if args.no_plots else ShapeFigures()  # drawn beside the solve (matplotlib is imported there)
    with _compiling_for_later_runs(args):
        try:
            return _solve(args, scenario, out, figures)
        finally:
            if figures is not None:
                figures.close()


@contextlib.contextmanager
def _compiling_for_later_runs(args: argparse.Namespace):
    """Within: a ``compiled: auto`` run notes the libraries the cache lacks; after it (not after a Ctrl-C or a
    crash), one detached low-priority process compiles them for later runs, and one line says so."""
    from tdcr_nlp.solve.compiled import set_background_compiles, start_background_compiles

    set_background_compiles(True)
    try:
        yield
        count = start_background_compiles()
        if count and not getattr(args, "quiet", False):
            print(f"note: compiling {count} model Function{'s' if count > 1 else ''} to C in the background (from "
                  "15 s to a few minutes of CPU each, at low priority) for later runs; solver.compiled: false turns "
                  "this off", file=sys.stderr)
    finally:
        set_background_compiles(False)


def _solve(args: argparse.Namespace, scenario, out: Path, figures) -> int:
    """:func:`solve_command` once the scenario is read and the output folder checked."""
    from tdcr_nlp.analysis.sequence import SequenceResult, SequenceRunner, StepResult
    from tdcr_nlp.results_io import compliance_record, result_document, settings_record, summary_line, to_record
    from tdcr_nlp.solve.compiled import command_solver_options

    model, choice = scenario.model, None
    if scenario.model_auto:
        from tdcr_nlp.analysis.model_selection import choose_model

        SESSION.where = "choosing the model"
        choice = choose_model(scenario.robot, scenario.steps, scenario.environment, scenario.model,
                              scenario.model_tolerance_m, reference=scenario.model_tolerance_reference)
        model = choice.options
        if not args.quiet:
            against = " against the rod" if scenario.model_tolerance_reference == "rod" else ""
            print(f"model: auto (tolerance {scenario.model_tolerance_m:.1e} m{against}): " + "; ".join(choice.reasons))
    if scenario.robot.n_disks > 32 and not args.quiet:
        print(f"building the model for {scenario.robot.n_disks} disks (the first build of a large robot takes a while)",
              file=sys.stderr, flush=True)
    settings = settings_record(scenario.model, scenario.solver)
    if choice is not None:
        settings["model_choice"] = to_record(choice)
        settings["rod_points"] = model.rod_points
        settings["rod_length"] = model.rod_length
        settings["balance"] = model.balance
    requested = [s.locked for s in scenario.steps]
    solver = command_solver_options(scenario.solver, scenario.compiled_given)
    runner = SequenceRunner(scenario.robot, model, solver)
    solved: list[StepResult] = []
    rest: StepResult | None = None

    def document_so_far(message: str) -> dict:
        assert rest is not None  # salvage() writes nothing before the rest state exists
        partial = SequenceResult(rest=rest, steps=tuple(solved), build_time_s=runner.build_time_s)
        document = result_document(scenario.name, partial, requested, settings, None)
        for record in document["steps"][len(solved):]:
            record["message"] = message
        return document

    def salvage(message: str) -> str:
        if rest is None:
            return ""
        where, in_place = _write_or_rescue(out / "result.json", document_so_far(message))
        count = len(solved)
        kept = f"{count} finished step{'s' if count != 1 else ''} kept in {where}"
        if in_place:  # the page of what finished, beside it (the figures are not drawn)
            from tdcr_nlp.results_io import write_result_html

            with contextlib.suppress(OSError, ValueError):
                write_result_html(out / "result.html", scenario.name, [rest, *solved], None)
                kept += " and result.html"
        return kept

    SESSION.where = "building the model and solving the rest state"
    rest = runner.rest_state(scenario.environment)
    SESSION.salvage = salvage
    previous = rest
    if rest.success:
        for index, scenario_step in enumerate(scenario.steps, start=1):
            SESSION.where = f"solving step {index} of {len(scenario.steps)}"
            step_result = runner.step(previous, scenario_step, index, scenario.environment, first=index == 1)
            solved.append(step_result)
            if figures is not None:
                figures.add(f"shape_step{index}.png", step_result, scenario.name)
            if not step_result.success:
                break
            previous = step_result
    result = SequenceResult(rest=rest, steps=tuple(solved), build_time_s=runner.build_time_s)
    if not args.quiet:
        print(f"{scenario.name}: {len(scenario.steps)} steps, {scenario.model.locking}, build "
              f"{result.build_time_s:.2f} s")
        print("rest   " + summary_line(result.rest)[7:])
        for step in result.steps:
            print(summary_line(step))
            if not step.success:
                print(f"       {step.message}")
    for step in result.steps:
        if step.rod_buckling:
            worst = float(step.rod_compression_ratio.max())
            print(f"warning: step {step.index}: a locked rod carries {worst:.2f} times its Euler load over one disk "
                  f"spacing ({step.rod_euler_load:.3g} N, pinned at both disks): it would buckle", file=sys.stderr)
    complete = result.success and len(result.steps) == len(scenario.steps)
    compliance = None
    if scenario.compliance and complete:
        SESSION.where = "computing the compliance"
        compliance = compliance_record(result.final, solver.compiled)
        if not result.final.stability.stable:
            compliance["warning"] = ("the equilibrium is unstable: this compliance describes no state the robot "
                                     "can stay in")
            print(f"warning: {compliance['warning']}", file=sys.stderr)
        if not args.quiet:
            print(f"compliance: CMI {compliance['cmi']:.4g} m/N")
    settings["solver"].update(compiled=solver.compiled, evaluation=runner.evaluation(result))  # asked, ran
    document = result_document(scenario.name, result, requested, settings, compliance)
    SESSION.where = f"writing {out / 'result.json'}"
    SESSION.salvage = None
    written, in_place = _write_or_rescue(out / "result.json", document)
    SESSION.kept = f"results kept in {written}"
    if not in_place:
        return EXIT_INVALID
    from tdcr_nlp.results_io import write_result_html

    SESSION.where = f"writing {out / 'result.html'}"
    write_result_html(out / "result.html", scenario.name, [result.rest, *result.steps], compliance)
    _remove_stale_figures(out, figures.names if figures is not None else set())
    if figures is not None:
        SESSION.where = f"drawing the shape figures of {len(figures.names)} steps"
        figures.write(out)
    if not args.quiet:
        print(f"wrote {out / 'result.json'} and {out / 'result.html'}")
    return EXIT_OK if complete else EXIT_NOT_CONVERGED


def validate_command(args: argparse.Namespace) -> int:
    """Validate scenario, study and inverse-problem files (each by its ``kind``) without solving; exit 2 if any is
    invalid (every file is checked)."""
    from tdcr_nlp.config_files import check_file

    status = EXIT_OK
    for path in args.scenarios:
        SESSION.where = f"checking {path}"
        try:
            print(f"{path}: {check_file(path)}")
        except ScenarioError as error:
            print(str(error), file=sys.stderr)
            status = max(status, EXIT_INVALID)
        except (KeyboardInterrupt, MemoryError):
            raise
        except Exception as error:  # noqa: BLE001 - report it and go on with the next file
            print(_internal_line(error, f"checking {path}"), file=sys.stderr)
            status = EXIT_INTERNAL
    return status



def _execution_problems(args: argparse.Namespace) -> list[str]:
    """Problems of ``--workers`` / ``--scheduler`` (an unreachable scheduler is one)."""
    problems = []
    workers = getattr(args, "workers", None)
    if workers is not None and workers < 1:
        problems.append(f"--workers: expected a number of worker processes >= 1; found {workers}")
    scheduler = getattr(args, "scheduler", None)
    if scheduler:
        try:
            from tdcr_nlp.analysis.executor import connect

            connect(scheduler).close()
        except ImportError:
            problems.append("--scheduler: expected the 'distributed' package (pip install \".[cluster]\"); found it "
                            "not installed")
        except OSError as error:
            problems.append(f"--scheduler: expected a reachable Dask scheduler address; found {scheduler!r} ({error})")
    return problems


def _execution(args: argparse.Namespace, cache: Path | None):
    from tdcr_nlp.analysis.executor import ExecutorOptions

    return ExecutorOptions(workers=args.workers, scheduler=args.scheduler,
                           build_cache=None if cache is None else str(cache))


def _interrupted(error, args: argparse.Namespace) -> int:
    command = " ".join(["tdcr-nlp", args.command, args.config, "--out", args.out]
                       + ([f"--scheduler {args.scheduler}"] if args.scheduler else [])
                       + ([f"--workers {args.workers}"] if args.workers else []) + ["--resume"])
    print(f"interrupted: {error.finished} of {error.total} pieces finished, kept in {error.out / 'checkpoint.sqlite'} "
          f"(their rows in {error.out / 'rows.csv'}); resume with: {command}", file=sys.stderr)
    return EXIT_INTERRUPTED


def study_command(args: argparse.Namespace) -> int:
    """Run a study configuration (CSV, figures, summary.json in ``--out``)."""
    from tdcr_nlp.checkpoint import Interrupted, fingerprint
    from tdcr_nlp.results_io import check_output_dir, checkpoint_problems
    from tdcr_nlp.study_config import load_study, run_study, study_pieces

    SESSION.where = f"reading {args.config}"
    problems, study, out = [], None, None
    try:
        study = load_study(args.config)
    except ScenarioError as error:
        problems += error.problems
    try:
        out = check_output_dir(args.out, ("rows.csv", "summary.json"))
    except OutputError as error:
        problems.append(str(error))
    problems += _execution_problems(args)
    if study is not None and args.resume:
        plan = study_pieces(study)
        if plan is None:
            problems.append("--resume: expected a study of independent pieces (robustness, lock_position_compliance, "
                            f"speed_accuracy); found kind {study.kind!r}")
        else:
            problems += checkpoint_problems(args.out, fingerprint(study.kind, plan[1]))
    if problems:
        print(str(ScenarioError(args.config, problems)), file=sys.stderr)
        return EXIT_INVALID
    assert study is not None and out is not None  # both are there when nothing is wrong
    cache = _use_build_cache(args)
    SESSION.where = f"running the study {study.name}"
    SESSION.kept = f"whatever the study had written is in {out}"
    try:
        summary = run_study(study, out, show_progress=not args.quiet, execution=_execution(args, cache),
                            resume=args.resume)
    except Interrupted as error:
        return _interrupted(error, args)
    if not args.quiet:
        print(f"{study.name}: {study.kind}, {summary['elapsed_s']:.1f} s, all converged: {summary['all_converged']}")
        print(f"wrote {out}")
    return EXIT_OK if summary["all_converged"] else EXIT_NOT_CONVERGED


def _add_execution_flags(parser: argparse.ArgumentParser, resume: bool = True) -> None:
    parser.add_argument("--workers", type=int, default=None,
                        help="local worker processes for independent pieces (default: the cores available)")
    parser.add_argument("--scheduler", default=None, metavar="ADDRESS",
                        help="run the pieces on a Dask distributed cluster (tcp://host:port; pip install "
                             "\".[cluster]\")")
    if resume:
        parser.add_argument("--resume", action="store_true",
                            help="finish an interrupted run from the checkpoint in --out")


INVERSE_COMMANDS = {
    "same-shape": "tensions of a lock sequence that reproduce a target shape (seed VI-B as an NLP)",
    "plan": "choose the lock order and tensions to reach a target, ranked by stiffness",
    "place-locks": "compliance-optimal lock disks for the seed's C/S recipes (CMI landscape PNG)",
    "calibrate": "fit Young's modulus and the measurement rotation to measured disk positions",
}


def inverse_command(args: argparse.Namespace) -> int:
    """Run an inverse-problem file (configs/inverse/*.yaml); exit 0 ok, 1 not solved, 2 bad input."""
    from tdcr_nlp.inverse_config import inverse_command as run

    problems = _execution_problems(args)
    if problems:  # list the file's problems too
        from tdcr_nlp.inverse_config import COMMAND_KIND, load_inverse

        try:
            load_inverse(args.config, COMMAND_KIND[args.command])
        except ScenarioError as error:
            problems = error.problems + problems
        print(str(ScenarioError(args.config, problems)), file=sys.stderr)
        return EXIT_INVALID
    SESSION.where = f"running {args.command} {args.config}"
    args.execution = _execution(args, _use_build_cache(args))
    try:
        with _compiling_for_later_runs(args):
            return run(args)
    except KeyboardInterrupt:  # the workers are stopped by the executor; results are written only at the end
        print(f"interrupted: {args.command} stopped before writing its results; run it again to finish",
              file=sys.stderr)
        return EXIT_INTERRUPTED


def explore_command(args: argparse.Namespace) -> int:
    """Serve the explorer page for a scenario on 127.0.0.1 until Ctrl-C (exit 130)."""
    from tdcr_nlp.scenario import load_scenario

    SESSION.where = f"reading {args.scenario}"
    try:
        scenario = load_scenario(args.scenario)
    except ScenarioError as error:
        print(str(error), file=sys.stderr)
        return EXIT_INVALID
    from tdcr_nlp.explorer import ExplorerSession, build_app, make_server

    _use_build_cache(args)
    with _compiling_for_later_runs(args):  # (started now: the session goes on until Ctrl-C)
        session = ExplorerSession(scenario)
    server = make_server(build_app(session), args.port)
    SESSION.where = f"serving the explorer of {scenario.name}"
    print(f"explorer of {scenario.name}: http://{server.host}:{server.port}/ (Ctrl-C to stop)", flush=True)
    try:
        server.serve_forever()  # werkzeug's server returns from here on Ctrl-C (it catches KeyboardInterrupt)
    except KeyboardInterrupt:
        pass
    finally:
        server.server_close()
    return 130


def cache_command(args: argparse.Namespace) -> int:
    """``cache info`` (where, how many entries, size against the cap) or ``cache clear``."""
    from tdcr_nlp.solve import library_cache
    from tdcr_nlp.solve.disk_cache import DiskCache, default_root

    cache = DiskCache(default_root())
    if args.action == "clear":
        freed = cache.clear()
        print(f"cleared {cache.root}: {freed / 1e6:.1f} MB freed")
        return EXIT_OK
    info = cache.info()
    print(f"cache: {info['root']}{'' if info['exists'] else ' (does not exist yet)'}")
    print(f"entries: {info['entries']}, {info['size_bytes'] / 1e6:.1f} MB of {info['cap_bytes'] / 1e6:.0f} MB "
          "(cap: TDCR_NLP_CACHE_MAX_MB; least recently used entries are evicted)")
    for name, space in sorted(info["namespaces"].items()):
        print(f"  {name}: {space['entries']} entries, {space['size_bytes'] / 1e6:.1f} MB")
    if info["other_bytes"] > 0:
        print(f"other files: {info['other_bytes'] / 1e6:.1f} MB (older cache layouts; 'tdcr-nlp cache clear' removes "
              "them)")
    if failed := len(library_cache.failed_compiles(cache.root)):
        print(f"compiled libraries whose build failed in the last day (not tried again in the background): {failed}")
    return EXIT_OK


EPILOG = "exit codes:\n" + __doc__.split("Exit codes (every command):\n")[1].rstrip()


def build_parser() -> argparse.ArgumentParser:
    """The argument parser of ``tdcr-nlp``."""
    common = argparse.ArgumentParser(add_help=False)
    common.add_argument("--debug", action="store_true", default=argparse.SUPPRESS,
                        help="show the Python traceback of an internal error")
    parser = argparse.ArgumentParser(prog="tdcr-nlp", description=__doc__.splitlines()[0], epilog=EPILOG,
                                     parents=[common], formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = parser.add_subparsers(dest="command", required=True)
    solve = sub.add_parser("solve", help="solve a scenario's sequence and write DIR/result.json", parents=[common],
                           epilog=EPILOG, formatter_class=argparse.RawDescriptionHelpFormatter)
    solve.add_argument("scenario", help="scenario YAML file")
    solve.add_argument("--out", required=True, help="output directory")
    solve.add_argument("--no-plots", action="store_true", help="skip the shape figures")
    solve.add_argument("--quiet", action="store_true", help="no summary on stdout")
    solve.add_argument("--no-cache", action="store_true", help="do not keep built model Functions on disk")
    solve.set_defaults(handler=solve_command)
    study = sub.add_parser("study", help="run a study configuration (configs/studies/*.yaml)", parents=[common],
                           epilog=EPILOG, formatter_class=argparse.RawDescriptionHelpFormatter)
    study.add_argument("config", help="study YAML file")
    study.add_argument("--out", required=True, help="output directory")
    study.add_argument("--quiet", action="store_true", help="no progress or summary")
    study.add_argument("--no-cache", action="store_true", help="do not keep built model Functions on disk")
    _add_execution_flags(study)
    study.set_defaults(handler=study_command)
    for command, text in INVERSE_COMMANDS.items():
        inverse = sub.add_parser(command, help=text, parents=[common], epilog=EPILOG,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
        inverse.add_argument("config", help="inverse-problem YAML file (configs/inverse/*.yaml)")
        inverse.add_argument("--out", required=True, help="output directory")
        inverse.add_argument("--quiet", action="store_true", help="no progress or summary")
        inverse.add_argument("--no-cache", action="store_true", help="do not keep built model Functions on disk")
        _add_execution_flags(inverse, resume=False)
        inverse.set_defaults(handler=inverse_command)
    explore = sub.add_parser("explore", help="a local page to move tendons and locks live (127.0.0.1 only)",
                             parents=[common], epilog=EPILOG)
    explore.add_argument("scenario", help="scenario YAML file (the explorer starts where its sequence ends)")
    explore.add_argument("--port", type=int, default=8050, help="port on 127.0.0.1 (0: any free port)")
    explore.add_argument("--no-cache", action="store_true", help="do not keep built model Functions on disk")
    explore.set_defaults(handler=explore_command)
    validate = sub.add_parser("validate", help="check scenario, study and inverse-problem files without solving",
                              parents=[common], epilog=EPILOG, formatter_class=argparse.RawDescriptionHelpFormatter)
    validate.add_argument("scenarios", nargs="+", metavar="FILE")
    validate.set_defaults(handler=validate_command)
    cache = sub.add_parser("cache", help="the on-disk build cache: 'info' (size, entries) or 'clear'",
                           parents=[common], epilog=EPILOG, formatter_class=argparse.RawDescriptionHelpFormatter)
    cache.add_argument("action", choices=("info", "clear"))
    cache.set_defaults(handler=cache_command)
    return parser


def _internal_line(error: BaseException, where: str) -> str:
    text = " ".join(str(error).split())
    if len(text) > 200:
        text = text[:200] + "..."
    return (f"internal error while {where}: {type(error).__name__}" + (f": {text}" if text else "")
            + " (run again with --debug for the traceback)")


def _show_warning(message, category, filename, lineno, file=None, line=None) -> None:
    print(f"warning: {message}", file=sys.stderr, flush=True)


def _stopped(kind: str) -> str:
    """What was kept when the command stopped: the salvage of the results in hand, or what it had written."""
    kept = SESSION.kept
    if SESSION.salvage is not None:
        try:
            kept = SESSION.salvage(f"not solved: {kind}") or kept
        except (OSError, ValueError, TypeError):
            pass
    return kept or "nothing was written"


def main(argv: list[str] | None = None, *, console: bool = False) -> int:
    """Entry point of the ``tdcr-nlp`` console script; returns the exit code (see the module docstring).

    ``console``: called by the console script (:func:`console_main`), which owns the process: the counting
    SIGINT handler replaces the start-up one before the parser is built, and SIGINT is ignored once the command
    has returned, so no Ctrl-C at any moment ends the process with a traceback.
    """
    global SESSION
    SESSION = _Session()
    np.set_printoptions(precision=4)
    with warnings.catch_warnings():
        warnings.simplefilter("default", CacheWarning)  # shown as one line each, never raised
        warnings.showwarning = _show_warning
        with counted_interrupts(take_over=console, then_ignore=console):
            try:
                args = build_parser().parse_args(argv)
            except KeyboardInterrupt:
                print(START_INTERRUPTED, file=sys.stderr)
                return EXIT_INTERRUPTED
            return _run(args, bool(getattr(args, "debug", False)))


def _run(args: argparse.Namespace, debug: bool) -> int:
    """The command, with the exit-code contract applied to whatever it raises."""
    interrupts = interrupt_count()
    try:
        code = int(args.handler(args))
        if interrupt_count() != interrupts:  # a Ctrl-C some CasADi solver absorbed (IPOPT returns a status)
            raise KeyboardInterrupt
        return code
    except KeyboardInterrupt:
        kept = _stopped("interrupted")
        print(f"interrupted while {SESSION.where}; {kept}", file=sys.stderr)
        return EXIT_INTERRUPTED
    except (ScenarioError, OutputError) as error:
        print(str(error), file=sys.stderr)
        return EXIT_INVALID
    except OSError as error:
        if not _in_output(error, args):
            return _internal(error, debug)
        print(f"error: cannot write {error.filename} ({error.strerror or error}); {_stopped('output error')}",
              file=sys.stderr)
        return EXIT_INVALID
    except Exception as error:  # noqa: BLE001 - the contract: one line, exit 3, traceback only with --debug
        return _internal(error, debug)


def _in_output(error: OSError, args: argparse.Namespace) -> bool:
    """Whether an OSError is about a file inside the command's ``--out`` folder (an unusable output path)."""
    out = getattr(args, "out", None)
    if out is None or not error.filename:
        return False
    try:
        Path(error.filename).resolve().relative_to(Path(out).resolve())
    except ValueError:
        return False
    return True


def _internal(error: Exception, debug: bool) -> int:
    """Exit 3: one line (the traceback too with ``--debug``), after keeping whatever results are in hand."""
    if debug:
        import traceback

        traceback.print_exc()
    where = SESSION.where
    kept = _stopped("internal error")
    print(_internal_line(error, where) + f"; {kept}", file=sys.stderr)
    return EXIT_INTERNAL

def console_main() -> int:
    """The ``tdcr-nlp`` console script: :func:`main` owning the process's SIGINT handling (a Ctrl-C while the
    parser is built exits 130 with one line; one during interpreter shutdown, after the command has finished and
    written everything, is ignored instead of killing the process by the signal)."""
    return main(console=True)


if __name__ == "__main__":
    sys.exit(console_main())
