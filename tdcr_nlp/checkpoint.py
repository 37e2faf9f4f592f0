"""Resumable runs of independent pieces (layer 5): an SQLite checkpoint, one transaction per finished piece.

:func:`run_resumable` runs a study's pieces through :func:`tdcr_nlp.analysis.executor.execute` and stores
every finished piece's output in ``OUT/checkpoint.sqlite`` (:class:`tdcr_nlp.results_io.CheckpointStore`, the
SQLite file; table ``pieces``: piece index, pickled :class:`~tdcr_nlp.analysis.executor.PieceOutput`) in its own
committed transaction, so a ``kill -9`` at any
moment loses at most the pieces still running. ``resume=True`` checks that the checkpoint belongs to the same
work (a fingerprint of the pieces themselves, stored in table ``meta``) and runs only the missing pieces. The
outputs are assembled in piece order from the checkpoint, so an interrupted-and-resumed run writes the same
bytes as an uninterrupted one, whatever ran where.

Ctrl-C stops between pieces (:class:`~tdcr_nlp.analysis.executor.StopFlag`); :class:`Interrupted` is raised
after the finished pieces' rows were written to ``rows.csv`` (and their timings to ``timings.csv``).
"""

from __future__ import annotations

import hashlib
import os
import pickle
from pathlib import Path
from typing import Any
from collections.abc import Callable, Sequence

from tdcr_nlp import __version__
from tdcr_nlp.analysis.executor import ExecutorOptions, PieceOutput, StopFlag, execute
from tdcr_nlp.progress import Progress
from tdcr_nlp.results_io import CheckpointStore, write_csv


class Interrupted(Exception):
    """A run stopped by Ctrl-C; ``finished`` of ``total`` pieces are kept in the checkpoint in ``out``."""

    def __init__(self, finished: int, total: int, out: Path):
        self.finished, self.total, self.out = finished, total, out
        super().__init__(f"interrupted: {finished} of {total} pieces finished")


def fingerprint(kind: str, pieces: Sequence[Any]) -> str:
    """A hash of the work itself: the kind, every piece (its full settings) and the package version."""
    digest = hashlib.sha256(f"{kind}\n{__version__}\n".encode())
    for piece in pieces:
        digest.update(pickle.dumps(piece, protocol=4))
    return digest.hexdigest()


def run_resumable(
    kind: str,
    function: Callable[[Any], PieceOutput],
    pieces: Sequence[Any],
    out: str | os.PathLike,
    execution: ExecutorOptions,
    *,
    resume: bool = False,
    unit: str = "piece",
    show_progress: bool = True,
) -> list[PieceOutput]:
    """Every piece's output in piece order, run through the executor with an SQLite checkpoint in ``out``.

    Raises
    ------
    Interrupted
        Ctrl-C: the finished pieces are in the checkpoint and their rows in ``out/rows.csv``.
    """
    out = Path(out)
    checkpoint = CheckpointStore(out, fingerprint(kind, pieces), len(pieces), resume)
    try:
        outputs = checkpoint.finished()
        progress = Progress(len(pieces), initial=len(outputs), unit=unit, label=kind, enabled=show_progress)

        def done(index: int, output: PieceOutput) -> None:
            checkpoint.store(index, output)
            outputs[index] = output
            progress.update(output.message)

        with StopFlag() as stop:
            complete = execute(function, pieces, options=execution, skip=set(outputs), on_done=done, stop=stop)
        progress.close()
        ordered = [outputs[i] for i in sorted(outputs)]
        if not complete:
            write_rows(out, ordered)
            raise Interrupted(len(ordered), len(pieces), out)
        return ordered
    finally:
        checkpoint.close()


def write_rows(out: Path, outputs: Sequence[PieceOutput]) -> None:
    """``rows.csv`` (the pieces' rows in order) and ``timings.csv`` (one line per piece)."""
    write_csv(out / "rows.csv", [row for output in outputs for row in output.rows])
    write_csv(out / "timings.csv", [output.timings for output in outputs])
