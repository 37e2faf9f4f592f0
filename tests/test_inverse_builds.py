"""Tests of what the inverse commands share between NLP builds (docs/benchmarks.md, "Inverse commands: where the
time goes"): the CMI phase's solver reuses the shape-fit phase's constraint Jacobian, the Gauss-Newton
Function differentiates only the equilibrium rows, and plan orders with one NLP signature are one executor
piece. Each shortcut must give exactly the values (and so the iterates and answers) of the build it replaces;
the CMI phase's gradient by the adjoint gives them to rounding, and the answers to 1e-9 m.
"""

from __future__ import annotations

import casadi as ca
import numpy as np
import pytest

from tdcr_nlp.analysis.inverse import (InverseOptions, calibrate, engagement_orders, find_same_shape,
                                       synthetic_measurements, target_from_sequence)
from tdcr_nlp.analysis.inverse import driver
from tdcr_nlp.analysis.inverse.planning import ORDERS_PER_BUILD, order_pieces
from tdcr_nlp.loading import Environment, Step
from tdcr_nlp.model.inverse_nlp import SequenceNlp, build_sequence_nlp, nlp_spec
from tdcr_nlp.model.problem import ModelOptions
from tdcr_nlp.robot import seed_robot
from tdcr_nlp.solve.disk_cache import FUNCTION_SUFFIX, CacheWarning, set_build_cache

LAYOUTS = ((6,), (3, 6))
TARGET = [Step((0,), (1.0, 0.0, 0.0)), Step((0, 3), (0.0, 2.0, 2.0))]
START = [Step((6,), (0.0, 2.0, 2.0)), Step((3, 6), (1.0, 0.0, 0.0))]


def _robot():
    return seed_robot(n_disks=6, lock_disks=(0, 2, 3, 4, 6), disk_mass=0.0)


def _points(nlp, count: int = 3):
    rng = np.random.default_rng(7)
    robot = _robot()
    for _ in range(count):
        w = 0.2 * rng.standard_normal(nlp.n_w)
        p = nlp.base_parameters(robot) + 0.1 * rng.standard_normal(nlp.parameters.size)
        yield w, p


def test_constraint_spec_drops_only_an_objective_term():
    robot, model = _robot(), ModelOptions()
    plain = nlp_spec(robot, model, (LAYOUTS,))
    solve = nlp_spec(robot, model, (LAYOUTS,), compliance=True, compliance_form="solve")
    lifted = nlp_spec(robot, model, (LAYOUTS,), compliance=True, compliance_form="lifted")
    assert plain.constraint_spec() == plain
    assert solve.constraint_spec() == plain
    assert lifted.constraint_spec() == lifted  # adds unknowns and sensitivity constraints: shares nothing


def test_cmi_phase_solver_reuses_the_shape_phase_constraint_jacobian():
    driver.clear_solver_cache()
    robot, model, options = _robot(), ModelOptions(), InverseOptions()
    fit = build_sequence_nlp(nlp_spec(robot, model, (LAYOUTS,)))
    cmi = build_sequence_nlp(nlp_spec(robot, model, (LAYOUTS,), compliance=True))
    fit_solver, _ = driver.ipopt_solver(fit, options, "exact")
    cmi_solver, _ = driver.ipopt_solver(cmi, options, "limited-memory")
    shared = fit_solver.get_function("nlp_jac_g")
    assert hash(cmi_solver.get_function("nlp_jac_g")) == hash(shared)  # the same Function object
    # the Jacobian the CMI solver would have made itself has exactly the same values: CasADi's from the expanded
    # NLP, and the one the default CMI solver builds when nothing is shared (SequenceNlp.constraint_jacobian_function)
    own = ca.nlpsol("own", "ipopt", cmi.differentiable_nlp(), {"expand": True, "print_time": False,
                                                               "ipopt.print_level": 0,
                                                               "ipopt.hessian_approximation": "limited-memory"})
    own_jacobian, own_g = own.get_function("nlp_jac_g"), own.get_function("nlp_g")
    unshared = cmi.constraint_jacobian_function()
    fit_g, cmi_g = fit_solver.get_function("nlp_g"), cmi_solver.get_function("nlp_g")
    for w, p in _points(cmi):
        g_shared, j_shared = (v.full() for v in shared(w, p))
        for jacobian in (own_jacobian, unshared):
            g_own, j_own = (v.full() for v in jacobian(w, p))
            assert np.array_equal(j_shared, j_own) and np.array_equal(g_shared, g_own)
        assert np.array_equal(own_g(w, p).full(), fit_g(w, p).full())
        assert np.array_equal(cmi_g(w, p).full(), fit_g(w, p).full())
        assert np.all(np.isfinite(j_own)) and np.count_nonzero(j_own) > cmi.n_w


def test_inverse_solvers_build_no_lagrangian_gradient_and_solve_as_a_solver_with_it():
    """``no_nlp_grad`` (driver.ipopt_options): CasADi builds no ``nlp_grad`` Function, and IPOPT's answer
    (``x``, ``f``, ``g`` and the multipliers) is the same bit for bit as a solver's that builds it."""
    driver.clear_solver_cache()
    robot, model, options = _robot(), ModelOptions(), InverseOptions()
    fit = build_sequence_nlp(nlp_spec(robot, model, (LAYOUTS,)))
    solver, _ = driver.ipopt_solver(fit, options, "exact")
    assert "nlp_grad" not in solver.get_function()
    with_gradient = dict(driver.ipopt_options(options, "exact"), no_nlp_grad=False, calc_lam_p=True)
    reference = ca.nlpsol("with_nlp_grad", "ipopt", fit.nlp, with_gradient)
    assert "nlp_grad" in reference.get_function()
    w, p = np.zeros(fit.n_w), fit.base_parameters(robot)
    fit.set_layouts(p, (LAYOUTS,))
    lbx, ubx = fit.variable_bounds(max_tension=5.0)
    lbg, ubg = fit.constraint_bounds()
    bounds = {"lbx": lbx, "ubx": ubx, "lbg": lbg, "ubg": ubg}
    ours, theirs = solver(x0=w, p=p, **bounds), reference(x0=w, p=p, **bounds)
    assert solver.stats()["iter_count"] == reference.stats()["iter_count"] > 0
    assert solver.stats()["success"], solver.stats()["return_status"]
    for name in ("x", "f", "g", "lam_x", "lam_g"):
        assert np.array_equal(ours[name].full(), theirs[name].full()), name


@pytest.mark.slow
def test_same_shape_with_a_shared_jacobian_is_identical_to_separate_builds():
    """The whole two-phase answer, bit for bit: with the shared Jacobian and with each solver building its own.
    Slow (two same-shape runs, four IPOPT builds): the default run checks that the shared Jacobian is the very
    Function and has exactly the values of the one the CMI solver would build (above)."""
    robot = _robot()
    target = target_from_sequence(robot, TARGET)

    def run(share: bool):
        driver.clear_solver_cache()
        return find_same_shape(robot, target, START, cmi_objective="max", shape_tolerance=1e-3,
                               options=InverseOptions(share_constraint_jacobian=share))

    shared, separate = run(True), run(False)
    assert shared.success and separate.success, (shared.message, separate.message)
    assert len(shared.phases) == len(separate.phases) >= 2  # a third: the escape from a symmetric answer
    assert [p.iterations for p in shared.phases] == [p.iterations for p in separate.phases]
    for a, b in zip(shared.phases, separate.phases, strict=True):
        assert np.array_equal(a.w, b.w)
    assert np.array_equal(shared.tensions, separate.tensions)
    assert np.array_equal(shared.disk_positions, separate.disk_positions)
    assert shared.cmi == separate.cmi and shared.nlp_cmi == separate.nlp_cmi


def test_gauss_newton_function_equals_the_equilibrium_rows_of_the_full_jacobian():
    robot, model = _robot(), ModelOptions()
    nlp = build_sequence_nlp(nlp_spec(robot, model, (((0,), (0, 3)),), free_tensions=False,
                                      fit_youngs_modulus=True, fit_rotation=True))
    function = nlp.gauss_newton_function()
    rows = nlp.equilibrium_rows()
    assert len(rows) == sum(nlp.cores[(0, e)].n_x for e in nlp.steps[0]) < nlp.constraints.size
    w_sx, p_sx = ca.SX.sym("w", nlp.n_w), ca.SX.sym("p", nlp.parameters.size)
    g = ca.Function("g", [nlp.nlp["x"], nlp.nlp["p"]], [nlp.nlp["g"]]).expand()(w_sx, p_sx)
    full = ca.Function("full", [w_sx, p_sx], [g, ca.jacobian(g, w_sx)])
    for w, p in _points(nlp):
        g_eq, j_eq, _, _ = (v.full() for v in function(w, p))
        g_all, j_all = (v.full() for v in full(w, p))
        assert np.array_equal(g_eq.ravel(), g_all.ravel()[rows])
        assert np.array_equal(j_eq, j_all[rows])


def test_plan_orders_of_one_signature_are_one_piece():
    orders = engagement_orders((0, 8, 16), 2)  # (0,) alone, then three two-step orders of one signature
    assert orders == [(0,), (0, 8), (0, 16), (8, 16)]
    assert order_pieces(orders, 2) == [[0], [1, 2, 3]]
    assert order_pieces(orders, 1) == [[0], [1, 2, 3]]
    many = [(0, d) for d in range(1, 10)]  # nine orders of one signature
    assert order_pieces(many, 1) == [list(range(9))]
    two = order_pieces(many, 2)
    assert len(two) == 2 and sorted(i for piece in two for i in piece) == list(range(9))
    assert all(len(piece) >= ORDERS_PER_BUILD for piece in two)
    assert len(order_pieces(many, None)) == 9 // ORDERS_PER_BUILD
    three_steps = [(0, 2, 4), (0, 2), (0, 3, 4), (0, 4, 2)]  # the last one splits a portion: its own NLP
    assert order_pieces(three_steps, 2) == [[0, 2], [1], [3]]


@pytest.mark.parametrize("workers", [1, 2])
def test_plan_pieces_cover_every_order_once(workers):
    orders = engagement_orders((0, 2, 3, 4, 6), 3)
    pieces = order_pieces(orders, workers)
    assert sorted(i for piece in pieces for i in piece) == list(range(len(orders)))
    assert all(piece == sorted(piece) for piece in pieces)


@pytest.mark.slow
def test_gauss_newton_functions_from_the_disk_cache_give_the_same_calibration(tmp_path, monkeypatch):
    """Uncached, first cached run (builds and stores), second (loads; building is made impossible) and a run
    after damaging an entry (warns, rebuilds, stores again): the same fit, bit for bit. Slow (five calibrations):
    the default run checks the Gauss-Newton Function's values (above), the exact recovery of a calibration
    (test_inverse.py) and the rebuild of damaged cache entries (test_faults.py)."""
    robot = seed_robot(n_disks=6, lock_disks=(0, 2, 3, 4, 6), disk_mass=0.5e-3)
    gravity = Environment((0.0, 0.0, -9.81))
    configs = {
        "a": [Step((0,), (1.2, 0.2, 0.2)), Step((0, 3), (0.2, 1.0, 0.2))],
        "b": [Step((6,), (0.2, 1.3, 0.2)), Step((3, 6), (0.2, 0.2, 1.1))],
        "c": [Step((0,), (0.2, 0.2, 1.4))],
    }
    data = synthetic_measurements(robot, configs, 50e9, np.radians([1.5, -2.0, 3.0]), noise_std=2e-4, seed=3,
                                  environment=gravity)

    def run():
        driver.clear_solver_cache()
        return calibrate(robot, configs, data, environment=gravity)

    set_build_cache(None)
    uncached = run()
    folder = tmp_path / "cache"
    try:
        set_build_cache(folder)
        first = run()
        entries = sorted((folder / "functions").glob("gauss_newton_*"))
        assert len(entries) == 2  # the two signatures: one step, two steps
        sizes = {entry: (entry / f"gauss_newton{FUNCTION_SUFFIX}").stat().st_size for entry in entries}
        with monkeypatch.context() as patch:
            def no_build(self):
                raise AssertionError("built although the cache holds it")

            patch.setattr(SequenceNlp, "gauss_newton_function", no_build)
            second = run()
        damaged = entries[0] / f"gauss_newton{FUNCTION_SUFFIX}"
        damaged.write_bytes(damaged.read_bytes()[:1000])
        with pytest.warns(CacheWarning, match="damaged"):
            third = run()
        assert (entries[0] / f"gauss_newton{FUNCTION_SUFFIX}").stat().st_size == sizes[entries[0]]  # rebuilt and stored
        with monkeypatch.context() as patch:
            patch.setattr(SequenceNlp, "gauss_newton_function", no_build)
            fourth = run()
    finally:
        set_build_cache(None)
    assert uncached.success, uncached.message
    for result in (first, second, third, fourth):
        assert result.success, result.message
        assert result.youngs_modulus == uncached.youngs_modulus
        assert np.array_equal(result.angles, uncached.angles)
        assert result.fit is not None and uncached.fit is not None
        assert result.fit.iterations == uncached.fit.iterations
        assert result.train_rms_m == uncached.train_rms_m


def test_cmi_gradient_by_the_adjoint_equals_reverse_mode_through_the_objective():
    """The CMI phase's ``grad_f`` (``SequenceNlp.objective_gradient_function``, docs/model.md section 11, "The CMI's
    gradient"): the adjoint of the tip compliance gives CasADi's reverse-mode gradient of ``f`` to rounding (not bit
    for bit: LU solves at run time instead of the symbolic solve), for every objective weight, at bent states."""
    robot, model = _robot(), ModelOptions()
    cmi = build_sequence_nlp(nlp_spec(robot, model, (LAYOUTS,), compliance=True))
    assert cmi.objective_gradient_function() is not None
    assert build_sequence_nlp(nlp_spec(robot, model, (LAYOUTS,))).objective_gradient_function() is None
    lifted = build_sequence_nlp(nlp_spec(robot, model, (LAYOUTS,), compliance=True, compliance_form="lifted"))
    assert lifted.objective_gradient_function() is None  # its CMI needs no solve: differentiated as it is
    symbolic = cmi.differentiable_nlp()  # C_t by the symbolic solve, which CasADi can expand and differentiate
    reverse = ca.Function("reverse", [symbolic["x"], symbolic["p"]],
                          [symbolic["f"], ca.gradient(symbolic["f"], symbolic["x"])]).expand()
    adjoint = cmi.objective_gradient_function()
    objective = ca.Function("f", [cmi.nlp["x"], cmi.nlp["p"]], [cmi.nlp["f"]])  # what the CMI solver evaluates
    rng = np.random.default_rng(3)
    for _ in range(3):
        w = 0.2 * rng.standard_normal(cmi.n_w)  # bent (scaled curvatures up to about 0.5), tensions up to 0.6 tau_s
        p = cmi.base_parameters(robot)
        cmi.set_layouts(p, (LAYOUTS,))
        for name in ("w_shape", "w_direction", "w_effort", "w_cmi"):
            cmi.parameters.set(p, name, rng.uniform(-1.0, 1.0))
        f_ref, g_ref = (v.full().ravel() for v in reverse(w, p))
        f_adj, g_adj = (v.full().ravel() for v in adjoint(w, p))
        assert objective(w, p).full().ravel()[0] == f_adj[0]  # f and grad_f from the same LU solve, bit for bit
        assert np.all(np.isfinite(g_ref)) and np.max(np.abs(g_ref)) > 1e-3
        assert f_adj[0] == pytest.approx(f_ref[0], rel=1e-10)
        np.testing.assert_allclose(g_adj, g_ref, rtol=0, atol=1e-9 * np.max(np.abs(g_ref)))


def test_cmi_phase_with_the_adjoint_gradient_reaches_the_automatic_gradient_answer():
    robot = _robot()
    target = target_from_sequence(robot, TARGET)
    results = [find_same_shape(robot, target, START, cmi_objective="max", shape_tolerance=2e-3,
                               options=InverseOptions(cmi_gradient=gradient)) for gradient in ("adjoint", "automatic")]
    for result in results:
        assert result.success, result.message
        assert len(result.phases) >= 2 and result.phases[1].iterations > 5
    adjoint, automatic = results
    np.testing.assert_allclose(adjoint.disk_positions, automatic.disk_positions, rtol=0, atol=1e-9)
    # the tendons' common mode barely moves the shape or the CMI (only the 1e-4 effort term holds it): 1e-6 N
    np.testing.assert_allclose(adjoint.tensions, automatic.tensions, rtol=0, atol=1e-6)
    assert adjoint.cmi == pytest.approx(automatic.cmi, rel=1e-9)
    with pytest.raises(Exception, match="cmi_gradient"):
        InverseOptions(cmi_gradient="finite differences")


def test_a_default_cmi_phase_solver_builds_no_symbolic_solve(monkeypatch):
    """The CMI NLP's objective takes ``C_t`` from an LU at evaluation time, and the default CMI-phase solver
    (limited-memory, the adjoint gradient) is given every derivative: neither builds the symbolic linear solve of
    ``tip_compliance_function``. A solver that differentiates the objective (``cmi_gradient="automatic"``) gets
    ``differentiable_nlp``, built then, with the same objective to rounding."""
    from tdcr_nlp.model import inverse_nlp

    driver.clear_solver_cache()
    robot, model, options = _robot(), ModelOptions(rod_points=3), InverseOptions()  # a spec no other test builds
    built = []
    original = inverse_nlp.tip_compliance_function
    monkeypatch.setattr(inverse_nlp, "tip_compliance_function", lambda *a: built.append(a) or original(*a))
    cmi = build_sequence_nlp(nlp_spec(robot, model, (LAYOUTS,), compliance=True))
    solver, _ = driver.ipopt_solver(cmi, options, "limited-memory")
    assert built == [] and not solver.get_function("nlp_f").is_a("SXFunction")
    automatic, _ = driver.ipopt_solver(cmi, InverseOptions(cmi_gradient="automatic"), "limited-memory")
    assert len(built) == 1 and automatic.get_function("nlp_f").is_a("SXFunction")
    runtime = ca.Function("f", [cmi.nlp["x"], cmi.nlp["p"]], [cmi.nlp["f"]])
    symbolic = ca.Function("f", [cmi.nlp["x"], cmi.nlp["p"]], [cmi.differentiable_nlp()["f"]])
    rng = np.random.default_rng(5)
    for _ in range(3):
        w = 0.2 * rng.standard_normal(cmi.n_w)  # bent states, as in the gradient's test above
        p = cmi.base_parameters(robot)
        cmi.set_layouts(p, (LAYOUTS,))
        cmi.parameters.set(p, "w_cmi", 1.0)
        assert float(runtime(w, p)) == pytest.approx(float(symbolic(w, p)), rel=1e-10)
