"""Tests of the solver back-ends and the solver chain (tdcr_nlp.solve.backends)."""

from __future__ import annotations

import casadi as ca
import numpy as np
import pytest

from helpers import case1, chain, problem, robot
from tdcr_nlp.analysis.sequence import stability, step_parameters, step_problem
from tdcr_nlp.errors import ConvergenceError
from tdcr_nlp.model.outputs import root_hessian_function
from tdcr_nlp.solve.backends import METHODS, SolverChain, SolverOptions, ipopt_rootfinder_options, residual_norm
from tdcr_nlp.solve.results import SolveStatus


def _bend_parameters(prob, factor=1.0):
    return prob.parameters(tensions=np.array([factor * robot().ninety_degree_tension(), 0.0, 0.0]))


@pytest.fixture(scope="module")
def bend_solutions():
    prob = problem("internal_moment", ())
    p = _bend_parameters(prob)
    solutions = {}
    for method in METHODS:
        solutions[method] = chain(method).solve(prob, np.zeros(prob.n_x), p)
    return prob, p, solutions


# ------------------------------------------------------------------------------ 14. every back-end
@pytest.mark.parametrize("method", METHODS)
def test_backend_solves_ninety_degree_bend_from_straight(bend_solutions, method):
    prob, p, solutions = bend_solutions
    sol = solutions[method]
    assert sol.success, sol.message
    assert sol.status == SolveStatus.CONVERGED
    assert sol.method == method
    assert len(sol.attempts) == 1
    assert sol.residual_norm < 1e-10
    assert sol.residual_norm == residual_norm(prob, sol.x, p)  # re-evaluated at the returned point
    assert sol.iterations >= 1 and sol.solve_time_s > 0
    assert np.degrees(np.arccos(prob.frames(sol.x)[-1, 2, 2])) > 80  # really bent


def test_backends_agree_on_tip(bend_solutions):
    prob, _, solutions = bend_solutions
    tips = {m: prob.frames(s.x)[-1, :3, 3] for m, s in solutions.items()}
    # |r| < 1e-10 in each, and a stiffness of order 0.1 (dimensionless) turns it into |dk| L < ~1e-9, i.e.
    # < ~1e-10 m at the tip; they actually agree to ~1e-15 m. 1e-9 m is the stated requirement.
    for method in METHODS[1:]:
        np.testing.assert_allclose(tips[method], tips[METHODS[0]], atol=1e-9, rtol=0)


@pytest.mark.slow
def test_the_expanded_ipopt_rootfinder_reaches_the_root_of_the_one_over_the_residual_call():
    """``ipopt_rootfinder_options``: the NLP expanded to SX and no ``nlp_grad`` only make the build cheaper. From
    straight to a 90-degree bend (unlocked) and to the seed's case 1 second step (locks {0, 8}, its locked
    lengths), IPOPT takes as many iterations as the rootfinder without them (MX derivatives over a call of the
    residual) and reaches the same root to rounding. Both with CasADi's exact Hessian (the back-end's zero one:
    the next tests). Slow (four IPOPT builds, two of them the old 4 s kind)."""
    shipped = ipopt_rootfinder_options(1e-10, 100)
    plain = dict(shipped, nlpsol_options={key: value for key, value in shipped["nlpsol_options"].items()
                                          if key not in ("expand", "no_nlp_grad", "calc_lam_p")})
    second = case1("internal_moment").steps[1]
    cases = [(problem("internal_moment", ()), None), (step_problem(second), second)]
    for prob, step in cases:
        p = _bend_parameters(prob) if step is None else step_parameters(prob, step)
        runs = []
        for options in (shipped, plain):
            solver = ca.rootfinder("ipopt_residual", "nlpsol", prob.residual, options)
            x = solver(np.zeros(prob.n_x), p).full().ravel()
            runs.append((x, solver.stats()["nlpsol"]["iter_count"]))
        (x_shipped, n_shipped), (x_plain, n_plain) = runs
        assert n_shipped == n_plain > 1
        # SX and MX derivatives round differently: the same root to rounding (1e-13 in x, 1e-15 m measured)
        np.testing.assert_allclose(x_shipped, x_plain, rtol=0, atol=1e-11)
        positions = [prob.frames(x)[:, :3, 3] for x in (x_shipped, x_plain)]
        np.testing.assert_allclose(positions[0], positions[1], rtol=0, atol=1e-13)
        assert residual_norm(prob, x_shipped, p) < 1e-10


def _zero_and_exact_hessian_roots(prob, p):
    """IPOPT's root of ``prob`` at ``p`` from straight, with the back-end's zero Hessian and with CasADi's exact
    one (otherwise the same options): ``[(x, iterations, return status)] * 2``."""
    runs = []
    for hessian in (root_hessian_function(prob.residual), None):
        solver = ca.rootfinder("ipopt_residual", "nlpsol", prob.residual, ipopt_rootfinder_options(1e-10, 100, hessian))
        x = solver(np.zeros(prob.n_x), p).full().ravel()
        stats = solver.stats()["nlpsol"]
        runs.append((x, stats["iter_count"], stats["return_status"]))
    return runs


def test_the_ipopt_rootfinder_zero_hessian_has_the_exact_pattern_and_gives_its_iterates_bit_for_bit():
    """``root_hessian_function``: zeros in the sparsity of the exact Hessian of ``lam' r`` (as CasADi builds it),
    and IPOPT from straight to a 90-degree bend takes the same iterations to the same root, bit for bit, as with
    the exact Hessian (its multipliers stay zero, so the exact Hessian is zero at every iterate)."""
    prob = problem("internal_moment", ())
    p = _bend_parameters(prob)
    zero = root_hessian_function(prob.residual)
    x, pp, lam = ca.SX.sym("x", prob.n_x), ca.SX.sym("p", len(p)), ca.SX.sym("lam", prob.n_x)
    exact = ca.triu(ca.hessian(ca.dot(lam, prob.residual(x, pp)), x)[0])
    values = zero(np.ones(prob.n_x), p, 1.0, np.ones(prob.n_x))
    assert values.sparsity() == exact.sparsity() and values.nnz() > prob.n_x
    assert np.all(values.nonzeros() == np.zeros(values.nnz()))
    (x_zero, n_zero, status_zero), (x_exact, n_exact, status_exact) = _zero_and_exact_hessian_roots(prob, p)
    assert status_zero == status_exact == "Solve_Succeeded" and n_zero == n_exact > 1
    assert np.array_equal(x_zero, x_exact)
    assert residual_norm(prob, x_zero, p) < 1e-10


def test_the_ipopt_back_end_solves_on_the_structured_jacobian_with_the_iterations_of_casadi_s_own_derivatives():
    """The ``ipopt`` back-end hands IPOPT and the rootfinder the core's ``residual_jacobian`` (no Jacobian graph of
    their own) and the zero Hessian: from straight to a 90-degree bend it takes as many iterations as IPOPT with
    CasADi's derivatives of the expanded residual, to the same root to rounding (the two Jacobians round
    differently: 2.7e-13 in x at most over 64 solves of the robustness sweep)."""
    prob = problem("internal_moment", ())
    p = _bend_parameters(prob)
    backend = SolverChain(SolverOptions(method="ipopt", fallback=())).backends[0]
    solver = backend.solver_for(prob)
    assert solver.get_function("jac_g_x").name() == prob.residual_jacobian.name()
    x_shipped, attempt = backend.attempt(prob, np.zeros(prob.n_x), p)
    plain = ca.rootfinder("ipopt_residual", "nlpsol", prob.residual, ipopt_rootfinder_options(1e-10, 100))
    x_plain = plain(np.zeros(prob.n_x), p).full().ravel()
    assert attempt.success and attempt.iterations == plain.stats()["nlpsol"]["iter_count"] > 1
    np.testing.assert_allclose(x_shipped, x_plain, rtol=0, atol=1e-11)
    assert residual_norm(prob, x_shipped, p) < 1e-10


@pytest.mark.slow
def test_the_ipopt_rootfinder_zero_hessian_gives_the_exact_hessian_iterates_on_a_locked_step():
    """The same for the seed's case 1 second step (locks {0, 8}, its locked lengths). Slow (an exact-Hessian
    build of a locked core, about 1.3 s)."""
    second = case1("internal_moment").steps[1]
    prob = step_problem(second)
    p = step_parameters(prob, second)
    (x_zero, n_zero, status_zero), (x_exact, n_exact, status_exact) = _zero_and_exact_hessian_roots(prob, p)
    assert status_zero == status_exact == "Solve_Succeeded" and n_zero == n_exact > 1
    assert np.array_equal(x_zero, x_exact)
    assert residual_norm(prob, x_zero, p) < 1e-10


def test_a_chain_primary_with_fewer_iterations_is_made_once_per_cap():
    """``SolverChain.primary(cap)``: the chain's own primary for no cap or one at least its own; below it a
    back-end of that cap, the same object on every call, and for the stateful chord one of this chain's own."""
    for method in ("newton", "chord"):
        one, other = SolverChain(SolverOptions(method=method)), SolverChain(SolverOptions(method=method))
        assert one.primary() is one.primary(100) is one.primary(500) is one.backends[0]
        capped = one.primary(30)
        assert capped.name == method and capped.max_iterations == 30 and capped is one.primary(30)
        assert capped is not one.backends[0]
        assert (capped is other.primary(30)) == (method == "newton")  # chord: per chain (it carries state)


# ------------------------------------------------------------------------------ 15. failures are reported
@pytest.mark.parametrize("method", METHODS)
def test_iteration_limit_reports_failure(method):
    prob = problem("internal_moment", ())
    p = _bend_parameters(prob, factor=3.0)  # ~270 degrees: far from straight
    limited = SolverChain(SolverOptions(method=method, fallback=(), max_iterations=1))
    sol = limited.solve(prob, np.zeros(prob.n_x), p)
    assert sol.success is False
    assert sol.status != SolveStatus.CONVERGED
    assert sol.status in (SolveStatus.MAX_ITER, SolveStatus.NOT_CONVERGED)
    assert sol.residual_norm == residual_norm(prob, sol.x, p)
    assert sol.residual_norm > limited.tolerance
    assert "not converged" in sol.message
    with pytest.raises(ConvergenceError, match="not converged"):
        sol.raise_for_status()


@pytest.mark.parametrize("method", METHODS)
def test_nan_start_is_never_success(method):
    prob = problem("internal_moment", ())
    p = _bend_parameters(prob)
    sol = chain(method).solve(prob, np.full(prob.n_x, np.nan), p)
    assert sol.success is False
    assert sol.status == SolveStatus.NUMERICAL_ERROR
    assert not np.isfinite(sol.residual_norm)


def test_nan_start_whole_chain_is_never_success():
    prob = problem("internal_moment", ())
    p = _bend_parameters(prob)
    full = chain("newton", ("least_squares", "ipopt"))
    sol = full.solve(prob, np.full(prob.n_x, np.nan), p)
    assert sol.success is False
    assert [a.method for a in sol.attempts] == ["newton", "least_squares", "ipopt"]
    assert all(a.success is False for a in sol.attempts)
    assert sol.status == SolveStatus.NUMERICAL_ERROR


def test_nan_parameters_are_never_success():
    prob = problem("internal_moment", ())
    p = _bend_parameters(prob)
    p[prob.parameter_blocks.slices["tensions"]][0] = np.nan
    sol = chain("newton", ("least_squares", "ipopt")).solve(prob, np.zeros(prob.n_x), p)
    assert sol.success is False


def test_chain_reports_every_attempt():
    prob = problem("internal_moment", ())
    p = _bend_parameters(prob)
    short = SolverChain(SolverOptions(method="newton", fallback=("least_squares",), max_iterations=2))
    sol = short.solve(prob, np.zeros(prob.n_x), p, primary_only=True)
    assert not sol.success and len(sol.attempts) == 1
    # the full chain reports every attempt, in order
    sol = short.solve(prob, np.zeros(prob.n_x), p)
    assert [a.method for a in sol.attempts] == ["newton", "least_squares"]
    assert sol.iterations == sum(a.iterations for a in sol.attempts)


# ------------------------------------------------------------------------------ 16. options
def test_solver_options_reject_unknown_method():
    with pytest.raises(ValueError, match="method"):
        SolverOptions(method="gauss_seidel")
    with pytest.raises(ValueError, match="method"):
        SolverOptions(fallback=("newton", "bogus"))


@pytest.mark.parametrize("kwargs, message", [
    ({"tolerance": 0.0}, "tolerance must be > 0"), ({"tolerance": -1e-9}, "tolerance must be > 0"),
    ({"max_iterations": 0}, "max_iterations must be >= 1"), ({"compiled": "yes"}, "compiled must be"),
])
def test_solver_options_reject_bad_numbers(kwargs, message):
    with pytest.raises(ValueError, match=message):
        SolverOptions(**kwargs)


# ------------------------------------------------------------------------------ pseudo-transient continuation
def test_pseudo_transient_settles_in_the_stable_buckled_state_newton_keeps_the_unstable_root():
    """5 g disks buckle the upright robot under its own weight: the straight state is a root (Newton stays
    there) but unstable; the overdamped motion from a slightly bent start settles in the stable buckled one."""
    heavy = robot(disk_mass=5e-3)
    prob = problem("internal_moment", (), heavy)
    p = prob.parameters(tensions=np.zeros(3), gravity=np.array([0.0, 0.0, -9.81]))
    nudge = np.zeros(prob.n_x)
    nudge[0] = 1e-3  # kx of the first subsegment [1/m]
    upright = chain("newton").solve(prob, nudge, p)
    assert upright.success
    assert np.max(np.abs(upright.x)) < 1e-8  # back to straight
    assert not stability(prob, upright.x, p).stable
    settled = chain("pseudo_transient").solve(prob, nudge, p)
    assert settled.success, settled.message
    assert settled.residual_norm == residual_norm(prob, settled.x, p)
    assert stability(prob, settled.x, p).stable
    assert prob.frames(settled.x)[-1, 2, 3] < 0.9 * heavy.length  # it has sagged


def test_pseudo_transient_reports_failure_when_no_stable_equilibrium_exists():
    """Release-direction capstan friction: a tendon's tension grows along it as ``tau exp(mu theta(s))``, so
    the continuous-rod balance ``theta' = (r tau / EI) exp(mu theta)`` has a solution only while
    ``mu r tau L / EI < 1``, i.e. ``tau < 2 / (pi mu)`` times the 90-degree tension (1.59 at mu = 0.4). At twice
    it the motion coils without settling, and the back-end says so rather than returning a shape."""
    rough = robot(friction_coefficient=0.4)
    prob = problem("internal_moment", (), rough)
    tau = 2.0 * rough.ninety_degree_tension()
    p = prob.parameters(tensions=np.array([tau, 0.0, 0.0]), friction_direction=np.array([-1.0, 1.0, 1.0]))
    result = chain("pseudo_transient").solve(prob, np.zeros(prob.n_x), p)
    assert not result.success
    assert result.residual_norm > 1e-6
    assert result.residual_norm == residual_norm(prob, result.x, p)


def test_pseudo_transient_from_straight_reaches_a_locked_bent_step():
    """The seed's case 1, step 2 (locks {0, 8} holding the step-1 bend): from the straight shape, far off the
    locked-length constraints, the start is first moved onto them, then the motion settles where the
    continuation went."""
    step = case1("internal_moment").steps[-1]
    problem = step_problem(step)
    result = chain("pseudo_transient").solve(problem, np.zeros(problem.n_x), step_parameters(problem, step))
    assert result.success, result.message
    assert problem.scaled_norm(result.x - step.x) < 1e-8


def test_a_chord_runner_gives_the_same_answer_whatever_other_runners_solved_before():
    """The chord back-end keeps its Jacobian from call to call. Every chain (every runner) has its own, so a
    runner's results do not depend on what other runners in the process solved before: here a case-1 run, then a
    case-3 run on the same cores, then case 1 again in a new runner, bit for bit the first."""
    from helpers import GRAVITY, TAU1, TAU2, TAU3
    from tdcr_nlp.analysis.sequence import SequenceRunner
    from tdcr_nlp.loading import Environment, Step
    from tdcr_nlp.model.problem import ModelOptions

    chord = SolverOptions(method="chord")
    case_1 = (Step((0,), TAU1), Step((0, 8), TAU2))
    case_3 = (Step((0,), TAU2), Step((0, 8), TAU3))
    env = Environment(GRAVITY)
    first = SequenceRunner(robot(), ModelOptions(), chord).run(case_1, env)
    SequenceRunner(robot(), ModelOptions(), chord).run(case_3, env)
    again = SequenceRunner(robot(), ModelOptions(), chord).run(case_1, env)
    for a, b in zip(first.steps, again.steps, strict=True):
        assert a.success and b.success
        np.testing.assert_array_equal(a.x, b.x)
        assert a.iterations == b.iterations
