"""Compiled hot-path Functions (tdcr_nlp.solve.compiled): every compiled Function equals the CasADi Function it
was generated from; libraries are kept per symbolic core in the build cache and loaded, not recompiled, on the
next use; a compiler that fails, a missing compiler and a missing cache each fall back or work around, and
say which; ``compiled: auto`` means compiled only where a compiler exists and built models are kept.

(The sequence runner's compiled results against the VM's: test_engine; a damaged library: test_faults.)"""

from __future__ import annotations

import contextlib
import stat
from pathlib import Path

import numpy as np
import pytest

from tdcr_nlp.solve import disk_cache
from tdcr_nlp.model.problem import ModelOptions, build_statics_problem
from tdcr_nlp.robot import seed_robot
from tdcr_nlp.solve import compiled

ROBOT = seed_robot(n_disks=1, lock_disks=(0, 1), friction_coefficient=0.1)  # compiles in about a second
MODEL = ModelOptions(rod_points=2, locking="rod_axial")
LAYOUTS = ((), (0, 1))
needs_compiler = pytest.mark.skipif(compiled.find_compiler() is None, reason="no C compiler on this machine")


@pytest.fixture
def fresh(tmp_path, monkeypatch):
    """A build cache of its own, turned on, and no library loaded in this process (for one test)."""
    monkeypatch.setenv("TDCR_NLP_CACHE", str(tmp_path / "cache"))
    with _cache_on():
        compiled._LOADED.clear()
        yield tmp_path / "cache"
        compiled._LOADED.clear()


@contextlib.contextmanager
def _cache_on():
    """The shared cache turned on (a ``--no-cache`` run earlier in this process turns it off), then as before."""
    was_off = disk_cache.shared_cache() is None
    disk_cache.set_disabled(False)
    try:
        yield
    finally:
        disk_cache.set_disabled(was_off)


def _problem(layout=(0, 1)):
    return build_statics_problem(ROBOT, MODEL, layout)


def _random_inputs(function, rng):
    """Random numeric values for every input of a CasADi Function (states, parameters, directions)."""
    return [rng.normal(0.0, 0.5, function.size_in(i)) for i in range(function.n_in())]


@pytest.fixture(scope="module")
def built(tmp_path_factory):
    """Both layouts compiled once for the module into a cache of its own: (cache folder, {layout: result})."""
    folder = tmp_path_factory.mktemp("compiled") / "cache"
    with pytest.MonkeyPatch.context() as patch, _cache_on():
        patch.setenv("TDCR_NLP_CACHE", str(folder))
        compiled._LOADED.clear()
        results = {layout: compiled.compiled_functions(_problem(layout)) for layout in LAYOUTS}
        yield folder, results
    compiled._LOADED.clear()


@needs_compiler
@pytest.mark.parametrize("layout", LAYOUTS, ids=["unlocked", "locked"])
def test_every_compiled_function_equals_the_function_it_was_generated_from(built, layout):
    folder, results = built
    problem, result = _problem(layout), results[layout]
    assert result.compiled and not result.from_cache, result.note
    assert result.library.startswith(str(folder)) and result.note.startswith("compiled")
    vm = compiled.hot_path_functions(problem)
    assert set(result.functions) == set(vm) == set(compiled.COMPILED_NAMES)
    rng = np.random.default_rng(5)
    for name in compiled.COMPILED_NAMES:
        ours, theirs = result.functions[name], vm[name]
        assert ours.n_out() == theirs.n_out() and ours.n_in() == theirs.n_in(), name
        for _ in range(2):
            inputs = _random_inputs(theirs, rng)
            for a, b in zip(ours.call(inputs), theirs.call(inputs), strict=True):
                a, b = a.full(), b.full()
                assert a.shape == b.shape, name
                np.testing.assert_array_equal(a, b, err_msg=name)  # the same operations, rounded alike
    assert result.residual is result.functions["residual"]


@needs_compiler
def test_a_library_is_kept_per_layout_and_loaded_from_the_cache_next_time(built, monkeypatch):
    folder, results = built
    monkeypatch.setenv("TDCR_NLP_CACHE", str(folder))
    with _cache_on():
        _check_kept_and_loaded(folder, results)


def _check_kept_and_loaded(folder, results) -> None:
    first, other = results[(0, 1)], results[()]
    problem = _problem((0, 1))
    assert compiled.compiled_functions(problem) is first  # held in memory for the same core
    assert other.library != first.library  # another layout, another library
    entries = sorted((folder / "compiled").iterdir())
    assert len(entries) == 2 and all((entry / "library.so").is_file() for entry in entries)
    compiled._LOADED.clear()  # as a new process would start
    again = compiled.compiled_functions(problem)
    assert again.compiled and again.from_cache and again.library == first.library
    assert again.note.startswith("loaded")
    assert sorted((folder / "compiled").iterdir()) == entries  # nothing compiled again
    x, p = np.full(problem.n_x, 0.05), problem.parameters(tensions=np.array([0.3, 0.0, 0.1]))
    np.testing.assert_allclose(again.residual(x, p).full(), problem.residual(x, p).full(), rtol=0, atol=1e-12)


@needs_compiler
def test_without_a_usable_cache_the_library_is_built_in_a_temporary_folder(fresh):
    problem = _problem()
    disk_cache.set_disabled(True)
    try:
        result = compiled.compiled_functions(problem)
    finally:
        disk_cache.set_disabled(False)
    assert result.compiled and not result.from_cache
    assert not result.library.startswith(str(fresh)) and not fresh.exists()  # nothing kept
    x, p = np.full(problem.n_x, -0.05), problem.parameters(tensions=np.array([0.0, 0.4, 0.2]))
    np.testing.assert_allclose(result.residual(x, p).full(), problem.residual(x, p).full(), rtol=0, atol=1e-12)


def test_a_compiler_that_fails_falls_back_to_the_virtual_machine_and_says_why(fresh, tmp_path, monkeypatch):
    broken = tmp_path / "broken-cc"
    broken.write_text("#!/bin/sh\necho 'fatal error: this compiler is broken' >&2\nexit 1\n")
    broken.chmod(broken.stat().st_mode | stat.S_IXUSR)
    monkeypatch.setenv("CC", str(broken))
    assert compiled.find_compiler() == str(broken)
    assert compiled.compiler_status() == f"compiled with {broken} -O1"
    problem = _problem()
    result = compiled.compiled_functions(problem)
    assert not result.compiled and result.library is None
    assert result.note.startswith("compiler failed") and "this compiler is broken" in result.note
    assert "virtual machine" in result.note
    assert not list((fresh / "compiled").glob("*/library.so"))  # no failed build kept as an entry
    x, p = np.full(problem.n_x, 0.05), problem.parameters(tensions=np.array([0.3, 0.0, 0.1]))
    np.testing.assert_array_equal(result.residual(x, p).full(), problem.residual(x, p).full())


def test_without_a_compiler_the_virtual_machine_runs_and_auto_means_not_compiled(fresh, monkeypatch):
    monkeypatch.setattr(compiled, "find_compiler", lambda: None)
    assert compiled.compiler_status() == "no C compiler found: CasADi virtual machine"
    result = compiled.compiled_functions(_problem())
    assert not result.compiled and "no C compiler" in result.note
    monkeypatch.setattr(disk_cache, "build_cache_directory", lambda: fresh)
    assert compiled.resolve_compiled("auto") is False  # kept builds, but nothing to compile with
    assert compiled.resolve_compiled(True) is True and compiled.resolve_compiled(False) is False


@needs_compiler
def test_auto_means_compiled_only_where_built_models_are_kept(fresh, monkeypatch):
    monkeypatch.setattr(disk_cache, "build_cache_directory", lambda: None)
    assert compiled.resolve_compiled("auto") is False
    assert compiled.resolve_compiled(True) is True
    monkeypatch.setattr(disk_cache, "build_cache_directory", lambda: fresh)
    assert compiled.resolve_compiled("auto") is True
    assert compiled.resolve_compiled(False) is False


@pytest.mark.parametrize("requested", [False, True])
def test_result_json_says_which_path_evaluated_the_runner(requested, fresh, tmp_path, monkeypatch):
    """``settings.solver`` of result.json gives ``compiled`` as asked for and ``evaluation``, what ran: compiled C
    when asked for and a compiler works, the CasADi virtual machine otherwise (here also with no compiler)."""
    import json

    import yaml

    from helpers import tiny_scenario
    from tdcr_nlp.cli import main

    scenario = tiny_scenario()
    scenario["robot"].update(n_disks=1, lock_disks=[0, 1])  # one disk: its library compiles in about a second
    scenario["robot"]["tendons"] = [dict(t, end_disk=1) for t in scenario["robot"]["tendons"]]
    scenario["solver"] = {"compiled": requested}
    path = tmp_path / "one.yaml"
    path.write_text(yaml.safe_dump(scenario))
    compilers = [True, False] if requested else [True]
    for has_compiler in compilers:
        if not has_compiler:
            monkeypatch.setattr(compiled, "find_compiler", lambda: None)
            compiled._LOADED.clear()
            from tdcr_nlp.solve import engine

            engine._EVALUATORS.clear()
        out = tmp_path / f"out_{has_compiler}"
        assert main(["solve", str(path), "--out", str(out), "--quiet", "--no-plots"]) == 0
        solver = json.loads((out / "result.json").read_text())["settings"]["solver"]
        expected = requested and has_compiler and compiled.find_compiler() is not None
        assert solver["compiled"] is requested
        assert solver["evaluation"] == ("compiled C" if expected else "CasADi virtual machine")
    compiled._LOADED.clear()


@needs_compiler
def test_a_cached_library_is_found_by_its_core_without_generating_its_c_code(built, monkeypatch):
    """A core that build_core built names its library by its build key: a process that finds the library in
    the cache opens it without generating the C source (0.5 s for the seed robot's cores)."""
    folder, results = built
    monkeypatch.setenv("TDCR_NLP_CACHE", str(folder))

    def no_code(problem):
        raise AssertionError("generated C for a cached library")

    with _cache_on():
        compiled._LOADED.clear()
        monkeypatch.setattr(compiled, "_generator", no_code)
        again = compiled.compiled_functions(_problem((0, 1)))
    assert again.compiled and again.from_cache and again.library == results[(0, 1)].library
    compiled._LOADED.clear()


def _one_disk_scenario(tmp_path, solver=None):
    import yaml

    from helpers import tiny_scenario

    scenario = tiny_scenario()
    scenario["robot"].update(n_disks=1, lock_disks=[0, 1])  # one disk: its library compiles in about a second
    scenario["robot"]["tendons"] = [dict(t, end_disk=1) for t in scenario["robot"]["tendons"]]
    if solver is not None:
        scenario["solver"] = solver
    path = tmp_path / f"one_{len(list(tmp_path.glob('one_*.yaml')))}.yaml"
    path.write_text(yaml.safe_dump(scenario))
    return path


def _new_process_state() -> None:
    from tdcr_nlp.solve import engine

    compiled._LOADED.clear()
    engine._EVALUATORS.clear()


@needs_compiler
def test_solve_runs_the_vm_until_its_background_compile_has_kept_the_libraries(fresh, tmp_path, monkeypatch, capsys):
    """Without ``solver.compiled`` in the file, ``tdcr-nlp solve`` runs ``compiled: auto``: a first run
    evaluates in the VM, says it compiles in the background, and a detached process keeps the libraries; the
    next run evaluates them compiled, with the same numbers. A file with ``compiled: false`` starts nothing."""
    import json

    from tdcr_nlp.cli import main

    monkeypatch.setenv(compiled.BACKGROUND_ENV, "1")
    _new_process_state()
    off = _one_disk_scenario(tmp_path, {"compiled": False})
    assert main(["solve", str(off), "--out", str(tmp_path / "off"), "--no-plots"]) == 0
    assert "background" not in capsys.readouterr().err and not (fresh / "compiled").exists()
    path = _one_disk_scenario(tmp_path)
    _new_process_state()
    assert main(["solve", str(path), "--out", str(tmp_path / "first"), "--no-plots"]) == 0
    assert "to C in the background" in capsys.readouterr().err
    first = json.loads((tmp_path / "first" / "result.json").read_text())
    assert first["settings"]["solver"]["compiled"] == "auto"
    assert first["settings"]["solver"]["evaluation"] == "CasADi virtual machine"
    compiled.wait_for_background_compiles(timeout=180.0)
    assert not list((fresh / "compiled").glob("*.compiling"))
    assert list((fresh / "compiled").glob("*/library.so"))
    _new_process_state()
    assert main(["solve", str(path), "--out", str(tmp_path / "second"), "--no-plots"]) == 0
    assert "background" not in capsys.readouterr().err  # nothing left to compile
    second = json.loads((tmp_path / "second" / "result.json").read_text())
    assert second["settings"]["solver"]["evaluation"] == "compiled C"
    for a, b in zip(first["steps"], second["steps"], strict=True):
        assert a["tip_position_m"] == b["tip_position_m"] and a["residual_norm"] == b["residual_norm"]
    _new_process_state()


@needs_compiler
def test_a_stored_function_gets_a_compiled_twin_noted_then_compiled_and_found(fresh, monkeypatch):
    """An inverse problem's Gauss-Newton Function is kept in the build cache; its compiled twin is looked up by
    the stored entry's key: missing, it is noted for the background compile (background compiles on) and None is
    returned; compiled (as the background process does), it is found next time and gives the same values bit
    for bit, without the stored Function being deserialised."""
    import casadi as ca

    x = ca.SX.sym("x", 3)
    y = ca.vertcat(ca.sin(x[0]) * x[1], ca.exp(x[2] / 3) - x[0] * x[2], x[1] ** 3)
    function = ca.Function("gauss_newton", [x], [y, ca.jacobian(y, x)])
    cache = disk_cache.shared_cache()
    disk_cache.store_functions(cache, "functions", "gauss_newton_test", {"gauss_newton": function})
    monkeypatch.setenv(compiled.BACKGROUND_ENV, "1")
    compiled.set_background_compiles(True)
    try:
        assert compiled.stored_function_library("gauss_newton_test", "gauss_newton") is None
        noted = list(compiled._BACKGROUND["pending"].values())
        assert noted == [("stored", "gauss_newton_test", "gauss_newton")]
    finally:
        compiled.set_background_compiles(False)
    made = compiled.stored_function_library("gauss_newton_test", "gauss_newton", build_missing=True)
    assert made is not None
    monkeypatch.setattr(disk_cache, "function_from_bytes", lambda data: pytest.fail("deserialised"))
    found = compiled.stored_function_library("gauss_newton_test", "gauss_newton")
    assert found is not None
    value = np.array([0.3, -1.7, 2.2])
    for ours, theirs in zip(found(value), function(value), strict=True):
        np.testing.assert_array_equal(ours.full(), theirs.full())


def test_a_library_that_would_need_more_memory_than_is_available_is_not_compiled(fresh, monkeypatch, capsys):
    """The compiler is not run on a source whose compile would need more memory than the machine has available
    (a compile of an inverse NLP's Hessian took 12 GB): the reason is the failure, nothing is kept, and the
    caller keeps the VM."""
    import casadi as ca

    from tdcr_nlp.cli import main
    from tdcr_nlp.solve import library_cache

    x = ca.SX.sym("x", 2)
    function = ca.Function("f", [x], [ca.sin(x) * x[0]])
    built = []
    monkeypatch.setattr(library_cache, "available_memory", lambda: library_cache.COMPILE_MEMORY_BASE / 2)
    with library_cache.compiled_library(lambda: compiled._one_function(function), b"salt",
                                        lambda source, library: built.append(source) or pytest.fail("compiled"),
                                        "memory_test") as library:
        assert library.path is None and library.failure.startswith("not compiled:")
        assert "GB available" in library.failure
    assert not built and disk_cache.shared_cache().lookup("compiled", "memory_test", (library_cache.LIBRARY,)) is None
    # the failure is marked: the background compile does not start it again (for a day), and cache info says so
    assert library_cache.recently_failed("memory_test") and library_cache.failed_compiles() == ["memory_test"]
    monkeypatch.setenv(compiled.BACKGROUND_ENV, "1")
    compiled.set_background_compiles(True)
    try:
        compiled.note_compiles({"memory_test": ("stored", "memory_test", "f")})
        assert compiled.start_background_compiles() == 0
    finally:
        compiled.set_background_compiles(False)
    assert main(["cache", "info"]) == 0
    assert "whose build failed in the last day (not tried again in the background): 1" in capsys.readouterr().out
    # a build that succeeds removes the mark
    monkeypatch.setattr(library_cache, "available_memory", lambda: None)
    with library_cache.compiled_library(lambda: compiled._one_function(function), b"salt",
                                        lambda source, library: library.write_bytes(b"not a real library") and None,
                                        "memory_test") as library:
        assert library.path is not None
    assert not library_cache.recently_failed("memory_test")


def test_available_memory_is_read_where_the_system_reports_it():
    from tdcr_nlp.solve import library_cache

    memory = library_cache.available_memory()
    if Path("/proc/meminfo").exists():
        assert memory is not None and memory > 0


CMI_LAYOUTS = ((1,), (0, 1))


@contextlib.contextmanager
def _cmi_nlp_in(cache: Path, monkeypatch):
    """A CMI NLP of ``ROBOT`` with the build cache at ``cache`` (background compiles allowed), then as before."""
    from tdcr_nlp.analysis.inverse import driver
    from tdcr_nlp.model.inverse_nlp import build_sequence_nlp, nlp_spec

    nlp = build_sequence_nlp(nlp_spec(ROBOT, MODEL, (CMI_LAYOUTS,), compliance=True))
    previous = disk_cache.build_cache_directory()
    disk_cache.set_build_cache(cache)
    monkeypatch.setenv(compiled.BACKGROUND_ENV, "1")
    driver.clear_solver_cache()
    try:
        yield nlp
    finally:
        driver.clear_solver_cache()
        disk_cache.set_build_cache(previous)


def _adjoint_and_noted_compiles(nlp):
    """``cmi_adjoint_function(nlp, "auto")`` with background compiles on, and the compiles it noted."""
    from tdcr_nlp.analysis.inverse import driver

    compiled.set_background_compiles(True)
    try:
        return driver.cmi_adjoint_function(nlp, "auto"), compiled.take_noted_compiles()
    finally:
        compiled.set_background_compiles(False)


def _stored_adjoints(cache: Path, name: str) -> list[str]:
    folder = cache / "functions"
    return [entry.name for entry in folder.iterdir() if entry.name.startswith(name)] if folder.exists() else []


@needs_compiler
def test_the_cmi_gradients_adjoint_is_stored_for_its_compile_and_its_twin_gives_the_same_gradient(fresh, monkeypatch):
    """``cmi_adjoint_function`` (the CMI phases' ``grad_f``): without a library it is the SX adjoint, built, stored
    once as the source of a compile and noted for the background compile; compiled, the twin is found next time
    (nothing built), and the CMI gradient through it equals the SX one bit for bit."""
    from tdcr_nlp.analysis.inverse import driver

    with _cmi_nlp_in(fresh, monkeypatch) as nlp:
        built, noted = _adjoint_and_noted_compiles(nlp)
        assert built.is_a("SXFunction") and built.name() == "tip_compliance_adjoint"
        assert [job[0] for job in noted.values()] == ["stored"] and list(noted.values())[0][2] == built.name()
        assert len(_stored_adjoints(fresh, built.name())) == 1
        driver.clear_solver_cache()
        twin = driver.cmi_adjoint_function(nlp, True)  # compiled now, from the stored entry
        assert twin.class_name() == "External"
        driver.clear_solver_cache()
        monkeypatch.setattr(driver, "tip_compliance_adjoint_function", lambda *a: pytest.fail("built again"))
        found = driver.cmi_adjoint_function(nlp, "auto")
        assert found.class_name() == "External"
        rng = np.random.default_rng(11)
        inputs = _random_inputs(built, rng)
        np.testing.assert_array_equal(found(*inputs).full(), built(*inputs).full())
        w = 0.2 * rng.standard_normal(nlp.n_w)
        p = nlp.base_parameters(ROBOT)
        nlp.set_layouts(p, (CMI_LAYOUTS,))
        nlp.parameters.set(p, "w_cmi", 1.0)
        for ours, theirs in zip(nlp.objective_gradient_function(found)(w, p),
                                nlp.objective_gradient_function(built)(w, p), strict=True):
            assert np.all(np.isfinite(theirs.full())) and np.any(theirs.full() != 0.0)
            np.testing.assert_array_equal(ours.full(), theirs.full())


@needs_compiler
def test_the_cmi_gradients_adjoint_of_a_larger_robot_is_not_compiled_in_the_background(fresh, monkeypatch):
    """As for the cores' libraries, ``compiled: auto`` compiles the CMI gradient's adjoint in the background only
    for robots of at most ``BACKGROUND_MAX_DISKS`` disks: a larger one's is built, neither stored nor noted."""
    from tdcr_nlp.analysis.inverse import driver

    monkeypatch.setattr(driver, "BACKGROUND_MAX_DISKS", ROBOT.n_disks - 1)
    with _cmi_nlp_in(fresh, monkeypatch) as nlp:
        built, noted = _adjoint_and_noted_compiles(nlp)
        assert built.is_a("SXFunction") and noted == {}
        assert _stored_adjoints(fresh, built.name()) == []
