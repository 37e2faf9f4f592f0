"""Batched equilibrium solves (tdcr_nlp.solve.batch): one mapped Newton call over many scenes of one problem
layout gives each scene what a single Newton solve gives it, judges each scene on its own re-evaluated
residual, and does not depend on the thread count."""

from __future__ import annotations

import numpy as np
import pytest

from helpers import case1, chain, problem, robot
from tdcr_nlp.analysis.sequence import step_parameters, step_problem
from tdcr_nlp.solve.backends import SolverOptions, residual_norm
from tdcr_nlp.solve.batch import BatchSolver, solve_batch

# tendon tensions [N] of four scenes of the unlocked seed robot, as multiples of its 90-degree tension
SCENE_FACTORS = ((0.3, 0.0, 0.0), (0.0, 0.8, 0.2), (1.0, 0.0, 0.5), (0.4, 0.4, 0.4))


def _scene_parameters(prob) -> np.ndarray:
    tau = robot().ninety_degree_tension()
    return np.array([prob.parameters(tensions=tau * np.array(f)) for f in SCENE_FACTORS])


def test_each_scene_gets_the_single_newton_solution():
    prob = problem("internal_moment", ())
    parameters = _scene_parameters(prob)
    batch = solve_batch(prob, np.zeros(prob.n_x), parameters)
    assert batch.x.shape == (len(SCENE_FACTORS), prob.n_x)
    assert batch.success.tolist() == [True] * len(SCENE_FACTORS)
    for x, norm, p in zip(batch.x, batch.residual_norm, parameters, strict=True):
        single = chain("newton").solve(prob, np.zeros(prob.n_x), p)
        assert single.success
        # the same rootfinder from the same start: the same root (a mapped call only batches the evaluations)
        assert prob.scaled_norm(x - single.x) < 1e-10
        assert norm == residual_norm(prob, x, p) <= 1e-10  # re-evaluated at the returned point
    # the scenes really differ (a batch that returned one scene's answer for all would fail above too)
    tips = np.array([prob.frames(x)[-1, :3, 3] for x in batch.x])
    assert min(np.linalg.norm(tips[i] - tips[j]) for i in range(4) for j in range(i)) > 1e-3


def test_a_failing_scene_is_reported_and_does_not_spoil_the_others():
    prob = problem("internal_moment", ())
    parameters = _scene_parameters(prob)
    parameters[1, prob.parameter_blocks.slices["tensions"].start] = np.nan
    short = SolverOptions(max_iterations=1)
    far = np.array([prob.parameters(tensions=np.array([3.0 * robot().ninety_degree_tension(), 0.0, 0.0]))])
    batch = solve_batch(prob, np.zeros(prob.n_x), parameters)
    assert batch.success.tolist() == [True, False, True, True]
    assert batch.residual_norm[1] == np.inf
    np.testing.assert_array_equal(batch.x[[0, 2, 3]], solve_batch(prob, np.zeros(prob.n_x), parameters[[0, 2, 3]]).x)
    # one Newton iteration from straight does not reach a 270-degree bend: not success, the residual says why
    limited = solve_batch(prob, np.zeros(prob.n_x), np.vstack([far, parameters[[0]]]), options=short)
    assert limited.success.tolist() == [False, False]
    assert np.all(limited.residual_norm > short.tolerance)
    for x, norm, p in zip(limited.x, limited.residual_norm, np.vstack([far, parameters[[0]]]), strict=True):
        assert norm == residual_norm(prob, x, p)
    # and the zero-tension scene, whose straight start is an exact root, succeeds even with one iteration
    rest = solve_batch(prob, np.zeros(prob.n_x), np.array([prob.parameters(tensions=np.zeros(3))]), options=short)
    assert rest.success.tolist() == [True] and rest.residual_norm[0] == 0.0


@pytest.mark.parametrize("threads", [1, 3])
def test_the_thread_count_and_the_batch_size_do_not_change_the_answers(threads):
    prob = problem("internal_moment", ())
    parameters = _scene_parameters(prob)
    reference = BatchSolver(threads=2).solve(prob, np.zeros(prob.n_x), parameters)
    solver = BatchSolver(threads=threads)
    np.testing.assert_array_equal(solver.solve(prob, np.zeros(prob.n_x), parameters).x, reference.x)
    # the same solver with another batch size (a mapped Function per size) and one start per scene
    starts = np.zeros((2, prob.n_x))
    np.testing.assert_array_equal(solver.solve(prob, starts, parameters[2:]).x, reference.x[2:])


def test_a_locked_layout_with_per_scene_locked_lengths_and_starts():
    """Scenes of a locked problem differ in their locked lengths too; each row starts from its own ``x0``."""
    step = case1("internal_moment").steps[1]  # locks {0, 8} holding step 1's bend, gravity
    prob = step_problem(step)
    p = step_parameters(prob, step)
    lengths = prob.parameter_blocks.slices["locked_lengths"]
    shorter = p.copy()
    shorter[lengths] *= 1.0 - 1e-3
    batch = solve_batch(prob, np.array([step.x, step.x]), np.array([p, shorter]))
    assert batch.success.tolist() == [True, True]
    assert prob.scaled_norm(batch.x[0] - step.x) < 1e-8  # the runner's answer for the unchanged scene
    single = chain("newton").solve(prob, step.x, shorter)
    assert single.success and prob.scaled_norm(batch.x[1] - single.x) < 1e-10
    assert prob.scaled_norm(batch.x[1] - batch.x[0]) > 1e-4  # the shorter locked rods changed the shape
