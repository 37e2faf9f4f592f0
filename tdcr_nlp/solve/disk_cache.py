"""The on-disk build cache, the package's one disk cache: verified, atomic, bounded entries (layer 3).

Everything that keeps built things on disk goes through this module: the model's serialised Functions
(:func:`set_build_cache` hands the model layer a :class:`FunctionStore`; :mod:`tdcr_nlp.model` itself knows no
files) and the compiled libraries of :mod:`tdcr_nlp.solve.compiled` (their ``compiled/`` entries, the generated C
source and the compiler's output through :mod:`tdcr_nlp.solve.library_cache`; :mod:`tdcr_nlp.solve.compiled`
knows no files either);
``tdcr-nlp cache info|clear`` reads and empties it through :class:`DiskCache`.

An entry is a folder ``ROOT/<namespace>/<key>/`` holding files (serialised CasADi Functions, compressed:
:func:`function_bytes`; compiled libraries) and ``MANIFEST.json``, written last, with each file's size and
SHA-256. An entry is used only when its manifest is present and every file matches it; a damaged, truncated or
half-written entry is removed and rebuilt, with one warning line (:class:`CacheWarning`). Entries are written
into ``<key>.<pid>.tmp`` and renamed into place, so a reader never sees half an entry; a ``*.tmp`` folder whose
process is gone (``kill -9`` while saving) is removed by the next store.

The cache is bounded: after every store the least recently used entries (the manifest's modification time,
refreshed on each use) are evicted until the total size is at most :func:`max_bytes` (``TDCR_NLP_CACHE_MAX_MB``,
default 2000 MB). An unusable cache (read-only, a file where the folder should be) means running without one,
with one warning line.

``ROOT`` is ``$TDCR_NLP_CACHE`` or ``~/.cache/tdcr_nlp``. A large core's entries are written by a forked child
while the build goes on (:mod:`tdcr_nlp.solve.store_beside`).
"""

from __future__ import annotations

import hashlib
import json
import math
import os
import shutil
import time
import warnings
import zlib
from dataclasses import dataclass
from pathlib import Path
from collections.abc import Callable
import functools

import casadi as ca
import numpy as np

from tdcr_nlp.errors import InputError, OptionsError

MANIFEST = "MANIFEST.json"
NAMESPACES = ("functions", "compiled")  # serialised CasADi Functions, compiled libraries
LEGACY_FOLDERS = ("builds",)  # the layout before verified entries (removed by ``clear``)
DEFAULT_MAX_MB = 2000.0
_WARNED: set[str] = set()


class CacheWarning(UserWarning):
    """A cache entry was damaged (and is rebuilt) or the cache cannot be used (running without it)."""


def _warn_once(text: str) -> None:
    if text not in _WARNED:
        _WARNED.add(text)
        warnings.warn(text, CacheWarning, stacklevel=3)


def default_root() -> Path:
    """``$TDCR_NLP_CACHE`` or ``~/.cache/tdcr_nlp``."""
    root = os.environ.get("TDCR_NLP_CACHE") or os.path.join(os.path.expanduser("~"), ".cache", "tdcr_nlp")
    return Path(root)


def max_bytes() -> int:
    """The size cap [bytes]: ``$TDCR_NLP_CACHE_MAX_MB`` megabytes (default 2000; anything but a finite number
    >= 0 warns once and means the default)."""
    text = os.environ.get("TDCR_NLP_CACHE_MAX_MB", "")
    try:
        megabytes = float(text) if text else DEFAULT_MAX_MB
    except ValueError:
        megabytes = math.nan
    if not (math.isfinite(megabytes) and megabytes >= 0.0):
        _warn_once(f"TDCR_NLP_CACHE_MAX_MB={text!r} is not a finite number of megabytes >= 0; "
                   f"using {DEFAULT_MAX_MB:g} MB")
        megabytes = DEFAULT_MAX_MB
    return int(megabytes * 1e6)


def _digest(path: Path) -> str:
    sha = hashlib.sha256()
    with path.open("rb") as handle:
        for block in iter(lambda: handle.read(1 << 20), b""):
            sha.update(block)
    return sha.hexdigest()


def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except (PermissionError, OSError):
        return True
    return True


def _folder_size(folder: Path) -> int:
    total = 0
    for path in folder.rglob("*"):
        try:
            if path.is_file() and not path.is_symlink():
                total += path.stat().st_size
        except OSError:
            pass
    return total


@dataclass(frozen=True)
class EntryInfo:
    """One entry: ``namespace/key``, its size [bytes] and last use [s since the epoch]."""

    name: str
    size: int
    last_used: float


class DiskCache:
    """Verified, atomic, size-capped entries under ``root`` (see the module docstring).

    Parameters
    ----------
    root : folder of the cache (created on first store)
    cap_bytes : size cap; ``None`` reads :func:`max_bytes`
    """

    def __init__(self, root: str | os.PathLike, cap_bytes: int | None = None):
        self.root = Path(root)
        self.cap_bytes = max_bytes() if cap_bytes is None else int(cap_bytes)
        self.usable = True

    # ------------------------------------------------------------------------------- entries
    def _entry(self, namespace: str, key: str) -> Path:
        if namespace not in NAMESPACES:
            raise OptionsError(f"unknown cache namespace {namespace!r}; expected one of {NAMESPACES}")
        return self.root / namespace / key

    def _verify(self, folder: Path, names: tuple[str, ...]) -> str | None:
        """None when the entry is complete and intact, else why not."""
        try:
            manifest = json.loads((folder / MANIFEST).read_text())
            files = manifest["files"]
        except FileNotFoundError:
            return "no manifest (a half-written entry)"
        except (OSError, ValueError, KeyError, TypeError) as error:
            return f"unreadable manifest ({error})"
        for name in names:
            if name not in files:
                return f"{name} missing from the manifest"
        for name, record in files.items():
            path = folder / name
            try:
                size = path.stat().st_size
            except OSError:
                return f"{name} missing"
            if size != record.get("size"):
                return f"{name} has {size} bytes, the manifest says {record.get('size')}"
            if _digest(path) != record.get("sha256"):
                return f"{name} does not match its checksum"
        return None

    def lookup(self, namespace: str, key: str, names: tuple[str, ...]) -> Path | None:
        """The folder of a complete, intact entry holding ``names`` (its use recorded), or None.

        A damaged entry is removed, with a warning, so that the caller rebuilds it.
        """
        folder = self._entry(namespace, key)
        if not self.usable or not folder.is_dir():
            return None
        problem = self._verify(folder, names)
        if problem is not None:
            self.discard(namespace, key, problem)
            return None
        try:
            os.utime(folder / MANIFEST)
        except OSError:
            pass
        return folder

    def discard(self, namespace: str, key: str, reason: str) -> None:
        """Remove a damaged entry with one warning line (it is rebuilt by whoever asked for it)."""
        folder = self._entry(namespace, key)
        _warn_once(f"cache entry {folder} is damaged ({reason}); rebuilding it")
        shutil.rmtree(folder, ignore_errors=True)

    def store(self, namespace: str, key: str, write: Callable[[Path], None]) -> Path | None:
        """Create an entry: ``write(folder)`` fills a temporary folder, then the manifest is written last and
        the folder renamed into place. Returns the entry's folder, or None when the cache is unusable (one
        warning) or the writer failed with an OSError."""
        if not self.usable:
            return None
        folder = self._entry(namespace, key)
        partial = folder.with_name(f"{key}.{os.getpid()}.tmp")
        try:
            folder.parent.mkdir(parents=True, exist_ok=True)
            self.remove_stale_partials()
            shutil.rmtree(partial, ignore_errors=True)
            partial.mkdir()
            write(partial)
            files = {
                path.name: {"size": path.stat().st_size, "sha256": _digest(path)}
                for path in sorted(partial.iterdir())
                if path.is_file()
            }
            (partial / MANIFEST).write_text(json.dumps({"files": files, "created": time.time()}))
        except OSError as error:
            shutil.rmtree(partial, ignore_errors=True)
            self._unusable(error)
            return None
        except RuntimeError as error:  # CasADi reports a failed save (disk full, ...) as RuntimeError
            shutil.rmtree(partial, ignore_errors=True)
            if "KeyboardInterrupt" in str(error):
                raise KeyboardInterrupt from None
            self._unusable(OSError(str(error).strip().splitlines()[-1][:200]))
            return None
        except BaseException:
            shutil.rmtree(partial, ignore_errors=True)
            raise
        try:
            os.replace(partial, folder)
        except OSError:  # another process stored the same entry first: use theirs
            shutil.rmtree(partial, ignore_errors=True)
        self.evict()
        return folder if folder.is_dir() else None

    def _unusable(self, error: OSError) -> None:
        self.usable = False
        reason = f"{error.strerror}: {error.filename}" if error.strerror and error.filename else str(error)
        _warn_once(f"build cache {self.root} is not usable ({reason}); running without it")

    def remove_stale_partials(self) -> int:
        """Remove ``*.<pid>.tmp`` files and folders whose process no longer runs; returns how many."""
        removed = 0
        folders = [self.root / space for space in NAMESPACES + LEGACY_FOLDERS]
        for partial in [*self.root.glob("tdcr_nlp_*.tmp"), *(p for folder in folders for p in folder.glob("*.tmp"))]:
            parts = partial.name.split(".")
            pid = int(parts[-2]) if len(parts) >= 3 and parts[-2].isdigit() else None
            if pid is not None and (pid == os.getpid() or _pid_alive(pid)):
                continue
            if partial.is_dir() and not partial.is_symlink():
                shutil.rmtree(partial, ignore_errors=True)
            else:
                partial.unlink(missing_ok=True)
            removed += 1
        return removed

    # ------------------------------------------------------------------------------ whole cache
    def entries(self) -> list[EntryInfo]:
        """Every complete entry (manifest present), least recently used first."""
        found: list[EntryInfo] = []
        if not self.root.is_dir():
            return found
        for manifest in [m for space in NAMESPACES for m in self.root.glob(f"{space}/*/{MANIFEST}")]:
            folder = manifest.parent
            if folder.name.endswith(".tmp"):
                continue
            try:
                used = manifest.stat().st_mtime
            except OSError:
                continue
            found.append(EntryInfo(f"{folder.parent.name}/{folder.name}", _folder_size(folder), used))
        return sorted(found, key=lambda e: (e.last_used, e.name))

    def evict(self) -> list[str]:
        """Remove least recently used entries until the total is within the cap; returns their names."""
        entries = self.entries()
        total = sum(e.size for e in entries)
        removed = []
        for entry in entries:
            if total <= self.cap_bytes:
                break
            shutil.rmtree(self.root / entry.name, ignore_errors=True)
            total -= entry.size
            removed.append(entry.name)
        return removed

    def info(self) -> dict:
        """``root``, ``entries``, ``size_bytes``, ``cap_bytes``, ``other_bytes`` (files that are no entry:
        partial or legacy ones), and per namespace the entry count and size."""
        entries = self.entries()
        namespaces: dict[str, dict] = {}
        for entry in entries:
            space = namespaces.setdefault(entry.name.split("/")[0], {"entries": 0, "size_bytes": 0})
            space["entries"] += 1
            space["size_bytes"] += entry.size
        size = sum(e.size for e in entries)
        everything = sum(_folder_size(p) if p.is_dir() else p.stat().st_size for p in self._own_paths())
        return {"root": str(self.root), "exists": self.root.is_dir(), "entries": len(entries), "size_bytes": size,
                "cap_bytes": self.cap_bytes, "other_bytes": everything - size, "namespaces": namespaces}

    def _own_paths(self) -> list[Path]:
        """What belongs to the cache in ``root``: the namespaces in use and the older layouts' files (the root
        may be a folder shared with other things, so nothing else is ever touched)."""
        if not self.root.is_dir():
            return []
        names = [self.root / name for name in NAMESPACES + LEGACY_FOLDERS]
        return ([p for p in names if p.is_dir()]
                + sorted(self.root.glob("tdcr_nlp_*.so")) + sorted(self.root.glob("tdcr_nlp_*.tmp")))

    def clear(self) -> int:
        """Remove every entry, partial file and older-layout file; returns the bytes freed."""
        freed = 0
        for path in self._own_paths():
            if path.is_dir() and not path.is_symlink():
                freed += _folder_size(path)
                shutil.rmtree(path, ignore_errors=True)
            else:
                freed += path.stat().st_size if path.exists() else 0
                path.unlink(missing_ok=True)
        return freed


def usable_root(root: str | os.PathLike) -> Path | None:
    """``root`` when a cache can be kept there (created if needed, writable), else None with one warning."""
    root = Path(root)
    if root.exists() and not root.is_dir():
        DiskCache(root, 0)._unusable(OSError(f"{root} is a file, not a folder"))
        return None
    try:
        root.mkdir(parents=True, exist_ok=True)
        probe = root / f".probe.{os.getpid()}"
        probe.write_bytes(b"")
        probe.unlink()
    except OSError as error:
        DiskCache(root, 0)._unusable(error)
        return None
    return root


# ------------------------------------------------------------------------- compressed Functions
FUNCTION_SUFFIX = ".casadi.z"  # a stored Function: function_bytes(f)
FUNCTION_FORMAT = "zlib-packed-1"  # part of core_key: an entry of another format is never looked up
# zlib level: seed robot, one portion: 30.8 MB of text -> 3.4 MB (lzma: 2.1 MB, but +0.2 s to every load;
# docs/benchmarks.md "Compressed cache entries")
ZLIB_LEVEL = 2
_PACKED, _TEXT = b"P", b"T"
_NIBBLE_BASE = ord("a")


def _pack(text: bytes) -> bytes | None:
    """CasADi's serialisation writes byte ``b`` as the letters ``a + b // 16``, ``a + b % 16``: those bytes, or
    None for a text of another form."""
    letters = np.frombuffer(text, dtype=np.uint8)
    if letters.size % 2 or letters.size == 0:
        return None
    nibbles = letters - np.uint8(_NIBBLE_BASE)  # wraps below "a": caught by the range test
    if int(nibbles.max()) > 15:
        return None
    return ((nibbles[0::2] << 4) | nibbles[1::2]).tobytes()


def _unpack(packed: bytes) -> str:
    """The text of :func:`_pack`'s bytes."""
    data = np.frombuffer(packed, dtype=np.uint8)
    letters = np.empty(2 * data.size, dtype=np.uint8)
    np.right_shift(data, 4, out=letters[0::2])
    np.bitwise_and(data, 15, out=letters[1::2])
    letters += np.uint8(_NIBBLE_BASE)
    return letters.tobytes().decode("ascii")


def function_bytes(function) -> bytes:
    """A CasADi Function as stored: its serialisation, packed and zlib-compressed (level :data:`ZLIB_LEVEL`).

    ``Function.serialize`` writes every byte as two letters ``a..p`` (one per nibble), so the text is first packed
    back into those bytes (half the size, so compression takes half the time); a text that is not of that form
    is kept as it is. The first byte of the compressed payload says which (:func:`function_from_bytes` reverses
    both).
    """
    text = function.serialize().encode()
    packed = _pack(text)
    return zlib.compress(_TEXT + text if packed is None else _PACKED + packed, ZLIB_LEVEL)


def function_from_bytes(data: bytes):
    """The CasADi Function of :func:`function_bytes` ``data``; raises :class:`~tdcr_nlp.errors.InputError` (a
    ``ValueError``; or ``zlib.error``, CasADi's ``RuntimeError``) on data that is not one."""
    payload = zlib.decompress(data)
    kind, body = payload[:1], payload[1:]
    if kind == _PACKED:
        text = _unpack(body)
    elif kind == _TEXT:
        text = body.decode()
    else:
        raise InputError("not a stored Function (unknown payload kind)")
    return ca.Function.deserialize(text)


def load_functions(cache: DiskCache, namespace: str, key: str, names: tuple[str, ...],
                   deferred: bool = False) -> dict | None:
    """``{name: Function}`` from an intact entry of :func:`store_functions`, or None (missing or damaged:
    rebuild and store). An entry that passes its checksum but still fails to decompress or deserialise is
    discarded with a warning.

    ``deferred``: the files are read now, but each Function is a
    :class:`~tdcr_nlp.model.statics_build.DeferredFunction`, deserialised when first asked for (about 1 us per
    instruction: a run that never calls one does not pay for it); one that then fails to load discards the entry
    with the same warning and raises :class:`~tdcr_nlp.errors.InputError` (its ``fallback``, set by the caller,
    builds it instead)."""
    folder = cache.lookup(namespace, key, tuple(f"{name}{FUNCTION_SUFFIX}" for name in names))
    if folder is None:
        return None

    def discarded(error: BaseException) -> None:
        if "KeyboardInterrupt" in str(error):
            raise KeyboardInterrupt from None
        lines = str(error).strip().splitlines() or [type(error).__name__]
        cache.discard(namespace, key, f"does not load: {lines[-1][:200]}")

    try:
        stored = {name: (folder / f"{name}{FUNCTION_SUFFIX}").read_bytes() for name in names}
        if not deferred:
            return {name: function_from_bytes(data) for name, data in stored.items()}
    except (RuntimeError, ValueError, zlib.error, OSError) as error:
        discarded(error)
        return None

    def load(data: bytes):
        try:
            return function_from_bytes(data)
        except (RuntimeError, ValueError, zlib.error) as error:
            discarded(error)
            raise InputError(f"a stored Function of {namespace}/{key} does not load") from error

    from tdcr_nlp.model.statics_build import DeferredFunction  # (the model's, not needed to manage the cache)

    return {name: DeferredFunction(functools.partial(load, data)) for name, data in stored.items()}


def store_functions(cache: DiskCache, namespace: str, key: str, functions: dict) -> Path | None:
    """Store named CasADi Functions as ``<name>.casadi.z`` (:func:`function_bytes`) in one entry."""

    def write(folder: Path) -> None:
        for name, function in functions.items():
            (folder / f"{name}{FUNCTION_SUFFIX}").write_bytes(function_bytes(function))

    return cache.store(namespace, key, write)


_CACHES: dict[Path, DiskCache] = {}
_DISABLED: list[bool] = [False]


def cache_at(root: str | os.PathLike) -> DiskCache:
    """The process's :class:`DiskCache` of ``root`` (one per folder, so an unusable one warns once)."""
    root = Path(root)
    if root not in _CACHES:
        _CACHES[root] = DiskCache(root)
    return _CACHES[root]


def set_disabled(disabled: bool) -> None:
    """Turn the shared cache off (``--no-cache``): :func:`shared_cache` returns None."""
    _DISABLED[0] = bool(disabled)


def shared_cache() -> DiskCache | None:
    """The cache in :func:`default_root` (compiled libraries), or None when turned off."""
    return None if _DISABLED[0] else cache_at(default_root())


# ------------------------------------------------------------------------------ the model's build store
_MODEL_SOURCES = Path(__file__).resolve().parent.parent / "model"


@functools.lru_cache(maxsize=1)
def _model_sources_digest() -> bytes:
    """The model package's sources (so a code change never reuses a stale build; read once per process)."""
    return b"".join(path.read_bytes() for path in sorted(_MODEL_SOURCES.glob("*.py")))


def core_key(robot, options, n_portions: int | None) -> str:
    """The entry name of a symbolic core: robot geometry, model options, portion count, the CasADi version, the
    stored format and the model's sources; ``n_portions=None``: the entry of the Functions every portion count
    shares (:data:`tdcr_nlp.model.problem.PORTION_FREE_FUNCTIONS`)."""
    if n_portions is None:
        return function_key("curvatures", (robot, options))
    return function_key("core", (robot, options, n_portions))


def function_key(kind: str, description) -> str:
    """The entry name of other Functions built from the model (e.g. ``kind="gauss_newton"`` with an inverse
    NLP's spec as ``description``): the description's repr, the CasADi version, the stored format and the
    model's sources."""
    text = (repr((kind, description, ca.__version__, FUNCTION_FORMAT)).encode()  # type: ignore[attr-defined]
            + _model_sources_digest())
    return f"{kind}_{hashlib.sha256(text).hexdigest()[:24]}"


class FunctionStore:
    """Built model cores as serialised CasADi Functions in a :class:`DiskCache` (``functions/`` entries): the
    store :func:`tdcr_nlp.model.problem.set_core_store` takes."""

    def __init__(self, cache: DiskCache):
        self.cache = cache

    def load(self, robot, options, n_portions: int | None, names: tuple[str, ...]) -> dict | None:
        """``{name: DeferredFunction}`` of an intact entry (:func:`load_functions`), or None (missing or damaged:
        the caller builds and saves); an entry that this process is still storing beside is waited for."""
        from tdcr_nlp.solve import store_beside  # (it stores through this module)

        key = core_key(robot, options, n_portions)
        store_beside.wait_for_stores({("functions", key)})
        return load_functions(self.cache, "functions", key, names, deferred=True)

    def save(self, robot, options, n_portions: int | None, functions: dict, *, beside: bool = False) -> None:
        """Keep ``functions`` (name -> Function) as the core's entry; ``beside``: written by a forked child while
        this process goes on, where one can be forked (:mod:`tdcr_nlp.solve.store_beside`)."""
        from tdcr_nlp.solve import store_beside

        key = core_key(robot, options, n_portions)
        if not (beside and store_beside.store_functions_beside(self.cache, "functions", key, functions)):
            store_functions(self.cache, "functions", key, functions)


_BUILD_DIRECTORY: list = [None]  # where built model Functions are kept, or None (off: the library's default)


def set_build_cache(directory: str | os.PathLike | None) -> None:
    """Keep built model Functions on disk in ``directory`` (None: off, the default for the library).

    A cached core loads in a fraction of its build time; the key (:func:`core_key`) covers everything the build
    depends on. Switching to another folder (or on, or off) forgets the models in memory, so that the next ones
    are loaded from, or saved to, the new place; asking for the folder already in use changes nothing (a
    ``--no-cache`` command in a process without a cache keeps its models).
    """
    from tdcr_nlp.model.problem import core_store, set_core_store

    wanted = None if directory is None else Path(directory)
    current = core_store()
    if (current is None and wanted is None) or (isinstance(current, FunctionStore) and wanted is not None
                                                and current.cache is cache_at(wanted)):
        _BUILD_DIRECTORY[0] = wanted
        return
    _BUILD_DIRECTORY[0] = wanted
    set_core_store(None if directory is None else FunctionStore(cache_at(directory)))


def build_cache_directory() -> Path | None:
    """Where built model Functions are kept on disk (None: not kept; see :func:`set_build_cache`)."""
    return _BUILD_DIRECTORY[0]
