"""The ``tdcr-nlp`` command's entry point (also ``python -m tdcr_nlp``), free of heavy imports.

Loading numpy, CasADi and the package takes about half a second. A Ctrl-C in that time would end the process with
a Python traceback; here it exits 130 with one line, as a Ctrl-C during a run does (:mod:`tdcr_nlp.cli`).

When the command has returned and every exit handler has run (the waits for cache stores, multiprocessing's
cleanup of child processes, temporary folders), :func:`main` ends the process without the interpreter's
teardown: freeing the loaded CasADi graphs one by one took 0.1 s after a `solve` and 0.7 s after a `same-shape`
(docs/benchmarks.md, "The command ends without the interpreter's teardown"). Everything the command writes is
closed by then (every file is written through a ``with`` block, every study checkpoint committed and closed).
"""

from __future__ import annotations

import atexit
import os
import signal
import sys

START_INTERRUPTED = "interrupted while starting: nothing was solved or written"
INTERRUPTED_BETWEEN = ("interrupted between the command line's steps (while starting, or while keeping what had "
                       "finished): what was written is kept")


def interrupted_while_starting(signum, frame) -> None:
    sys.stderr.write(f"{START_INTERRUPTED}\n")
    sys.stderr.flush()
    raise SystemExit(130)


def draws_shape_figures(arguments: list[str]) -> bool:
    """Whether the command line ``arguments`` is a ``solve`` that draws its shape figures (no ``--no-plots``, no
    help): a guess made before the parser is imported; a wrong one costs only an idle child process."""
    words = [word for word in arguments if not word.startswith("-")]
    flags = set(arguments)
    return bool(words) and words[0] == "solve" and not flags & {"--no-plots", "-h", "--help"}


_RETURNED: list[int] = []  # the exit code console_main returned (main's ending applies only then)


def main() -> int:
    """The ``tdcr-nlp`` console script and ``python -m tdcr_nlp``: :func:`console_main`, whose exit code the
    caller passes to ``sys.exit``; the process then ends without the interpreter's teardown
    (:func:`_end_without_teardown`, see the module docstring)."""
    atexit.register(_end_without_teardown)  # registered first, so it runs after every exit handler added later
    code = console_main()
    _RETURNED.append(code)
    return code


def _end_without_teardown() -> None:
    """The last exit handler: flush the standard streams and end the process with the command's exit code. Where
    console_main did not return (an exception or ``SystemExit`` left it), or a tracer runs (a debugger, coverage,
    whose own exit handlers were registered before this one), Python ends the process as usual."""
    if not _RETURNED or sys.gettrace() is not None or "coverage" in sys.modules:
        return
    for stream in (sys.stdout, sys.stderr):
        try:
            stream.flush()
        except (OSError, ValueError):  # a closed pipe or stream: nothing more can be shown
            pass
    os._exit(_RETURNED[0])


def console_main() -> int:
    """Install the start-up Ctrl-C handler, import the command line and run it; the command line replaces the
    handler with its own before it parses the arguments (:func:`tdcr_nlp.cli.main`)."""
    signal.signal(signal.SIGINT, interrupted_while_starting)
    if draws_shape_figures(sys.argv[1:]):
        from tdcr_nlp.figure_files import start_early

        start_early()  # matplotlib is imported there while the heavy imports run here
    from tdcr_nlp.cli import console_main as run_command  # the heavy imports

    try:
        return run_command()
    except KeyboardInterrupt:  # in the instant before the command line's handler takes over, or a second Ctrl-C
        sys.stderr.write(f"{INTERRUPTED_BETWEEN}\n")  # while the first one's results were being kept
        return 130
