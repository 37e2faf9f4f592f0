"""Command line: ``tdcr-nlp solve SCENARIO --out DIR``, ``study CONFIG --out DIR``, ``validate FILE...``.

Exit codes (SCENARIO.md): 0 every step converged; 1 a step did not converge (the result file is still
written, that step marked failed); 2 invalid input (nothing solved or written; every problem printed, one
per line, with key path, expectation and what was found).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

from tdcr_nlp.errors import ScenarioError

EXIT_OK, EXIT_NOT_CONVERGED, EXIT_INVALID = 0, 1, 2


def _use_build_cache(args: argparse.Namespace) -> Path | None:
    """Keep built model Functions on disk (``~/.cache/tdcr_nlp/builds``) unless ``--no-cache``; the directory."""
    if getattr(args, "no_cache", False):
        return None
    import os

    from tdcr_nlp.model.problem import set_build_cache

    root = os.environ.get("TDCR_NLP_CACHE") or os.path.join(os.path.expanduser("~"), ".cache", "tdcr_nlp")
    set_build_cache(Path(root) / "builds")
    return Path(root) / "builds"


def _summary_line(step) -> str:
    tip = step.tip_position * 1e3
    status = "ok    " if step.success else "FAILED"
    stable = "stable" if step.stability.stable else "UNSTABLE"
    return (
        f"step {step.index} {status} locked={list(step.locked)} tip=({tip[0]:7.2f}, {tip[1]:7.2f}, {tip[2]:7.2f}) mm "
        f"residual={step.residual_norm:.1e} iterations={step.iterations} time={step.solve_time_s * 1e3:.1f} ms "
        f"{stable} [{step.method}]"
    )


def _settings(scenario) -> dict:
    return {
        "locking": scenario.model.locking,
        "rod_points": scenario.model.rod_points,
        "solver": {
            "method": scenario.solver.method,
            "tolerance": scenario.solver.tolerance,
            "max_iterations": scenario.solver.max_iterations,
            "fallback": list(scenario.solver.fallback),
        },
        "residual_norm_units": "dimensionless: moment rows / (E I_total / L), length rows / L",
    }


def solve_command(args: argparse.Namespace) -> int:
    """Validate, solve and write ``result.json`` (and figures) for one scenario."""
    from tdcr_nlp.scenario import load_scenario

    try:
        scenario = load_scenario(args.scenario)
    except ScenarioError as error:
        print(str(error), file=sys.stderr)
        return EXIT_INVALID

    from tdcr_nlp.analysis.compliance import compliance_record
    from tdcr_nlp.analysis.sequence import SequenceRunner
    from tdcr_nlp.results_io import result_document, write_json

    _use_build_cache(args)
    model, choice = scenario.model, None
    if scenario.model_auto:
        from tdcr_nlp.analysis.model_selection import choose_model

        choice = choose_model(scenario.robot, scenario.steps, scenario.environment, scenario.model,
                              scenario.model_tolerance_m)
        model = choice.options
        if not args.quiet:
            print(f"model: auto (tolerance {scenario.model_tolerance_m:.1e} m): " + "; ".join(choice.reasons))
    runner = SequenceRunner(scenario.robot, model, scenario.solver)
    result = runner.run(scenario.steps, scenario.environment)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    if not args.quiet:
        print(f"{scenario.name}: {len(scenario.steps)} steps, {scenario.model.locking}, build {result.build_time_s:.2f} s")
        print("rest   " + _summary_line(result.rest)[7:])
        for step in result.steps:
            print(_summary_line(step))
            if not step.success:
                print(f"       {step.message}")
    complete = result.success and len(result.steps) == len(scenario.steps)
    compliance = None
    if scenario.compliance and complete:
        compliance = compliance_record(result.final)
        if not args.quiet:
            print(f"compliance: CMI {compliance['cmi']:.4g} m/N")
    settings = _settings(scenario)
    if choice is not None:
        settings["model_choice"] = choice.to_dict()
        settings["rod_points"] = model.rod_points
    document = result_document(scenario.name, result, [s.locked for s in scenario.steps], settings, compliance)
    write_json(out / "result.json", document)
    from tdcr_nlp.report import write_result_html

    write_result_html(out / "result.html", scenario.name, [result.rest, *result.steps], compliance)
    if not args.no_plots:
        from tdcr_nlp.plotting import plot_step

        for step in result.steps:
            plot_step(step, out / f"shape_step{step.index}.png", title=scenario.name)
    if not args.quiet:
        print(f"wrote {out / 'result.json'} and {out / 'result.html'}")
    return EXIT_OK if complete else EXIT_NOT_CONVERGED


def validate_command(args: argparse.Namespace) -> int:
    """Validate scenario files only; exit 2 if any is invalid."""
    from tdcr_nlp.scenario import load_scenario

    status = EXIT_OK
    for path in args.scenarios:
        try:
            scenario = load_scenario(path)
            print(f"{path}: ok ({scenario.name}, {len(scenario.steps)} steps)")
        except ScenarioError as error:
            print(str(error), file=sys.stderr)
            status = EXIT_INVALID
    return status


EXIT_INTERRUPTED = 130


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
            problems.append(f"--scheduler: expected the 'distributed' package (pip install \".[cluster]\"); found it not installed")
        except OSError as error:
            problems.append(f"--scheduler: expected a reachable Dask scheduler address; found {scheduler!r} ({error})")
    return problems


def _execution(args: argparse.Namespace, cache: Path | None):
    from tdcr_nlp.analysis.executor import ExecutorOptions

    return ExecutorOptions(workers=args.workers, scheduler=args.scheduler, build_cache=None if cache is None else str(cache))


def _interrupted(error, args: argparse.Namespace) -> int:
    command = " ".join(["tdcr-nlp", args.command, args.config, "--out", args.out]
                       + ([f"--scheduler {args.scheduler}"] if args.scheduler else [])
                       + ([f"--workers {args.workers}"] if args.workers else []) + ["--resume"])
    print(f"interrupted: {error.finished} of {error.total} pieces finished, kept in {error.out / 'checkpoint.sqlite'} "
          f"(their rows in {error.out / 'rows.csv'}); resume with: {command}", file=sys.stderr)
    return EXIT_INTERRUPTED


def study_command(args: argparse.Namespace) -> int:
    """Run a study configuration (CSV, figures, summary.json in ``--out``)."""
    from tdcr_nlp.checkpoint import Interrupted, fingerprint, resume_problems
    from tdcr_nlp.study_config import load_study, run_study, study_pieces

    problems, study = [], None
    try:
        study = load_study(args.config)
    except ScenarioError as error:
        problems += error.problems
    problems += _execution_problems(args)
    if study is not None and args.resume:
        plan = study_pieces(study)
        if plan is None:
            problems.append(f"--resume: expected a study of independent pieces (robustness, lock_position_compliance, speed_accuracy); found kind {study.kind!r}")
        else:
            problems += resume_problems(args.out, fingerprint(study.kind, plan[1]))
    if problems:
        print(str(ScenarioError(args.config, problems)), file=sys.stderr)
        return EXIT_INVALID
    cache = _use_build_cache(args)
    try:
        summary = run_study(study, args.out, show_progress=not args.quiet, execution=_execution(args, cache),
                            resume=args.resume)
    except Interrupted as error:
        return _interrupted(error, args)
    if not args.quiet:
        print(f"{study.name}: {study.kind}, {summary['elapsed_s']:.1f} s, all converged: {summary['all_converged']}")
        print(f"wrote {Path(args.out)}")
    return EXIT_OK if summary["all_converged"] else EXIT_NOT_CONVERGED


def _add_execution_flags(parser: argparse.ArgumentParser, resume: bool = True) -> None:
    parser.add_argument("--workers", type=int, default=None,
                        help="local worker processes for independent pieces (default: the cores available)")
    parser.add_argument("--scheduler", default=None, metavar="ADDRESS",
                        help="run the pieces on a Dask distributed cluster (tcp://host:port; pip install \".[cluster]\")")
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
    args.execution = _execution(args, _use_build_cache(args))
    try:
        return run(args)
    except KeyboardInterrupt:  # the workers are stopped by the executor; results are written only at the end
        print(f"interrupted: {args.command} stopped before writing its results; run it again to finish", file=sys.stderr)
        return EXIT_INTERRUPTED


def explore_command(args: argparse.Namespace) -> int:
    """Serve the explorer page for a scenario on 127.0.0.1 until Ctrl-C (exit 130)."""
    from tdcr_nlp.scenario import load_scenario

    try:
        scenario = load_scenario(args.scenario)
    except ScenarioError as error:
        print(str(error), file=sys.stderr)
        return EXIT_INVALID
    from tdcr_nlp.explorer import ExplorerSession, build_app, make_server

    _use_build_cache(args)
    session = ExplorerSession(scenario)
    server = make_server(build_app(session), args.port)
    print(f"explorer of {scenario.name}: http://{server.host}:{server.port}/ (Ctrl-C to stop)", flush=True)
    try:
        server.serve_forever()  # werkzeug's server returns from here on Ctrl-C (it catches KeyboardInterrupt)
    except KeyboardInterrupt:
        pass
    finally:
        server.server_close()
    return 130


def build_parser() -> argparse.ArgumentParser:
    """The argument parser of ``tdcr-nlp``."""
    parser = argparse.ArgumentParser(prog="tdcr-nlp", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True)
    solve = sub.add_parser("solve", help="solve a scenario's sequence and write DIR/result.json")
    solve.add_argument("scenario", help="scenario YAML file")
    solve.add_argument("--out", required=True, help="output directory")
    solve.add_argument("--no-plots", action="store_true", help="skip the shape figures")
    solve.add_argument("--quiet", action="store_true", help="no summary on stdout")
    solve.add_argument("--no-cache", action="store_true", help="do not keep built model Functions on disk")
    solve.set_defaults(handler=solve_command)
    study = sub.add_parser("study", help="run a study configuration (configs/studies/*.yaml)")
    study.add_argument("config", help="study YAML file")
    study.add_argument("--out", required=True, help="output directory")
    study.add_argument("--quiet", action="store_true", help="no progress or summary")
    study.add_argument("--no-cache", action="store_true", help="do not keep built model Functions on disk")
    _add_execution_flags(study)
    study.set_defaults(handler=study_command)
    for command, text in INVERSE_COMMANDS.items():
        inverse = sub.add_parser(command, help=text)
        inverse.add_argument("config", help="inverse-problem YAML file (configs/inverse/*.yaml)")
        inverse.add_argument("--out", required=True, help="output directory")
        inverse.add_argument("--quiet", action="store_true", help="no progress or summary")
        inverse.add_argument("--no-cache", action="store_true", help="do not keep built model Functions on disk")
        _add_execution_flags(inverse, resume=False)
        inverse.set_defaults(handler=inverse_command)
    explore = sub.add_parser("explore", help="a local page to move tendons and locks live (127.0.0.1 only)")
    explore.add_argument("scenario", help="scenario YAML file (the explorer starts where its sequence ends)")
    explore.add_argument("--port", type=int, default=8050, help="port on 127.0.0.1 (0: any free port)")
    explore.add_argument("--no-cache", action="store_true", help="do not keep built model Functions on disk")
    explore.set_defaults(handler=explore_command)
    validate = sub.add_parser("validate", help="check scenario files without solving")
    validate.add_argument("scenarios", nargs="+")
    validate.set_defaults(handler=validate_command)
    return parser


def main(argv: list[str] | None = None) -> int:
    """Entry point of the ``tdcr-nlp`` console script."""
    np.set_printoptions(precision=4)
    args = build_parser().parse_args(argv)
    try:
        return int(args.handler(args))
    except BrokenPipeError:  # stdout closed early (e.g. piped into head): not an error of the solve
        sys.stderr.close()
        return EXIT_OK


if __name__ == "__main__":
    sys.exit(main())
