"""The ``tdcr-nlp`` command's entry point (also ``python -m tdcr_nlp``), free of heavy imports.

Loading numpy, CasADi and the package takes about half a second. A Ctrl-C in that time would end the process with
a Python traceback; here it exits 130 with one line, as a Ctrl-C during a run does (:mod:`tdcr_nlp.cli`).
"""

from __future__ import annotations

import signal
import sys

START_INTERRUPTED = "interrupted while starting: nothing was solved or written"


def interrupted_while_starting(signum, frame) -> None:
    sys.stderr.write(f"{START_INTERRUPTED}\n")
    sys.stderr.flush()
    raise SystemExit(130)


def console_main() -> int:
    """Install the start-up Ctrl-C handler, import the command line, restore the handler, run it."""
    previous = signal.signal(signal.SIGINT, interrupted_while_starting)
    from tdcr_nlp.cli import console_main as run_command  # the heavy imports

    signal.signal(signal.SIGINT, previous)
    return run_command()
