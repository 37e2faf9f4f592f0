"""The compiled libraries' entries of the build cache (``compiled/`` of :mod:`tdcr_nlp.solve.disk_cache`): the
generated C source, the compiler's output, the verified entries and the markers of libraries being compiled in
the background. :mod:`tdcr_nlp.solve.compiled` generates the code and runs the compiler through these, and
touches no file itself.
"""

from __future__ import annotations

import hashlib
import os
import tempfile
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path

import casadi as ca

from tdcr_nlp.solve.disk_cache import default_root, function_key, shared_cache

LIBRARY = "library.so"
# The compiler's peak memory on CasADi's generated C grows with the source: at -O1, 200-290 bytes per byte of C
# for one straight-line function of 1.2-46 MB (4.25 GB for calibrate's 21 MB Gauss-Newton Function, 12 GB for an
# inverse NLP's 46 MB Hessian; docs/benchmarks.md, "Third session of 2026-12-25"). A library needing more than the
# memory available is not compiled (a swapping or killed compiler helps no one): its Functions stay in the VM.
COMPILE_MEMORY_PER_SOURCE_BYTE = 300
COMPILE_MEMORY_BASE = 200e6  # [bytes]


def available_memory() -> float | None:
    """Memory available to a new process [bytes] (Linux ``MemAvailable``), or None where unknown."""
    try:
        with open("/proc/meminfo", encoding="ascii") as meminfo:
            for line in meminfo:
                if line.startswith("MemAvailable:"):
                    return float(line.split()[1]) * 1024.0
    except (OSError, ValueError, IndexError):
        return None
    return None


def memory_refusal(source: Path) -> str | None:
    """Why the C file ``source`` is not compiled here (its compile would need more memory than is available,
    :data:`COMPILE_MEMORY_PER_SOURCE_BYTE`), or None."""
    size = source.stat().st_size
    needed = COMPILE_MEMORY_BASE + COMPILE_MEMORY_PER_SOURCE_BYTE * size
    available = available_memory()
    if available is None or needed <= available:
        return None
    return (f"not compiled: {size / 1e6:.0f} MB of C would need about {needed / 1e9:.1f} GB of memory to compile, "
            f"{available / 1e9:.1f} GB available")


class _BuildFailed(Exception):
    """The library's build reported an error (control flow of :func:`compiled_library`)."""


@dataclass(frozen=True)
class Library:
    """A shared library compiled from generated C code (:func:`compiled_library`).

    Attributes
    ----------
    path : Path or None
        The library file; None when the build failed.
    from_cache : bool
        Loaded from an intact ``compiled/`` entry (nothing compiled).
    key : str
        The entry name (the core's build key, or the SHA-256 of the C source, with the build's salt).
    failure : str
        What the build reported when it failed ("" otherwise).
    """

    path: Path | None
    from_cache: bool
    key: str
    failure: str = ""

    def discard(self, reason: str) -> None:
        """Remove the cache entry this library came from (it passed its checksum but does not load), with one
        warning line; the next use rebuilds it."""
        cache = shared_cache()
        if self.from_cache and cache is not None:
            cache.discard("compiled", self.key, reason)


COMPILING_MARKER_SECONDS = 1800.0  # a ``compiled/<key>.compiling`` marker younger than this: being compiled
# a ``compiled/<key>.failed`` marker younger than this: its last build failed (a compiler error, or not enough memory
# to compile it), so the background compile does not try it again before (``tdcr-nlp cache clear`` removes it)
FAILED_MARKER_SECONDS = 86400.0


def library_key(description) -> str:
    """The ``compiled/`` entry of a core's library known by what determines its code (``description``: the
    core's build key, the exported names, the generator's format, compiler and flags; the model's sources and the
    CasADi version are added), so that it is found without generating its C source."""
    return function_key("compiled", description)


def _marker(key: str, suffix: str) -> Path:
    return default_root() / "compiled" / f"{key}{suffix}"


def _set_marker(marker: Path, on: bool) -> None:
    if on:
        marker.parent.mkdir(parents=True, exist_ok=True)
        marker.touch()
    else:
        marker.unlink(missing_ok=True)


def mark_compiling(key: str, compiling: bool) -> None:
    """Create (``compiling``) or remove the marker that a process is compiling the library ``key``
    (:func:`being_compiled`); raises OSError when it cannot be created."""
    _set_marker(_marker(key, ".compiling"), compiling)


def compiles_in_progress(root: Path | None = None) -> list[str]:
    """The keys of the libraries marked as being compiled in the cache ``root`` (default:
    :func:`~tdcr_nlp.solve.disk_cache.default_root`; markers younger than :data:`COMPILING_MARKER_SECONDS`)."""
    return _marked(root, ".compiling", COMPILING_MARKER_SECONDS)


def failed_compiles(root: Path | None = None) -> list[str]:
    """The keys of the libraries whose last build failed less than :data:`FAILED_MARKER_SECONDS` ago."""
    return _marked(root, ".failed", FAILED_MARKER_SECONDS)


def recently_failed(key: str) -> bool:
    """Whether the last build of the library ``key`` failed less than :data:`FAILED_MARKER_SECONDS` ago."""
    return _young(_marker(key, ".failed"), FAILED_MARKER_SECONDS)


def _mark_failed(key: str, failed: bool) -> None:
    try:
        _set_marker(_marker(key, ".failed"), failed)
    except OSError:
        pass  # a read-only cache: the next background compile tries again


def _marked(root: Path | None, suffix: str, seconds: float) -> list[str]:
    folder = (default_root() if root is None else Path(root)) / "compiled"
    markers = list(folder.glob("*" + suffix)) if folder.is_dir() else []
    return [marker.name[: -len(suffix)] for marker in markers if _young(marker, seconds)]


def _young(marker: Path, seconds: float = COMPILING_MARKER_SECONDS) -> bool:
    try:
        return time.time() - marker.stat().st_mtime < seconds
    except OSError:
        return False


def being_compiled(key: str) -> bool:
    """Whether a process marked the library ``key`` as being compiled less than
    :data:`COMPILING_MARKER_SECONDS` ago (a marker left by a killed process counts no longer)."""
    return _young(_marker(key, ".compiling"))


@contextmanager
def compiled_library(make_generator: Callable[[], ca.CodeGenerator], salt: bytes,
                     build: Callable[[Path, Path], str | None], key: str | None = None,
                     lookup_only: bool = False) -> Iterator[Library]:
    """The shared library of the C code of the generator ``make_generator()`` makes, valid inside the ``with``
    block (load it there).

    ``key`` names its ``compiled/`` entry of :func:`shared_cache` when the caller knows what determines the code
    (a core's build key): an intact entry is then used without generating the C source at all. Without ``key``
    the C source is generated into a temporary folder and its SHA-256 with ``salt`` (compiler, flags, CasADi
    version) names the entry. An intact entry is used as it is; otherwise ``build(source, library)`` (the
    compiler: it writes ``library`` from ``source`` and returns None, or the error it reports) fills a new entry,
    or, without a usable cache, a library in the temporary folder that is removed when the block ends (a library
    loaded by then stays mapped). A failed build keeps nothing but a marker that it failed (:func:`recently_failed`,
    which the background compile heeds). ``lookup_only`` (with ``key``): nothing is
    generated or compiled; a library not in the cache is ``path=None`` with ``failure="not compiled yet"``.
    """
    cache = shared_cache()
    if key is not None and cache is not None:
        folder = cache.lookup("compiled", key, (LIBRARY,))
        if folder is not None:
            yield Library(folder / LIBRARY, True, key)
            return
    if lookup_only:
        yield Library(None, False, key or "", "not compiled yet")
        return
    with tempfile.TemporaryDirectory() as tmp:
        source = Path(make_generator().generate(tmp + os.sep))
        if key is None:
            key = hashlib.sha256(source.read_bytes() + salt).hexdigest()[:20]
        folder = None if cache is None else cache.lookup("compiled", key, (LIBRARY,))
        from_cache = folder is not None
        failure: list[str] = []

        def write(target: Path) -> None:
            error = memory_refusal(source) or build(source, target / LIBRARY)
            if error is not None:
                failure.append(error)
                raise _BuildFailed(error)

        try:
            if folder is None and cache is not None:
                folder = cache.store("compiled", key, write)
            if folder is None:  # no usable cache: build next to the source, for this block only
                write(Path(tmp))
                folder = Path(tmp)
        except _BuildFailed:
            folder = None
        if cache is not None and not from_cache:
            _mark_failed(key, folder is None)
        yield Library(None if folder is None else folder / LIBRARY, from_cache, key, failure[0] if failure else "")
