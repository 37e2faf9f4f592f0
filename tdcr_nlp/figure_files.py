"""The shape figures of ``tdcr-nlp solve``, drawn while the command goes on (layer 5, beside
:mod:`tdcr_nlp.results_io`, whose atomic :func:`~tdcr_nlp.results_io.write_bytes` writes them).

:class:`ShapeFigures` hands each solved step's geometry to a forked child process that imports matplotlib and
draws the PNG meanwhile, where the system allows it; otherwise, or for any figure the child did not deliver, it
draws here. The bytes are those of ``save_figure(path, plot_step(step, title))`` either way.
"""

from __future__ import annotations

import contextlib
import io
import os
import signal
import time
from pathlib import Path
from typing import TYPE_CHECKING

from tdcr_nlp.forking import can_fork, pipe, start_forked

if TYPE_CHECKING:
    from tdcr_nlp.analysis.sequence import StepResult


def _png(figure) -> bytes:
    """A matplotlib figure as PNG bytes (at its own dpi), exactly what :func:`save_figure` writes."""
    buffer = io.BytesIO()
    figure.savefig(buffer, format="png", dpi="figure")
    return buffer.getvalue()


def _skip_artist_set_docstrings() -> None:
    """In the figure process only, which draws PNGs and exits: no ``set()`` signature and docstring for each
    Artist class matplotlib defines. matplotlib composes them by introspecting every property setter of its
    100-odd Artist classes as it imports them, 0.1-0.3 s of its 0.5 s import here, and nothing in this process
    reads them (docs/benchmarks.md, "The figure process skips matplotlib's set() docstrings"). ``set()`` itself
    is unchanged (each class keeps a parent's, which calls ``Artist.set``), and so are the figures' bytes. Where a
    matplotlib version has no such hook, nothing is skipped."""
    import matplotlib.artist

    if hasattr(matplotlib.artist.Artist, "_update_set_signature_and_docstring"):
        matplotlib.artist.Artist._update_set_signature_and_docstring = classmethod(lambda cls: None)


def _draw_shapes(connection, parent_end) -> None:
    """The figure process: import matplotlib (while the parent solves), then draw every ``(name, geometry,
    heading)`` it is sent into PNG bytes, and send them all back when asked (``"collect"``); a figure that fails
    is sent as None (the parent draws it itself, so an error is reported there)."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # a Ctrl-C is the parent's to handle; it ends this process
    parent_end.close()  # so that the parent's end closing (it exits, however) ends this process
    try:
        _skip_artist_set_docstrings()
        from tdcr_nlp.plotting import shape_figure

        drawn: dict[str, bytes | None] = {}
        while True:
            message = connection.recv()
            if message is None:
                return
            if message == "collect":
                connection.send(drawn)
                continue
            name, geometry, heading = message
            try:
                drawn[name] = _png(shape_figure(geometry, heading))
            except Exception:  # noqa: BLE001 - drawn again in the parent, where the error is reported
                drawn[name] = None
    except BaseException:  # noqa: BLE001 - the parent gone or stopping (EOF, broken pipe, a signal): end quietly;
        return  # whatever was not delivered is drawn by the parent


def _start_figure_process() -> tuple:
    """``(process, connection)`` of a new figure process (:func:`_draw_shapes`), or ``(None, None)`` where there is
    none to be had: ``TDCR_NLP_FIGURE_PROCESS=0``, more than one thread (a fork would copy their locks), no
    ``fork`` start method, or no process."""
    if os.environ.get("TDCR_NLP_FIGURE_PROCESS", "1") == "0" or not can_fork():
        return None, None
    parent, child = pipe()
    process = start_forked(_draw_shapes, (child, parent), name="tdcr-nlp figures", daemon=True)
    child.close()
    if process is None:  # no process to be had: draw here
        parent.close()
        return None, None
    return process, parent


_EARLY: list[tuple] = []  # a figure process started before the heavy imports (start_early), for the next ShapeFigures


def start_early() -> None:
    """Start the figure process now, for the next :class:`ShapeFigures` to take over: called by the ``tdcr-nlp``
    entry point before it imports numpy, CasADi and the package (about 0.25 s), when the command line asks for
    ``solve`` with figures, so that the child imports matplotlib meanwhile instead of after them. A process
    nobody takes over ends with this one (it is a daemon, and its end of the pipe closes)."""
    if not _EARLY:
        process, connection = _start_figure_process()
        if process is not None:
            _EARLY.append((process, connection))


class ShapeFigures:
    """The shape figures of a solve (:func:`tdcr_nlp.plotting.plot_step`, PNG), drawn while the command goes on.

    :meth:`add` hands over a solved step (its geometry and heading are computed here, where the model's Functions
    are); :meth:`write` writes every figure added as ``out/<name>``, atomically, and returns the paths. When this
    process runs one thread and the system can ``fork`` (and ``TDCR_NLP_FIGURE_PROCESS`` is not ``0``), the
    constructor takes over the child that :func:`start_early` started, or starts one; that child imports
    matplotlib meanwhile and draws each figure when it is added, so that both overlap the solve where a core is
    free (about 0.4 s and 0.2 s of CPU per figure on a shared 2-core machine; docs/benchmarks.md, "Start-up of
    tdcr-nlp solve"). Otherwise, or for any figure the child did not deliver, :meth:`write` draws it here.
    Either way the bytes are those of ``save_figure(path, plot_step(step, title))``. :meth:`close` ends the
    child (also done by :meth:`write`).
    """

    def __init__(self) -> None:
        self._added: dict[str, tuple] = {}
        self._process, self._connection = _EARLY.pop() if _EARLY else _start_figure_process()

    @property
    def child_pid(self) -> int | None:
        """The process id of the figure process, None when the figures are drawn in this one."""
        return None if self._process is None else self._process.pid

    @property
    def names(self) -> set[str]:
        """The file names of the figures added so far."""
        return set(self._added)

    def add(self, name: str, step: StepResult, title: str) -> None:
        """The figure ``name`` (e.g. ``shape_step1.png``) of a solved step, titled ``title``."""
        from tdcr_nlp.scene_geometry import shape_heading, step_geometry

        figure = (step_geometry(step), shape_heading(step, title))
        self._added[name] = figure
        if self._connection is not None:
            try:
                self._connection.send((name, *figure))
            except OSError:  # the child is gone: write() draws here
                self.close()

    def _collect(self) -> dict:
        """What the child drew (name -> PNG bytes or None), {} when it is gone; then the child is ended."""
        drawn: dict = {}
        if self._connection is not None and self._process is not None:
            try:
                self._connection.send("collect")
                deadline = time.monotonic() + 60.0 + 10.0 * len(self._added)  # a child that hangs is left
                while not self._connection.poll(0.2):
                    if not self._process.is_alive() or time.monotonic() > deadline:
                        break
                else:
                    drawn = self._connection.recv()
            except (OSError, EOFError):
                drawn = {}
        self.close()
        return drawn

    def write(self, out: Path) -> list[Path]:
        """Write every figure added as ``out/<name>`` (atomically); returns the paths."""
        from tdcr_nlp.results_io import write_bytes  # (numpy, CasADi: not imported before the figure process starts)

        drawn = self._collect()
        written = []
        for name, (geometry, heading) in self._added.items():
            data = drawn.get(name)
            if data is None:
                from tdcr_nlp.plotting import shape_figure

                data = _png(shape_figure(geometry, heading))
            written.append(write_bytes(out / name, data))
        return written

    def close(self) -> None:
        """End the figure process (nothing more is drawn there)."""
        connection, process = self._connection, self._process
        self._connection = self._process = None
        if connection is not None:
            with contextlib.suppress(OSError):
                connection.send(None)
            connection.close()
        if process is not None:  # idle after a collect, it ends at once; a figure it is drawing is not wanted
            process.join(timeout=0.5)
            if process.is_alive():
                process.terminate()
                process.join(timeout=1.0)
