"""Exception types of tdcr_nlp (layer 0): one family under :class:`TdcrError`.

* ``TdcrError`` - the base of every error tdcr_nlp raises on purpose;
  * ``InputError`` - input the library cannot use (also a ``ValueError``):
    * ``ModelError`` - a robot, load or model option that cannot be modelled;
    * ``OptionsError`` - a solver, inverse-problem, executor or study option outside its range;
    * ``ScenarioError`` - an invalid scenario, study or inverse-problem file, every problem listed (CLI exit 2);
  * ``OutputError`` - an output path that cannot be used (CLI exit 2);
  * ``ConvergenceError`` - ``raise_for_status`` on a result that did not converge (CLI exit 1).

The command line validates every file before it solves, so a ``ModelError`` or ``OptionsError`` that reaches it
is an internal error (exit 3, like any other exception). Library callers catch ``TdcrError``.
"""

from __future__ import annotations

import contextlib
import signal


class TdcrError(Exception):
    """Base class of every error raised on purpose by tdcr_nlp."""


class InputError(TdcrError, ValueError):
    """Input the library cannot use (a value out of its range, a wrong shape, an unknown name); a ``ValueError``
    too, so that ``except ValueError`` keeps catching bad input."""


class ModelError(InputError):
    """A robot, load or model option that cannot be modelled (programming-level input checks)."""


class OptionsError(InputError):
    """A solver, inverse-problem, executor or study option outside its range."""


class ScenarioError(InputError):
    """An invalid scenario file; ``problems`` lists every problem, one line each."""

    def __init__(self, source: str, problems: list[str]):
        self.source = source
        self.problems = list(problems)
        count = len(self.problems)
        header = f"{source}: {count} problem{'s' if count != 1 else ''}"
        super().__init__("\n".join([header] + ["  " + p for p in self.problems]))


class ConvergenceError(TdcrError):
    """Raised by ``raise_for_status`` on a result that did not converge."""


class OutputError(TdcrError):
    """An output path that cannot be used (the CLI's exit 2: checked before anything is solved)."""


# Interrupts. CasADi turns a Ctrl-C inside a rootfinder into a RuntimeError mentioning KeyboardInterrupt, and
# IPOPT into a failed return status, so a caught interrupt can look like a failed solve. The command line installs
# :func:`count_interrupt` as the SIGINT handler; solvers compare :func:`interrupt_count` before and after a call
# and re-raise the interrupt that CasADi absorbed.
_INTERRUPTS = [0]


def interrupt_count() -> int:
    """How many SIGINTs :func:`count_interrupt` has seen in this process."""
    return _INTERRUPTS[0]


def count_interrupt(signum=None, frame=None) -> None:
    """SIGINT handler: count the interrupt, then raise KeyboardInterrupt as Python's default handler does."""
    _INTERRUPTS[0] += 1
    raise KeyboardInterrupt


@contextlib.contextmanager
def counted_interrupts(take_over: bool = False, then_ignore: bool = False):
    """SIGINT counted (so solvers can re-raise one CasADi absorbed) while the command runs.

    The handler is installed over Python's default one, or over any handler with ``take_over`` (the console
    entry point's start-up handler). With ``then_ignore`` it is replaced by ``SIG_IGN`` on the way out, in one
    swap: a Ctrl-C just after the command has finished then cannot end the process by a traceback (the console
    script; in-process callers keep their own handler).
    """
    previous = signal.getsignal(signal.SIGINT)
    installed = False
    if take_over or previous is signal.default_int_handler:
        try:
            signal.signal(signal.SIGINT, count_interrupt)
            installed = True
        except ValueError:  # not the main thread: leave the handler alone
            pass
    try:
        yield
    finally:
        if installed:
            signal.signal(signal.SIGINT, signal.SIG_IGN if then_ignore else previous)


def is_interrupt(error: BaseException) -> bool:
    """Whether a CasADi RuntimeError is a Ctrl-C that CasADi caught and re-raised as an error."""
    return isinstance(error, KeyboardInterrupt) or "KeyboardInterrupt" in str(error)
