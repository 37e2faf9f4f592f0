"""Compiled residual and Jacobian: CasADi C code generation, the system compiler, an on-disk cache.

``compiled_functions(problem)`` returns ``residual`` and ``residual_jacobian`` loaded from a shared library
(``ca.external``) built from the problem's own CasADi Functions, so the maths stays written once. Libraries are
cached by the SHA-256 of the generated C source plus compiler and flags, as verified ``compiled/`` entries of
:mod:`tdcr_nlp.cache` (``$TDCR_NLP_CACHE`` or ``~/.cache/tdcr_nlp``): a second run with the same model layout does
not recompile, and a damaged library is rebuilt (its checksum is checked before it is loaded, so a truncated
file never reaches ``dlopen``). Without a usable cache (``--no-cache``, read-only) the library is compiled into
a temporary folder. Without a working C compiler
the uncompiled CasADi virtual machine is used; :func:`compiler_status` reports which.

Compile flags are ``-O1`` (casadi-practice section 2: ``-O2``/``-O3`` take 4-5x longer for little gain here).
"""

from __future__ import annotations

import hashlib
import os
import shutil
import subprocess
import tempfile
import threading
from dataclasses import dataclass
from pathlib import Path

import casadi as ca

from tdcr_nlp.cache import default_root, shared_cache

FLAGS = ("-O1", "-fPIC", "-shared")
LIBRARY = "library.so"
_LOCK = threading.Lock()
_LOADED: dict[tuple[int, str], "CompiledFunctions"] = {}


class _CompilerFailed(Exception):
    """The C compiler returned an error (the VM is used instead)."""


@dataclass(frozen=True)
class CompiledFunctions:
    """The compiled pair and how it was obtained."""

    residual: ca.Function
    residual_jacobian: ca.Function
    compiled: bool
    library: str | None
    from_cache: bool
    build_time_s: float
    note: str


def cache_dir() -> Path:
    """Where compiled libraries are kept (``compiled/`` entries of :func:`tdcr_nlp.cache.default_root`)."""
    return default_root()


def find_compiler() -> str | None:
    """The C compiler to use (``$CC``, then ``cc``, ``gcc``, ``clang``), or None."""
    for name in (os.environ.get("CC"), "cc", "gcc", "clang"):
        if name and shutil.which(name):
            return shutil.which(name)
    return None


def compiler_status() -> str:
    """One line: which compiler compiled Functions would use, or that the VM is used."""
    compiler = find_compiler()
    return f"compiled with {compiler} {' '.join(FLAGS[:1])}" if compiler else "no C compiler found: CasADi virtual machine"


def compiled_functions(problem) -> CompiledFunctions:
    """Compiled ``residual`` and ``residual_jacobian`` of ``problem`` (cached in memory and on disk).

    Falls back to the problem's own (uncompiled) Functions when no compiler works; ``compiled`` and
    ``note`` say which happened.
    """
    import time

    key = (id(problem.core), "residual+jacobian")
    with _LOCK:
        if key in _LOADED:
            return _LOADED[key]
        start = time.perf_counter()
        compiler = find_compiler()
        if compiler is None:
            result = CompiledFunctions(problem.residual, problem.residual_jacobian, False, None, False, 0.0,
                                       "no C compiler found: CasADi virtual machine")
            _LOADED[key] = result
            return result
        with tempfile.TemporaryDirectory() as tmp:
            generator = ca.CodeGenerator("tdcr_nlp_core.c", {"with_header": False})
            generator.add(problem.residual)
            generator.add(problem.residual_jacobian)
            generator.generate(tmp + os.sep)
            source_path = Path(tmp, "tdcr_nlp_core.c")
            source = source_path.read_bytes()
            digest = hashlib.sha256(source + compiler.encode() + " ".join(FLAGS).encode() + ca.__version__.encode()).hexdigest()[:20]
            cache = shared_cache()
            folder = None if cache is None else cache.lookup("compiled", digest, (LIBRARY,))
            from_cache = folder is not None
            failure: list[str] = []

            def compile_into(target: Path) -> None:
                proc = subprocess.run([compiler, *FLAGS, "-o", str(target / LIBRARY), str(source_path), "-lm"],
                                      capture_output=True, text=True)
                if proc.returncode != 0:
                    failure.append(proc.stderr.strip()[:200])
                    raise _CompilerFailed(failure[0])

            try:
                if folder is None and cache is not None:
                    folder = cache.store("compiled", digest, compile_into)
                if folder is None:  # no usable cache: compile next to the source, load, let the file go
                    compile_into(Path(tmp))
                    folder = Path(tmp)
            except _CompilerFailed:
                folder = None
            if folder is None:
                result = CompiledFunctions(problem.residual, problem.residual_jacobian, False, None, False,
                                           time.perf_counter() - start,
                                           f"compiler failed ({failure[0] if failure else 'no library'}): CasADi virtual machine")
                _LOADED[key] = result
                return result
            library = folder / LIBRARY
            note = f"loaded {library}" if from_cache else f"compiled {library}"
            try:
                residual = ca.external("residual", str(library))
                jacobian = ca.external("residual_jacobian", str(library))
            except RuntimeError as error:
                if "KeyboardInterrupt" in str(error):
                    raise KeyboardInterrupt from None
                if cache is not None and from_cache:
                    cache.discard("compiled", digest, "does not load")
                result = CompiledFunctions(problem.residual, problem.residual_jacobian, False, None, False,
                                           time.perf_counter() - start, "compiled library does not load: CasADi virtual machine")
                _LOADED[key] = result
                return result
        result = CompiledFunctions(residual, jacobian, True, str(library), from_cache, time.perf_counter() - start, note)
        _LOADED[key] = result
        return result
