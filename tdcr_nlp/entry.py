"""The ``tdcr-nlp`` command's entry point (also ``python -m tdcr_nlp``), free of heavy imports.

Loading numpy, CasADi and the package takes about half a second. A Ctrl-C in that time would end the process with
a Python traceback; here it exits 130 with one line, as a Ctrl-C during a run does (:mod:`tdcr_nlp.cli`).

When the command has returned and every exit handler has run (the waits for cache stores, multiprocessing's
cleanup of child processes, temporary folders), :func:`main` ends the process without the interpreter's
teardown: freeing the loaded CasADi graphs one by one took 0.1 s after a `solve` and 0.7 s after a `same-shape`
(docs/benchmarks.md, "The command ends without the interpreter's teardown"). Everything the command writes is
closed by then (every file is written through a ``with`` block, every study checkpoint committed and closed).
:func:`main` also keeps the standard streams usable once their reader has gone (``tdcr-nlp solve ... | head -1``):
what is written after that is discarded, and the command goes on to write its results.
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


class UntilTheReaderLeaves:
    """A standard stream that, once its reader has gone (a broken pipe: ``tdcr-nlp solve ... | head -1``),
    discards what is written instead of raising, so that the command goes on and writes its results; the file
    descriptor then points at ``os.devnull``, so that no later flush fails either."""

    def __init__(self, stream):
        self._stream = stream
        self._gone = False

    def _leave(self) -> None:
        self._gone = True
        try:
            devnull = os.open(os.devnull, os.O_WRONLY)
            os.dup2(devnull, self._stream.fileno())
            os.close(devnull)
        except (OSError, ValueError):  # no file descriptor to point elsewhere: writes are discarded here anyway
            pass

    def write(self, text: str) -> int:
        if not self._gone:
            try:
                return self._stream.write(text)
            except BrokenPipeError:
                self._leave()
        return len(text)

    def flush(self) -> None:
        if not self._gone:
            try:
                self._stream.flush()
            except BrokenPipeError:
                self._leave()

    def __getattr__(self, name: str):
        return getattr(self._stream, name)


_RETURNED: list[int] = []  # the exit code console_main returned (main's ending applies only then)


def main() -> int:
    """The ``tdcr-nlp`` console script and ``python -m tdcr_nlp``: :func:`console_main` with the process's
    standard streams kept usable after their reader has gone (:class:`UntilTheReaderLeaves`), and its exit code,
    which the caller passes to ``sys.exit``; the process then ends without the interpreter's teardown
    (:func:`_end_without_teardown`, see the module docstring)."""
    sys.stdout = UntilTheReaderLeaves(sys.stdout)  # type: ignore[assignment]
    sys.stderr = UntilTheReaderLeaves(sys.stderr)  # type: ignore[assignment]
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
