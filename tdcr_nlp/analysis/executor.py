"""One executor for every study and inverse command that runs independent pieces (layer 4).

A *piece* is a picklable task (a scene, a lock layout, a lock order) and a module-level function that turns it
into a :class:`PieceOutput`. :func:`execute` runs the pieces

* in this process (``workers=1``),
* in local worker processes (``workers=N``; :mod:`multiprocessing` with the ``spawn`` start method, so a
  worker never inherits a half-initialised CasADi or BLAS state), or
* on a Dask distributed cluster (``scheduler="tcp://host:port"``; the optional ``distributed`` package,
  ``pip install ".[cluster]"``).

Results do not depend on where they ran: a piece function must not let one piece's solver state reach the
next (the study functions make their stateful back-ends, such as the chord solver's stored Jacobian, per
piece; built models and stateless solver objects are shared), and the caller receives each output with its
piece index and assembles them in index order (tests/test_executor.py checks the bytes). Workers share built models
through the on-disk build cache (:func:`tdcr_nlp.solve.disk_cache.set_build_cache`): the directory is handed to
every worker, so a model is built once per machine, then loaded.

Stopping: :class:`StopFlag` turns the first Ctrl-C into a request that the loop honours between pieces (the
local workers ignore SIGINT and are terminated; cluster futures are cancelled); the caller keeps what finished.
"""

from __future__ import annotations

import multiprocessing
import os
import signal
import threading
import time
from dataclasses import dataclass, field
from typing import Any
from collections.abc import Callable, Iterable, Sequence

from tdcr_nlp.errors import OptionsError

POLL_S = 0.2  # how often a waiting loop looks at the stop flag


def available_cores() -> int:
    """Cores this process may run on (its CPU affinity), at least 1."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # not on Linux
        return max(1, os.cpu_count() or 1)


@dataclass(frozen=True)
class ExecutorOptions:
    """Where pieces run.

    Attributes
    ----------
    workers : int or None
        Local worker processes; None: :func:`available_cores`. 1 runs in this process.
    scheduler : str or None
        Address of a Dask distributed scheduler (``tcp://host:port``); when given, ``workers`` is ignored.
    build_cache : str or None
        Directory of the on-disk build cache handed to every worker (None: each worker builds in memory).
    """

    workers: int | None = None
    scheduler: str | None = None
    build_cache: str | None = None

    def __post_init__(self) -> None:
        if self.workers is not None and self.workers < 1:
            raise OptionsError(f"workers must be >= 1; got {self.workers}")

    @property
    def where(self) -> str:
        """A short description for progress lines and timing files."""
        if self.scheduler:
            return f"Dask scheduler {self.scheduler}"
        workers = self.workers or available_cores()
        return "this process" if workers == 1 else f"{workers} local worker processes"


# ``progress(done, total, message)``: how every study and inverse search reports its pieces (the command line's
# tdcr_nlp.progress.Progress is one)
Progress = Callable[[int, int, str], None]


@dataclass(frozen=True)
class PieceOutput:
    """What one piece produced: tidy rows (location-independent) and its timings [s] (kept apart)."""

    rows: tuple[dict, ...]
    timings: dict = field(default_factory=dict)
    message: str = ""


class StopFlag:
    """Ctrl-C as a request: the first SIGINT sets the flag (the loop stops between pieces), a second one
    raises KeyboardInterrupt as usual. Use as a context manager around the loop (main thread only)."""

    def __init__(self) -> None:
        self.requested = False
        self._previous: Any = None  # the SIGINT handler before __enter__

    def _handler(self, signum, frame) -> None:
        if self.requested:
            raise KeyboardInterrupt
        self.requested = True

    def __enter__(self) -> StopFlag:
        if threading.current_thread() is threading.main_thread():
            self._previous = signal.signal(signal.SIGINT, self._handler)
        return self

    def __exit__(self, *exc) -> None:
        if self._previous is not None:
            signal.signal(signal.SIGINT, self._previous)
            self._previous = None


def _prepare_worker(build_cache: str | None, note_compiles: bool = False) -> None:
    """Process set-up of a worker: the shared build cache; SIGINT is the parent's business; ``note_compiles``:
    note the compiled libraries it misses, for the parent's background compile (:func:`_call_noting`)."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    _use_cache(build_cache)
    if note_compiles:
        from tdcr_nlp.solve.compiled import set_background_compiles

        set_background_compiles(True)


_WORKER_CACHE: list = ["unset"]


def _use_cache(build_cache: str | None) -> None:
    if _WORKER_CACHE[0] == build_cache:
        return
    from tdcr_nlp.solve.disk_cache import set_build_cache

    set_build_cache(build_cache)
    _WORKER_CACHE[0] = build_cache


def _call(job: tuple[Callable, int, Any]) -> tuple[int, PieceOutput]:
    function, index, piece = job
    return index, function(piece)


def _call_noting(job: tuple[Callable, int, Any]) -> tuple[int, PieceOutput, dict]:
    """:func:`_call` in a local worker, with the libraries it noted for a background compile."""
    from tdcr_nlp.solve.compiled import take_noted_compiles

    index, output = _call(job)
    return index, output, take_noted_compiles()


def _call_on_cluster(function: Callable, build_cache: str | None, index: int, piece: Any) -> tuple[int, PieceOutput]:
    _use_cache(build_cache)
    return index, function(piece)


def connect(scheduler: str, timeout_s: float = 5.0):
    """A ``distributed.Client`` of the scheduler at ``scheduler``.

    Raises
    ------
    ImportError
        ``distributed`` is not installed.
    OSError
        Nothing answered at that address within ``timeout_s``.
    """
    from distributed import Client

    try:
        return Client(scheduler, timeout=f"{timeout_s}s", set_as_default=False)
    except (OSError, TimeoutError) as error:
        raise OSError(str(error) or type(error).__name__) from error


def execute(
    function: Callable[[Any], Any],
    pieces: Sequence[Any],
    *,
    options: ExecutorOptions = ExecutorOptions(workers=1),
    skip: Iterable[int] = (),
    on_done: Callable[[int, Any], None] | None = None,
    stop: StopFlag | None = None,
) -> bool:
    """Run ``function(pieces[i])`` for every ``i`` not in ``skip``; call ``on_done(i, output)`` in this process
    as each finishes (in completion order).

    Returns True when every piece ran, False when ``stop`` was requested first (the pieces finished by then
    were all passed to ``on_done``).
    """
    skipped = set(skip)
    todo = [(function, i, piece) for i, piece in enumerate(pieces) if i not in skipped]
    stop = stop or StopFlag()
    on_done = on_done or (lambda index, output: None)
    if not todo:
        return True
    if options.scheduler:
        return _execute_on_cluster(todo, options, on_done, stop)
    workers = min(options.workers or available_cores(), len(todo))
    if workers == 1:
        for job in todo:
            if stop.requested:
                return False
            on_done(*_call(job))
        return not stop.requested
    os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")  # one BLAS thread per worker process
    context = multiprocessing.get_context("spawn")
    from tdcr_nlp.solve.compiled import background_compiles_on, note_compiles

    pool = context.Pool(workers, initializer=_prepare_worker, initargs=(options.build_cache, background_compiles_on()))
    try:
        results = pool.imap_unordered(_call_noting, todo, chunksize=1)
        for _ in range(len(todo)):
            while True:
                if stop.requested:
                    return False
                try:
                    index, output, noted = results.next(timeout=POLL_S)
                    note_compiles(noted)
                    break
                except multiprocessing.TimeoutError:
                    continue
            on_done(index, output)
        return True
    finally:
        pool.terminate()
        pool.join()


def _execute_on_cluster(todo, options: ExecutorOptions, on_done, stop: StopFlag) -> bool:
    from distributed import as_completed

    assert options.scheduler is not None  # the cluster path runs only with a scheduler
    client = connect(options.scheduler)
    try:
        futures = [client.submit(_call_on_cluster, function, options.build_cache, index, piece, pure=False)
                   for function, index, piece in todo]
        finished = as_completed(futures, loop=client.loop)
        while not finished.is_empty():
            if stop.requested:
                client.cancel(futures)
                return False
            if not finished.has_ready():
                time.sleep(POLL_S)
                continue
            for future in finished.next_batch(block=False):
                on_done(*future.result())
        return True
    finally:
        client.close()
