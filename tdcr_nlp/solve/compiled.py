"""Compiled hot-path Functions: CasADi C code generation, the system compiler, an on-disk cache.

``compiled_functions(problem)`` returns every Function the sequence runner calls (``COMPILED_NAMES``: the
residual, its Jacobian, its parameter-direction derivative, the step outputs and the compliance terms) loaded
from one shared library per symbolic core (``ca.external``), built from the problem's own CasADi Functions,
so the maths stays written once. :func:`resolve_compiled` decides what ``solver.compiled: auto`` means: compiled
where a C compiler exists and built models are kept on disk (the command line's default), the CasADi virtual
machine otherwise.

This module touches no file: the generated C source, the compiler's output and the cache entries are
:func:`tdcr_nlp.solve.disk_cache.compiled_library`'s, which hands :func:`compile_library` the two paths. Libraries
are cached by the SHA-256 of the generated C source plus compiler, flags and CasADi version, as verified
``compiled/`` entries of :mod:`tdcr_nlp.solve.disk_cache` (``$TDCR_NLP_CACHE`` or ``~/.cache/tdcr_nlp``): a second
run with the same symbolic core does not recompile, and a damaged library is rebuilt (its checksum is checked before
it is loaded, so a truncated file never reaches ``dlopen``). Without a usable cache (``--no-cache``, read-only) the
library is compiled into a temporary folder. Without a working C compiler the uncompiled CasADi virtual machine is
used; :func:`compiler_status` reports which.

Compile flags are ``-O1`` (measured: ``-O2``/``-O3`` take 4-5x longer to compile for little gain here).
"""

from __future__ import annotations

import os
import shutil
import subprocess
import threading
import weakref
from dataclasses import dataclass, field
from functools import partial
from pathlib import Path

import casadi as ca

from tdcr_nlp.solve import disk_cache
from tdcr_nlp.solve.disk_cache import default_root

# -ffp-contract=off: no fused multiply-adds (GCC contracts by default where the target has them, e.g. aarch64),
# so that compiled Functions round every operation as the CasADi virtual machine does: the same values bit for bit
# (docs/benchmarks.md, "Compiled Functions inside the runner, again")
FLAGS = ("-O1", "-ffp-contract=off", "-fPIC", "-shared")
_LOCK = threading.Lock()
# per symbolic core, and only as long as it lives (keyed by the object, not by id(): a collected core's address
# can be reused by another model's core)
_LOADED: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()


COMPILED_NAMES = ("residual", "residual_jacobian", "residual_parameter_direction", "step_outputs", "compliance_terms")


@dataclass(frozen=True)
class CompiledFunctions:
    """The compiled Functions (``functions``, by ``COMPILED_NAMES``) and how they were obtained."""

    residual: ca.Function
    residual_jacobian: ca.Function
    compiled: bool
    library: str | None
    from_cache: bool
    build_time_s: float
    note: str
    functions: dict = field(default_factory=dict, repr=False)


def hot_path_function(core, name: str) -> ca.Function:
    """A symbolic core's own (VM) Function ``name`` of ``COMPILED_NAMES`` (the composed ones built once per
    core)."""
    from tdcr_nlp.model.outputs import compliance_terms_function, step_outputs_function

    if name == "step_outputs":
        return step_outputs_function(core)
    if name == "compliance_terms":
        return compliance_terms_function(core)
    if name not in COMPILED_NAMES:
        raise KeyError(name)
    return core.functions[name]


def hot_path_functions(problem) -> dict:
    """The problem's own (VM) Functions by ``COMPILED_NAMES``."""
    return {name: hot_path_function(problem.core, name) for name in COMPILED_NAMES}


def _virtual_machine(problem, build_time: float, note: str) -> CompiledFunctions:
    functions = hot_path_functions(problem)
    return CompiledFunctions(functions["residual"], functions["residual_jacobian"], False, None, False, build_time,
                             note, functions)


def resolve_compiled(requested: bool | str) -> bool:
    """``solver.compiled`` as a decision: True/False as given; ``"auto"``: compiled when a C compiler exists and
    built models are kept on disk (:func:`tdcr_nlp.solve.disk_cache.build_cache_directory`), since a compiled
    library is worth its compile time only when it is kept."""
    if requested != "auto":
        return bool(requested)
    return disk_cache.build_cache_directory() is not None and find_compiler() is not None


def cache_dir() -> Path:
    """Where compiled libraries are kept (``compiled/`` entries of :func:`tdcr_nlp.solve.disk_cache.default_root`)."""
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
    if not compiler:
        return "no C compiler found: CasADi virtual machine"
    return f"compiled with {compiler} {' '.join(FLAGS[:1])}"


def compile_library(compiler: str, source: Path, library: Path) -> str | None:
    """Compile the C file ``source`` into the shared library ``library`` (both paths given by
    :func:`tdcr_nlp.solve.disk_cache.compiled_library`); None, or the start of the compiler's complaint."""
    proc = subprocess.run([compiler, *FLAGS, "-o", str(library), str(source), "-lm"], capture_output=True, text=True)
    return None if proc.returncode == 0 else proc.stderr.strip()[:200]


def compiled_functions(problem) -> CompiledFunctions:
    """The compiled hot-path Functions of ``problem`` (cached in memory and on disk).

    Falls back to the problem's own (uncompiled) Functions when no compiler works; ``compiled`` and
    ``note`` say which happened. The C source, the library and its cache entry are
    :func:`tdcr_nlp.solve.disk_cache.compiled_library`'s.
    """
    import time

    key = problem.core
    with _LOCK:
        if key in _LOADED:
            return _LOADED[key]
        start = time.perf_counter()
        compiler = find_compiler()
        if compiler is None:
            result = _virtual_machine(problem, 0.0, "no C compiler found: CasADi virtual machine")
            _LOADED[key] = result
            return result
        hot_path = hot_path_functions(problem)
        generator = ca.CodeGenerator("tdcr_nlp_core.c", {"with_header": False})
        for name in COMPILED_NAMES:
            generator.add(hot_path[name])
        salt = compiler.encode() + " ".join(FLAGS).encode() + ca.__version__.encode()  # type: ignore[attr-defined]
        with disk_cache.compiled_library(generator, salt, partial(compile_library, compiler)) as built:
            if built.path is None:
                result = _virtual_machine(problem, time.perf_counter() - start,
                                          f"compiler failed ({built.failure or 'no library'}): CasADi virtual machine")
                _LOADED[key] = result
                return result
            library = built.path
            note = f"loaded {library}" if built.from_cache else f"compiled {library}"
            try:
                functions = {name: ca.external(hot_path[name].name(), str(library)) for name in COMPILED_NAMES}
            except RuntimeError as error:
                if "KeyboardInterrupt" in str(error):
                    raise KeyboardInterrupt from None
                built.discard("does not load")
                result = _virtual_machine(problem, time.perf_counter() - start,
                                          "compiled library does not load: CasADi virtual machine")
                _LOADED[key] = result
                return result
        result = CompiledFunctions(functions["residual"], functions["residual_jacobian"], True, str(library),
                                   built.from_cache, time.perf_counter() - start, note, functions)
        _LOADED[key] = result
        return result
