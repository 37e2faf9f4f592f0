"""Results are plain data, problems meet one interface, solver caches follow their cores (issue 12).

* A :class:`StepResult` holds numbers, arrays and plain frozen descriptions only (no CasADi object, no
  problem), survives a pickle round trip unchanged, and whoever needs the model again rebuilds the step's
  problem and parameter vector from it (:func:`step_problem`, :func:`step_parameters`), exactly.
* The PCC and the Cosserat problems both satisfy :class:`tdcr_nlp.solve.protocol.Problem`, and the
  back-ends solve either through it.
* Solver objects are kept per symbolic core while it lives (weak keys), never by ``id()``.
"""

from __future__ import annotations

import dataclasses
import gc
import pickle

import casadi as ca
import numpy as np
import pytest

from helpers import GRAVITY, TAU1, case1, case3, robot
from tdcr_nlp.analysis.sequence import StepResult, step_parameters, step_problem
from tdcr_nlp.model.cosserat import CosseratOptions, build_cosserat_problem
from tdcr_nlp.model.problem import ModelOptions, StaticsCore, StaticsProblem, build_statics_problem
from tdcr_nlp.robot import seed_robot
from tdcr_nlp.solve.backends import ChordNewtonSolver, LeastSquaresSolver, NewtonSolver
from tdcr_nlp.solve.cosserat import CosseratSolution, cosserat_two_step, solution_parameters, solution_problem
from tdcr_nlp.solve.protocol import Problem

PLAIN = (bool, int, float, str, type(None), np.ndarray, np.integer, np.floating, np.bool_)


def _plain_values(value, path: str):
    """Every leaf of ``value`` with its path; dataclasses, tuples, lists and dicts are walked."""
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        for item in dataclasses.fields(value):
            yield from _plain_values(getattr(value, item.name), f"{path}.{item.name}")
    elif isinstance(value, (tuple, list)):
        for index, item in enumerate(value):
            yield from _plain_values(item, f"{path}[{index}]")
    elif isinstance(value, dict):
        for key, item in value.items():
            yield from _plain_values(item, f"{path}[{key!r}]")
    else:
        yield path, value


def assert_plain_and_pickles_unchanged(value, name: str) -> None:
    """Every field of ``value`` (recursively) is plain data, no CasADi object or problem, and a pickled copy
    holds the same values."""
    for path, item in _plain_values(value, name):
        assert isinstance(item, PLAIN), f"{path} is a {type(item).__name__}, not plain data"
        assert not isinstance(item, (ca.Function, ca.DM, ca.SX, ca.MX, StaticsProblem, StaticsCore))
    copy = pickle.loads(pickle.dumps(value))
    for (path, a), (_, b) in zip(_plain_values(value, name), _plain_values(copy, name), strict=True):
        if isinstance(a, np.ndarray):
            np.testing.assert_array_equal(a, b, err_msg=path)
        else:
            assert a == b, path


@pytest.mark.parametrize("locking", ["internal_moment", "rod_axial"])
def test_a_step_result_is_plain_data_that_pickles_unchanged(locking):
    result = case3(locking)
    for step in (result.rest, *result.steps):
        assert_plain_and_pickles_unchanged(step, "step")
    assert {f.name for f in dataclasses.fields(StepResult)}.isdisjoint({"problem", "parameters"})


@pytest.mark.parametrize("locking", ["internal_moment", "rod_axial"])
def test_the_problem_and_parameters_rebuilt_from_a_step_reproduce_its_equilibrium(locking):
    """The residual at the step's point, in the rebuilt problem with the rebuilt parameters, is the one the
    step reports (bit for bit), and its frames are the step's frames."""
    for step in case1(locking).steps:
        problem = step_problem(step)
        p = step_parameters(problem, step)
        assert problem.layout == step.locked and problem.options == step.model
        residual = problem.residual(step.x, p).full().ravel()
        assert float(np.max(np.abs(residual))) == step.residual_norm
        np.testing.assert_array_equal(p, step.linearization.p)
        np.testing.assert_allclose(problem.frames(step.x), step.disk_frames, atol=1e-15)


def test_a_changed_load_in_the_step_changes_the_rebuilt_parameters():
    """The parameters come from the step's own loads: a step with another tension is no longer in equilibrium."""
    step = case1("internal_moment").steps[0]
    problem = step_problem(step)
    moved = dataclasses.replace(step, tensions=step.tensions * 1.1)
    residual = problem.residual(step.x, step_parameters(problem, moved)).full()
    assert np.max(np.abs(residual)) > 1e-6


def test_a_cosserat_solution_is_plain_data_whose_problem_and_parameters_rebuild_its_equilibrium():
    """The Cosserat results are plain, frozen data too (no problem, no parameter vector): they pickle unchanged,
    and the problem and parameters rebuilt from their description give back the reported residual, bit for bit."""
    options = CosseratOptions(intervals_per_subsegment=2)
    wrenches = np.zeros((4, 6))
    wrenches[-1, :3] = (0.0, 0.01, 0.0)
    solutions = cosserat_two_step(seed_robot(n_disks=4, lock_disks=(0, 2, 4)), (0.6, 0.0, 0.0), (0.3, 0.5, 0.0),
                                  (0, 2), wrenches=wrenches, gravity=GRAVITY, options=options)
    assert {f.name for f in dataclasses.fields(CosseratSolution)}.isdisjoint({"problem", "parameters"})
    for solution in solutions:
        assert solution.success, solution.message
        assert_plain_and_pickles_unchanged(solution, "solution")
        problem = solution_problem(solution)
        assert problem.layout == (() if solution.locked is None else solution.locked.layout)
        p = solution_parameters(problem, solution)
        np.testing.assert_array_equal(problem.parameter_blocks.get(p, "wrenches"), wrenches.ravel())
        np.testing.assert_array_equal(problem.parameter_blocks.get(p, "gravity"), GRAVITY)
        assert float(np.max(np.abs(problem.residual(solution.x, p).full()))) == solution.residual_norm
        np.testing.assert_array_equal(problem.frames(solution.x), solution.disk_frames)
    moved = dataclasses.replace(solutions[1], tensions=solutions[1].tensions * 1.1)
    assert np.max(np.abs(problem.residual(moved.x, solution_parameters(problem, moved)).full())) > 1e-6


def _cosserat_problem():
    return build_cosserat_problem(seed_robot(n_disks=4, lock_disks=(0, 2, 4)),
                                  CosseratOptions(intervals_per_subsegment=2))


def test_both_models_satisfy_the_problem_protocol():
    pcc = build_statics_problem(robot(), ModelOptions(), (0, 8))
    cosserat = _cosserat_problem()
    for problem in (pcc, cosserat):
        assert isinstance(problem, Problem)
        assert problem.x_scale.shape == (problem.n_x,)
        assert problem.pseudo_time_matrix().shape == (problem.n_x, problem.n_x)
    assert cosserat.stiffness(cosserat.straight_state(), cosserat.parameters(tensions=np.zeros(3))) is None
    x = np.zeros(pcc.n_x)
    assert pcc.stiffness(x, pcc.parameters(tensions=np.zeros(3))).shape[0] > 0
    assert not isinstance(object(), Problem)


@pytest.mark.parametrize("backend", [NewtonSolver, LeastSquaresSolver, ChordNewtonSolver])
def test_every_backend_solves_the_cosserat_problem_through_the_protocol(backend):
    """A small tendon load on the 4-disk Cosserat rod, from the straight state: each back-end converges to the
    same equilibrium (the problem offers only the protocol's members)."""
    problem = _cosserat_problem()
    p = problem.parameters(tensions=np.array([0.3, 0.0, 0.0]))
    x, attempt = backend(1e-10, 100).attempt(problem, problem.straight_state(), p)
    assert attempt.success, attempt.message
    reference, _ = NewtonSolver(1e-10, 100).attempt(problem, problem.straight_state(), p)
    assert problem.scaled_norm(x - reference) < 1e-8
    assert problem.scaled_norm(x - problem.straight_state()) > 1e-3  # it did bend


def test_solver_objects_live_as_long_as_their_core():
    """The back-end keeps its CasADi solver per core object (a weak key): a collected core takes its entry
    with it, so a later core at the same address can never receive another model's solver."""
    newton = NewtonSolver(1e-10, 50)
    problem = _cosserat_problem()
    x, attempt = newton.attempt(problem, problem.straight_state(), problem.parameters(tensions=np.zeros(3)))
    assert attempt.success and len(newton._cache) == 1
    core = problem.core
    assert core in newton._cache
    # a second view of the same core shares the solver
    newton.attempt(dataclasses.replace(problem), x, problem.parameters(tensions=np.zeros(3)))
    assert len(newton._cache) == 1
    fresh = type(core)(**{f.name: getattr(core, f.name) for f in dataclasses.fields(core)})
    newton.attempt(dataclasses.replace(problem, core=fresh), x, problem.parameters(tensions=np.zeros(3)))
    assert len(newton._cache) == 2
    del fresh
    gc.collect()
    assert len(newton._cache) == 1


def test_gravity_and_tip_load_parameters_follow_the_step():
    """A step under gravity: its rebuilt parameters carry gravity (what compliance and figures need)."""
    step = case1("internal_moment", GRAVITY).steps[0]
    problem = step_problem(step)
    np.testing.assert_array_equal(problem.parameter_blocks.get(step_parameters(problem, step), "gravity"), GRAVITY)
    np.testing.assert_array_equal(problem.parameter_blocks.get(step_parameters(problem, step), "tensions"), TAU1)
