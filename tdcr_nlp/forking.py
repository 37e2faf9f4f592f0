"""Forked child processes (layer 0: the figure process of :mod:`tdcr_nlp.figure_files` and the cache stores of
:mod:`tdcr_nlp.solve.store_beside` start theirs here).

A child is forked, never spawned: it inherits what this process built (CasADi Functions, the package's imports)
without pickling anything. A fork is only safe with one thread (a fork copies the other threads' locks, not the
threads), so :func:`start_forked` forks only then, and flushes this process's standard streams first, so that the
child does not write their buffered text again.
"""

from __future__ import annotations

import multiprocessing
import sys
import threading
from collections.abc import Callable
from multiprocessing.process import BaseProcess


def can_fork() -> bool:
    """Whether a child can be forked safely here: the ``fork`` start method exists and this process runs one
    thread."""
    return "fork" in multiprocessing.get_all_start_methods() and threading.active_count() == 1


def start_forked(target: Callable[..., object], args: tuple, *, name: str, daemon: bool) -> BaseProcess | None:
    """A started child process running ``target(*args)``, or None where none can be had (:func:`can_fork` is
    false, or the system refuses a process)."""
    if not can_fork():
        return None
    sys.stdout.flush()
    sys.stderr.flush()
    process = multiprocessing.get_context("fork").Process(target=target, args=args, name=name, daemon=daemon)
    try:
        process.start()
    except OSError:
        return None
    return process


def pipe() -> tuple:
    """``(this end, the child's end)`` of a duplex pipe for :func:`start_forked`'s child."""
    return multiprocessing.get_context("fork").Pipe()
