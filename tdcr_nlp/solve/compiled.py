"""Compiled hot-path Functions: CasADi C code generation, the system compiler, an on-disk cache.

``compiled_functions(problem)`` returns every Function the sequence runner calls (``COMPILED_NAMES``: the
residual, its Jacobian, its parameter-direction derivative, the step outputs and the compliance terms) loaded
from one shared library per symbolic core (``ca.external``), built from the problem's own CasADi Functions,
so the maths stays written once.

``solver.compiled``: ``true`` compiles a core's library when it is not cached yet (10-30 s per core) and uses it;
``false`` (the library's default) keeps the CasADi virtual machine; ``"auto"`` (what ``tdcr-nlp solve`` runs
when the scenario file does not say) uses a library where one is cached and the VM otherwise, and the command
then starts one detached, lowest-priority process that compiles the missing ones for later runs
(:func:`start_background_compiles`; ``$TDCR_NLP_BACKGROUND_COMPILE=0`` turns that off). :func:`resolve_compiled`
says whether compiling applies at all: a C compiler and a kept build cache for ``"auto"``. Compiled and VM
Functions give the same values bit for bit (``-ffp-contract=off``), so which one ran never changes a result.

This module touches no file: the generated C source, the compiler's output, the cache entries and the markers of
libraries being compiled are :mod:`tdcr_nlp.solve.library_cache`'s (its ``compiled_library`` hands
:func:`compile_library` the two paths). A core that :func:`tdcr_nlp.model.problem.build_core` built is
known by its build key (robot, model options, portion count) plus compiler, flags, CasADi version and the
sources (:func:`~tdcr_nlp.solve.library_cache.library_key`), so its cached library is found without generating the
C source (0.5 s for the seed robot's cores); other cores' libraries by the SHA-256 of the generated C source.
Entries are verified ``compiled/`` entries of :mod:`tdcr_nlp.solve.disk_cache` (``$TDCR_NLP_CACHE`` or
``~/.cache/tdcr_nlp``): a damaged library is rebuilt (its checksum is checked before it is loaded, so a truncated
file never reaches ``dlopen``). Without a usable cache (``--no-cache``, read-only) the library is compiled into a
temporary folder. Without a working C compiler the uncompiled CasADi virtual machine is used;
:func:`compiler_status` reports which.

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

from tdcr_nlp.errors import InputError
from tdcr_nlp.solve import disk_cache, library_cache
from tdcr_nlp.solve.disk_cache import default_root

# -ffp-contract=off: no fused multiply-adds (GCC contracts by default where the target has them, e.g. aarch64),
# so that compiled Functions round every operation as the CasADi virtual machine does: the same values bit for bit
# (docs/benchmarks.md, "Compiled Functions inside the runner, again")
FLAGS = ("-O1", "-ffp-contract=off", "-fPIC", "-shared")
# one large Function of an inverse problem (a Gauss-Newton Function of 0.5-1M instructions, 13 MB of C): -O1
# compiles it in about 2 minutes and evaluates it in half the VM's time; -O0 compiles in 28 s but evaluates 5x
# slower than the VM (docs/benchmarks.md, "The calibration's Gauss-Newton Functions compiled")
LARGE_FLAGS = FLAGS
_LOCK = threading.Lock()
# per symbolic core, and only as long as it lives (keyed by the object, not by id(): a collected core's address
# can be reused by another model's core)
_LOADED: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()


# what the generated C holds and how (bump it when _generator changes: a library is found by its core's build key)
LIBRARY_FORMAT = 1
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
    """Whether compiled Functions apply: True/False as given; ``"auto"``: when a C compiler exists and built
    models are kept on disk (:func:`tdcr_nlp.solve.disk_cache.build_cache_directory`), since a compiled library
    is worth its compile time only when it is kept (and then only a cached one is used: see the module
    docstring)."""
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


def compile_library(compiler: str, source: Path, library: Path, flags: tuple[str, ...] = FLAGS) -> str | None:
    """Compile the C file ``source`` into the shared library ``library`` (both paths given by
    :func:`tdcr_nlp.solve.library_cache.compiled_library`, which runs no compile that would need more memory
    than is available); None, or the start of the compiler's complaint."""
    proc = subprocess.run([compiler, *flags, "-o", str(library), str(source), "-lm"], capture_output=True, text=True)
    return None if proc.returncode == 0 else proc.stderr.strip()[:200]


def _generator(problem) -> ca.CodeGenerator:
    """The C code of the problem's hot-path Functions (each exported under its name in ``COMPILED_NAMES``)."""
    hot_path = hot_path_functions(problem)
    generator = ca.CodeGenerator("tdcr_nlp_core.c", {"with_header": False})
    for name in COMPILED_NAMES:
        assert hot_path[name].name() == name, (name, hot_path[name].name())
        generator.add(hot_path[name])
    return generator


def _salt(compiler: str, flags: tuple[str, ...]) -> bytes:
    return compiler.encode() + " ".join(flags).encode() + ca.__version__.encode()  # type: ignore[attr-defined]


def _one_function(function: ca.Function) -> ca.CodeGenerator:
    generator = ca.CodeGenerator("tdcr_nlp_function.c", {"with_header": False})
    generator.add(function)
    return generator


def stored_function_library(store_key: str, name: str, build_missing: bool = False) -> ca.Function | None:
    """The compiled twin of the Function ``name`` kept in the build cache's ``functions/<store_key>`` entry (an
    inverse problem's Gauss-Newton Function), from a cached library (:data:`LARGE_FLAGS`), or None: no compiler,
    no cache, or no library yet. A missing library is compiled now with ``build_missing`` (from the stored
    Function), otherwise noted for :func:`start_background_compiles` when background compiles are on. The twin
    gives the stored Function's values bit for bit."""
    compiler = find_compiler()
    cache = disk_cache.shared_cache()
    if compiler is None or cache is None:
        return None
    salt = _salt(compiler, LARGE_FLAGS)
    key = library_cache.library_key(("stored", store_key, name, LIBRARY_FORMAT, salt))

    def generator() -> ca.CodeGenerator:
        stored = disk_cache.load_functions(cache, "functions", store_key, (name,))
        if stored is None:
            raise InputError(f"no stored Function {store_key}/{name} to compile")
        return _one_function(stored[name])

    with _LOCK, library_cache.compiled_library(generator, salt, partial(compile_library, compiler, flags=LARGE_FLAGS),
                                               key, lookup_only=not build_missing) as built:
        if built.path is None:
            if not build_missing and _BACKGROUND["on"]:
                _BACKGROUND["pending"].setdefault(key, ("stored", store_key, name))
            return None
        loaded = _externals(built, (name,))
        return None if loaded is None else loaded[name]


def _externals(built: library_cache.Library, names: tuple[str, ...]) -> dict | None:
    """``{name: ca.external}`` of the Functions ``names`` of the library ``built``, or None when it does not load
    (its cache entry is then discarded with a warning; a Ctrl-C while loading stays a Ctrl-C)."""
    assert built.path is not None  # (a built library)
    try:
        return {name: ca.external(name, str(built.path)) for name in names}
    except RuntimeError as error:
        if "KeyboardInterrupt" in str(error):
            raise KeyboardInterrupt from None
        built.discard("does not load")
        return None


def _library_key(core, salt: bytes) -> str | None:
    """The ``compiled/`` entry of a core that :func:`tdcr_nlp.model.problem.build_core` built (what determines
    its Functions, the model's sources, :data:`LIBRARY_FORMAT`, compiler, flags and CasADi version), so that a
    cached library is found without generating its C source (0.5 s for the seed robot's cores); None for other
    cores: the entry is then named by the generated source."""
    if core.build_key is None:
        return None
    return library_cache.library_key((core.build_key, COMPILED_NAMES, LIBRARY_FORMAT, salt))


def compiled_functions(problem, build_missing: bool = True) -> CompiledFunctions:
    """The compiled hot-path Functions of ``problem`` (cached in memory and on disk).

    Falls back to the problem's own (uncompiled) Functions when no compiler works; ``compiled`` and
    ``note`` say which happened. The C source, the library and its cache entry are
    :func:`tdcr_nlp.solve.library_cache.compiled_library`'s. ``build_missing=False`` (``compiled: auto``): a core
    whose library is not in the cache runs in the VM, and is noted for :func:`start_background_compiles` when
    background compiles are on (:func:`set_background_compiles`); nothing is generated or compiled here.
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
        salt = _salt(compiler, FLAGS)
        library_key = _library_key(problem.core, salt)
        lookup_only = not build_missing and library_key is not None
        with library_cache.compiled_library(partial(_generator, problem), salt, partial(compile_library, compiler),
                                         library_key, lookup_only=lookup_only) as built:
            if built.path is None and lookup_only:  # not remembered: a later call may find it compiled
                if _BACKGROUND["on"] and problem.core.build_key[0].n_disks <= BACKGROUND_MAX_DISKS:
                    _BACKGROUND["pending"].setdefault(library_key, ("core", problem.core.build_key))
                functions = problem.core.functions  # (composing the VM's step outputs is the evaluator's)
                return CompiledFunctions(functions["residual"], functions["residual_jacobian"], False, None, False,
                                         time.perf_counter() - start, "no compiled library yet: CasADi virtual "
                                         "machine")
            if built.path is None:
                result = _virtual_machine(problem, time.perf_counter() - start,
                                          f"compiler failed ({built.failure or 'no library'}): CasADi virtual machine")
                _LOADED[key] = result
                return result
            library = built.path
            note = f"loaded {library}" if built.from_cache else f"compiled {library}"
            functions = _externals(built, COMPILED_NAMES)
            if functions is None:
                result = _virtual_machine(problem, time.perf_counter() - start,
                                          "compiled library does not load: CasADi virtual machine")
                _LOADED[key] = result
                return result
        result = CompiledFunctions(functions["residual"], functions["residual_jacobian"], True, str(library),
                                   built.from_cache, time.perf_counter() - start, note, functions)
        _LOADED[key] = result
        return result


# ------------------------------------------------------------------------------ compiling in the background
# ``compiled: auto`` (the default of ``tdcr-nlp solve``) runs a core without a cached library in the VM; with
# background compiles on, the build key of a robot of at most BACKGROUND_MAX_DISKS disks is noted here and, when
# the command has written its results, one detached child process (``python -m tdcr_nlp.solve.compiled``, lowest
# priority) compiles the noted cores into the cache for later runs. Compiled and VM Functions give the same
# values bit for bit, so which one ran never changes a result (result.json ``settings.solver.evaluation`` says
# which did).
_BACKGROUND: dict = {"on": False, "pending": {}}
_DETACHED: list = []  # the compiling processes this one started (a process left running is no leak to warn of)
# a larger robot's C takes minutes to compile (13.5 MB of C at 128 disks): compiled only when asked for (true)
BACKGROUND_MAX_DISKS = 32
BACKGROUND_ENV = "TDCR_NLP_BACKGROUND_COMPILE"  # "0": never compile in the background (the test suite sets it)


def set_background_compiles(on: bool) -> None:
    """Note cores without a cached library for :func:`start_background_compiles` (``on`` and
    ``$TDCR_NLP_BACKGROUND_COMPILE`` not ``0``), or stop noting them."""
    _BACKGROUND["on"] = bool(on) and os.environ.get(BACKGROUND_ENV, "1") != "0"
    _BACKGROUND["pending"].clear()


def take_noted_compiles() -> dict:
    """The libraries this process noted for a background compile (``library key -> job``), forgotten here: a
    study worker hands them to the process that starts the compile (:mod:`tdcr_nlp.analysis.executor`)."""
    noted = dict(_BACKGROUND["pending"])
    _BACKGROUND["pending"].clear()
    return noted


def note_compiles(noted: dict) -> None:
    """Note libraries another process noted (:func:`take_noted_compiles`), when background compiles are on."""
    if _BACKGROUND["on"]:
        for key, job in noted.items():
            _BACKGROUND["pending"].setdefault(key, job)


def background_compiles_on() -> bool:
    """Whether this process notes libraries for a background compile (:func:`set_background_compiles`)."""
    return bool(_BACKGROUND["on"])


def command_solver_options(solver, compiled_given: bool):
    """The solver options a command runs: as given where the file sets ``solver.compiled``; otherwise
    ``compiled="auto"`` (the command turns background compiles on, :func:`set_background_compiles`, starts them
    with :func:`start_background_compiles` when it is done, and turns them off)."""
    from dataclasses import replace

    return solver if compiled_given else replace(solver, compiled="auto")


def start_background_compiles() -> int:
    """Start one detached, low-priority process that compiles the noted cores' libraries into the cache
    (cores another process is compiling already are left to it, and libraries whose build failed within
    :data:`~tdcr_nlp.solve.library_cache.FAILED_MARKER_SECONDS` are not tried again); returns how many it
    compiles (0: none started). The noted cores are forgotten either way."""
    import pickle
    import subprocess
    import sys

    pending = {key: job for key, job in _BACKGROUND["pending"].items()
               if not (library_cache.being_compiled(key) or library_cache.recently_failed(key))}
    _BACKGROUND["pending"].clear()
    if not pending or disk_cache.shared_cache() is None:
        return 0
    try:
        for key in pending:
            library_cache.mark_compiling(key, True)
        child = subprocess.Popen([sys.executable, "-m", "tdcr_nlp.solve.compiled"], stdin=subprocess.PIPE,
                                 stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True,
                                 env=dict(os.environ, TDCR_NLP_CACHE=str(default_root())))
        assert child.stdin is not None
        child.stdin.write(pickle.dumps(list(pending.items())))
        child.stdin.close()
        _DETACHED[:] = [process for process in _DETACHED if process.poll() is None] + [child]  # (reaped here)
    except (OSError, pickle.PicklingError):
        for key in pending:
            library_cache.mark_compiling(key, False)
        return 0
    return len(pending)


def wait_for_background_compiles(timeout: float = 1800.0, root: Path | None = None) -> float:
    """Wait until no library of the build cache ``root`` (default: :func:`default_root`) is being compiled in the
    background, or ``timeout`` [s] has passed; returns the wait [s]. For benchmarks and tests that time or check
    what a later run does."""
    import time

    start = time.perf_counter()
    while library_cache.compiles_in_progress(root) and time.perf_counter() - start < timeout:
        time.sleep(0.2)
    return time.perf_counter() - start


class _CoreOnly:
    """What :func:`compiled_functions` needs of a problem: its core."""

    def __init__(self, core):
        self.core = core


def _compile_noted(items: list) -> None:
    """The background process: compile each noted ``(library key, job)`` into the cache, removing each marker
    when done. A job is ``("core", build key)`` (the core from the build store, or built) or ``("stored",
    store key, name)`` (a Function of the build store: :func:`stored_function_library`)."""
    from tdcr_nlp.model.problem import build_core
    from tdcr_nlp.solve.disk_cache import set_build_cache

    with __import__("contextlib").suppress(OSError, AttributeError):
        os.nice(19)
    set_build_cache(default_root())
    for key, job in items:
        try:
            if job[0] == "core":
                compiled_functions(_CoreOnly(build_core(*job[1])))
            else:
                stored_function_library(job[1], job[2], build_missing=True)
        finally:
            library_cache.mark_compiling(key, False)


if __name__ == "__main__":
    import pickle
    import sys

    _compile_noted(pickle.loads(sys.stdin.buffer.read()))
