"""Cache entries written beside the build (layer 3): a forked child serialises, compresses and stores a large
core's Functions (:func:`tdcr_nlp.solve.disk_cache.store_functions`) while the process that built them goes on.

Storing a 128-disk core takes about as long as building it, almost all of it CasADi's ``Function.serialize``
(docs/benchmarks.md, "Stored beside the build"). The entry appears atomically when the child is done, as every
entry does (:meth:`~tdcr_nlp.solve.disk_cache.DiskCache.store`); a lookup of an entry still being written waits
for it, and the process waits for its children when it exits.
"""

from __future__ import annotations

import atexit
import multiprocessing
import os
import signal
import sys

from tdcr_nlp.forking import start_forked
from tdcr_nlp.solve.disk_cache import DiskCache, store_functions

# entries being written by a forked child (store_functions_beside): (namespace, key) -> (the pid of the process
# that started it, the child); a process forked later inherits the table, but only its creator may wait for a child
_BESIDE: dict[tuple[str, str], tuple[int, multiprocessing.process.BaseProcess]] = {}
_AT_EXIT: list[bool] = []  # [True] once wait_for_stores is registered to run at exit


def _store_in_child(cache: DiskCache, namespace: str, key: str, functions: dict) -> None:
    """The child of :func:`store_functions_beside`: a Ctrl-C ends it (with the command it belongs to)."""
    signal.signal(signal.SIGINT, signal.SIG_DFL)
    try:
        stored = store_functions(cache, namespace, key, functions) is not None
    except Exception:  # noqa: BLE001 - a failed store (the entry is built again next time), never a traceback
        stored = False
    if not stored:
        sys.exit(1)


def store_functions_beside(cache: DiskCache, namespace: str, key: str, functions: dict) -> bool:
    """:func:`store_functions` in a forked child process, so that this one goes on while the entry is serialised
    and compressed (about 1.3 s for a 128-disk core, most of its first build otherwise); True when a child took
    it, False where none could (more than one thread: a fork would copy their locks; no ``fork``), and the caller
    stores it itself. The entry appears atomically when the child is done; :func:`wait_for_stores` waits for it,
    and runs when this process exits, so that an ended command has written its entries. A Ctrl-C ends the child
    with the command; its half-written ``.tmp`` folder is removed by a later store."""
    if not cache.usable:
        return False
    _reap(block=False)
    process = start_forked(_store_in_child, (cache, namespace, key, functions), name="tdcr-nlp cache store",
                           daemon=False)
    if process is None:
        return False
    if not _AT_EXIT:
        atexit.register(wait_for_stores)
        _AT_EXIT.append(True)
    _BESIDE[(namespace, key)] = (os.getpid(), process)
    return True


def _reap(block: bool, entries: set | None = None) -> None:
    """Forget the children of :func:`store_functions_beside` that have ended (``block``: wait for them), all of
    them or those writing ``entries``."""
    for entry, (creator, process) in list(_BESIDE.items()):
        if creator != os.getpid():  # inherited through a fork: another process's child
            _BESIDE.pop(entry, None)
            continue
        if entries is not None and entry not in entries:
            continue
        if block:
            process.join()
        if not process.is_alive():
            _BESIDE.pop(entry, None)


def wait_for_stores(entries: set | None = None) -> None:
    """Wait until the entries stored beside (:func:`store_functions_beside`) are written: every one, or those
    ``(namespace, key)`` in ``entries``."""
    _reap(block=True, entries=entries)


def pending() -> int:
    """How many entries children of this process are still writing."""
    _reap(block=False)
    return sum(1 for creator, _ in _BESIDE.values() if creator == os.getpid())
