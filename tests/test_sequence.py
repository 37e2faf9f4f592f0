"""Tests of the sequence runner (docs/model.md sections 6-8): the seed's cases, full locking, stability,
locked-length bookkeeping, release, reported iterations and times.

Sequences are cached for the session in ``helpers.sequence`` (the problems they build are shared with the
other test modules through ``build_statics_problem``'s cache).
"""

from __future__ import annotations

from functools import partial

import numpy as np
import pytest

from helpers import (
    FORMULATIONS,
    GRAVITY,
    NO_GRAVITY,
    TAU1,
    TAU2,
    case1,
    case3,
    robot,
    sequence,
)
from tdcr_nlp.analysis import continuation, sequence as sequence_module
from tdcr_nlp.analysis.robustness import total_bend_deg, equilibrium_census
from tdcr_nlp.analysis.sequence import SequenceRunner, next_locked_lengths, step_parameters, step_problem
from tdcr_nlp.loading import Environment, PointWrench, Step
from tdcr_nlp.model.problem import ModelOptions
from tdcr_nlp.errors import OptionsError
from tdcr_nlp.solve import backends
from tdcr_nlp.solve.backends import SolverOptions
from tdcr_nlp.solve.path import ContinuationOptions


def _all_steps(result):
    return (result.rest,) + result.steps


# ------------------------------------------------------------------------------ 7. case 1
@pytest.mark.parametrize("locking", FORMULATIONS)
def test_case1_converges_and_keeps_locked_lengths(locking):
    result = case1(locking)
    assert len(result.steps) == 2
    assert result.success
    for step in _all_steps(result):
        assert step.success, step.message
        assert step.residual_norm < 1e-10
    step1, step2 = result.steps
    assert step1.portions == () and step2.portions == ((0, 8),)
    rods = robot().rods
    directions = np.column_stack([np.cos(rods.angles), np.sin(rods.angles)])  # (n_b, 2)
    diff = step2.rod_lengths - step2.locked_lengths  # (1, n_b) [m]
    # ell* is the rod length of step 1's shape, the shape in which the lock engaged (docs/model.md section 7)
    sub = step_problem(step1).rod_lengths_per_subsegment(step1.x)
    np.testing.assert_allclose(step2.locked_lengths[0], sub[0:8].sum(axis=0), rtol=1e-15)
    if locking == "internal_moment":
        # The two constraints are residual rows scaled by 1/L: |r| < 1e-10 means < 2.4e-11 m, well inside 1e-9 m.
        np.testing.assert_allclose(diff @ directions, 0.0, atol=1e-9)
        assert np.all(step2.rod_forces == 0.0)
        assert np.any(np.abs(step2.internal_moments) > 1e-4)  # the lock really carries a moment [N m]
    else:
        # Rod strains are of order tension / (E A_b) ~ 2.5 N / 1e4 N ~ 2e-4; 1e-3 bounds them with margin.
        strain = np.abs(diff) / step2.locked_lengths
        assert np.all(strain < 1e-3), strain
        forces = step2.rod_forces
        rob = robot()
        expected = rob.youngs_modulus * rob.rods.area * diff / step2.locked_lengths
        np.testing.assert_allclose(forces, expected, rtol=1e-6, atol=1e-9)
        assert np.max(np.abs(forces)) > 0.1  # the rods really carry force [N]
        assert step2.internal_moments.size == 0
    # the lock changes the outcome: step 2 differs from the unlocked solution under tau2
    assert np.linalg.norm(step2.tip_position - step1.tip_position) > 0.01


def test_case1_tip_difference_between_formulations():
    tips = {locking: case1(locking).steps[-1].tip_position for locking in FORMULATIONS}
    difference = np.linalg.norm(tips["internal_moment"] - tips["rod_axial"])
    print(f"\ncase 1 (gravity): tip internal_moment {tips['internal_moment']}, rod_axial {tips['rod_axial']}, "
          f"difference {1e3 * difference:.3f} mm")
    # the same unlocked step 1 in both
    np.testing.assert_allclose(case1("internal_moment").steps[0].disk_frames,
                               case1("rod_axial").steps[0].disk_frames, atol=1e-12)
    # Different models (docs/model.md section 6: 1.6-11 mm at the tip in the paper's 3D cases)
    assert 0.0 < difference < 0.020


# ------------------------------------------------------------------------------ 8. everything locked
@pytest.mark.parametrize("locking", FORMULATIONS)
def test_fully_locked_robot_stays_nearly_straight(locking):
    tau = robot().ninety_degree_tension()
    result = sequence((Step((0, 16), (tau, 0.0, 0.0)),), locking, NO_GRAVITY)
    assert result.success, result.final.message
    tip = result.final.tip_position
    # internal_moment holds the straight rod lengths' bending combinations exactly (tip ~1e-17 m off);
    # rod_axial lets the rods strain by ~tau/(E A_b) (measured 0.74 mm at the tip): 1 mm bounds both.
    np.testing.assert_allclose(tip, [0.0, 0.0, robot().length], atol=1e-3)
    if locking == "internal_moment":
        # Exactly straight: at the straight shape the tendon (ending at disk n) loads every subsegment with
        # the same moment (0, r tau, 0) about its proximal disk (pass-through disks carry only the in-plane
        # part, zero when straight), which one constant M_int = (0, r tau) balances with the rod lengths
        # unchanged. So tip error ~ rounding (1e-12 m) and M_int = (0, r tau) to the solver tolerance.
        np.testing.assert_allclose(tip, [0.0, 0.0, robot().length], atol=1e-12)
        moment = result.final.internal_moments[0]
        r_tau = robot().tendons[0].radius * tau
        np.testing.assert_allclose(moment, [0.0, r_tau], rtol=0, atol=1e-9 * r_tau)
    else:
        assert result.final.tip_position[0] > 1e-5  # the rods' compliance lets it bend a little
    # the same tension unlocked bends the robot by ~90 degrees (the lock, not the load, keeps it straight)
    unlocked = sequence((Step((0,), (tau, 0.0, 0.0)),), locking, NO_GRAVITY)
    assert unlocked.final.tip_position[0] > 0.1


# ------------------------------------------------------------------------------ 9. stability
def test_heavy_disks_upright_are_unstable_light_disks_stable():
    heavy = robot(disk_mass=5e-3)
    heavy_rest = sequence((), "internal_moment", GRAVITY, heavy).rest
    light_rest = sequence((), "internal_moment", GRAVITY).rest
    for rest in (heavy_rest, light_rest):
        assert rest.success, rest.message
        # the upright straight state is an equilibrium either way (gravity along the backbone)
        np.testing.assert_allclose(rest.tip_position, [0.0, 0.0, robot().length], atol=1e-12)
    # 16 x 5 g (plus lock mechanisms) is ~5x the Euler load of the self-weight column (7.84 EI/L^2 ~ 0.15 N)
    assert not heavy_rest.stability.stable
    assert heavy_rest.stability.min_real_eigenvalue < 0
    # 16 x 0.2 g + 4 x 1 g ~ 0.07 N: below the buckling load
    assert light_rest.stability.stable
    assert light_rest.stability.min_real_eigenvalue > 0


def test_bent_locked_steps_report_stable():
    for locking in FORMULATIONS:
        for step in case1(locking).steps:
            assert step.stability.stable
            assert step.stability.min_real_eigenvalue > 0


# ------------------------------------------------------------------------------ 10. locked lengths
RODS = 3


def _sub_lengths():
    """Per-subsegment rod lengths (n = 16, n_b = 3) [m], all different."""
    rng = np.random.default_rng(5)
    return 0.015 * (1 + 0.01 * rng.standard_normal((16, RODS)))


def test_next_locked_lengths_new_portion_takes_current_lengths():
    sub = _sub_lengths()
    out = next_locked_lengths((0,), {}, sub, ((0, 8),))
    np.testing.assert_allclose(out[(0, 8)], sub[0:8].sum(axis=0), rtol=1e-15)
    # a portion overlapping a span that was unlocked in step e-1 is new as well
    old = {(0, 8): np.array([0.1, 0.2, 0.3])}
    out = next_locked_lengths((0, 8), old, sub, ((4, 12),))
    np.testing.assert_allclose(out[(4, 12)], sub[4:12].sum(axis=0), rtol=1e-15)


def test_next_locked_lengths_split_is_proportional():
    sub = _sub_lengths()
    ell_star = np.array([0.2401, 0.2399, 0.2402])
    out = next_locked_lengths((0, 16), {(0, 16): ell_star}, sub, ((0, 4), (4, 16)))
    total = sub.sum(axis=0)
    np.testing.assert_allclose(out[(0, 4)], ell_star * sub[0:4].sum(axis=0) / total, rtol=1e-14)
    np.testing.assert_allclose(out[(4, 16)], ell_star * sub[4:16].sum(axis=0) / total, rtol=1e-14)
    np.testing.assert_allclose(out[(0, 4)] + out[(4, 16)], ell_star, rtol=1e-14)  # the rods did not change
    # an interior split with two new locks: three pieces, still summing to ell*
    out = next_locked_lengths((0, 16), {(0, 16): ell_star}, sub, ((0, 4), (4, 12), (12, 16)))
    np.testing.assert_allclose(out[(4, 12)], ell_star * sub[4:12].sum(axis=0) / total, rtol=1e-14)
    np.testing.assert_allclose(sum(out.values()), ell_star, rtol=1e-14)


def test_next_locked_lengths_merge_after_release_sums():
    sub = _sub_lengths()
    a = np.array([0.1201, 0.1199, 0.1200])
    b = np.array([0.1198, 0.1202, 0.1203])
    out = next_locked_lengths((0, 8, 16), {(0, 8): a, (8, 16): b}, sub, ((0, 16),))
    np.testing.assert_allclose(out[(0, 16)], a + b, rtol=1e-15)


def test_next_locked_lengths_unchanged_portion_keeps_its_lengths():
    sub = _sub_lengths()
    a = np.array([0.1201, 0.1199, 0.1200])
    b = np.array([0.1198, 0.1202, 0.1203])
    out = next_locked_lengths((0, 8), {(0, 8): a}, sub, ((0, 8),))
    np.testing.assert_array_equal(out[(0, 8)], a)  # not the current lengths
    # one portion kept, one new beside it
    out = next_locked_lengths((0, 8), {(0, 8): a}, sub, ((0, 8), (8, 16)))
    np.testing.assert_array_equal(out[(0, 8)], a)
    np.testing.assert_allclose(out[(8, 16)], sub[8:16].sum(axis=0), rtol=1e-15)
    # releasing the middle lock of two portions but keeping the outer ones engaged again elsewhere
    out = next_locked_lengths((0, 8, 16), {(0, 8): a, (8, 16): b}, sub, ((8, 16),))
    np.testing.assert_array_equal(out[(8, 16)], b)


def test_sequence_split_keeps_total_locked_length():
    """End to end: locking {0, 16}, then adding 8 splits ell* of (0, 16) without changing its sum."""
    tau = robot().ninety_degree_tension()
    steps = (Step((0,), (0.5 * tau, 0.0, 0.0)), Step((0, 16), (0.5 * tau, 0.2, 0.0)),
             Step((0, 8, 16), (0.2, 0.5 * tau, 0.0)))
    result = sequence(steps, "internal_moment", NO_GRAVITY)
    assert result.success, result.final.message
    s2, s3 = result.steps[1], result.steps[2]
    np.testing.assert_allclose(s3.locked_lengths.sum(axis=0), s2.locked_lengths[0], rtol=1e-14)


# ------------------------------------------------------------------------------ 11. release
@pytest.mark.parametrize("gravity", [NO_GRAVITY, GRAVITY], ids=["no_gravity", "gravity"])
@pytest.mark.parametrize("locking", FORMULATIONS)
def test_release_returns_to_unlocked_shape(locking, gravity):
    steps = (Step((0,), TAU1), Step((0, 8), TAU2), Step((0,), TAU1))
    result = sequence(steps, locking, gravity)
    assert result.success, [s.message for s in result.steps]
    first, locked, released = result.steps
    assert released.portions == ()
    assert np.linalg.norm(locked.tip_position - first.tip_position) > 0.01
    # both solved to |r| < 1e-10 (typically 1e-14) on the same unlocked, stable problem: 1e-8 m / 1e-8
    np.testing.assert_allclose(released.disk_frames[:, :3, 3], first.disk_frames[:, :3, 3], atol=1e-8, rtol=0)
    np.testing.assert_allclose(released.disk_frames[:, :3, :3], first.disk_frames[:, :3, :3], atol=1e-8, rtol=0)


# ------------------------------------------------------------------------------ 12. case 3
@pytest.mark.parametrize("locking", FORMULATIONS)
def test_case3_converges(locking):
    result = case3(locking)
    assert len(result.steps) == 3
    for step in _all_steps(result):
        assert step.success, step.message
        assert step.residual_norm < 1e-10
    assert [s.portions for s in result.steps] == [(), ((0, 4),), ((0, 4), (4, 12))]
    s2, s3 = result.steps[1], result.steps[2]
    # (0, 4) stays engaged from step 2 to 3 and keeps its ell*; (4, 12) is new and takes step 2's lengths
    np.testing.assert_array_equal(s3.locked_lengths[0], s2.locked_lengths[0])
    sub = step_problem(s2).rod_lengths_per_subsegment(s2.x)
    np.testing.assert_allclose(s3.locked_lengths[1], sub[4:12].sum(axis=0), rtol=1e-15)
    if locking == "internal_moment":
        rods = robot().rods
        directions = np.column_stack([np.cos(rods.angles), np.sin(rods.angles)])
        np.testing.assert_allclose((s3.rod_lengths - s3.locked_lengths) @ directions, 0.0, atol=1e-9)


@pytest.mark.parametrize("locking", FORMULATIONS)
def test_case2_distal_lock_converges(locking):
    """The seed's case 2 (configs/paper_case2.yaml): locks at {8, 16}: ({16}, tau1), ({8, 16}, tau2); one lock
    alone locks nothing."""
    result = sequence((Step((16,), TAU1), Step((8, 16), TAU2)), locking, GRAVITY)
    for step in _all_steps(result):
        assert step.success, step.message
        assert step.residual_norm < 1e-10
    s1, s2 = result.steps
    assert s1.portions == () and s2.portions == ((8, 16),)
    # {16} alone locks nothing: step 1 is case 1's unlocked step 1
    np.testing.assert_allclose(s1.disk_frames, case1(locking).steps[0].disk_frames, atol=1e-12)
    sub = step_problem(s1).rod_lengths_per_subsegment(s1.x)
    np.testing.assert_allclose(s2.locked_lengths[0], sub[8:16].sum(axis=0), rtol=1e-15)
    if locking == "internal_moment":
        rods = robot().rods
        directions = np.column_stack([np.cos(rods.angles), np.sin(rods.angles)])
        np.testing.assert_allclose((s2.rod_lengths - s2.locked_lengths) @ directions, 0.0, atol=1e-9)
    # the distal lock changes the outcome relative to the proximal lock of case 1
    assert np.linalg.norm(s2.tip_position - case1(locking).steps[1].tip_position) > 1e-3


# ------------------------------------------------------------------------------ 13. reported work
@pytest.mark.parametrize("locking", FORMULATIONS)
def test_iterations_and_times_are_reported(locking):
    result = case1(locking)
    assert result.build_time_s >= 0.0
    for step in _all_steps(result):
        # every one of these steps ran at least one corrector (rest: gravity growing from zero); a tangent
        # predictor that lands within the tolerance needs no iteration (the rest state's linear gravity load)
        assert isinstance(step.iterations, int) and step.iterations >= 0, step
        assert np.isfinite(step.solve_time_s) and step.solve_time_s > 0.0
        assert step.substeps >= 1
        assert step.method in ("newton", "least_squares", "ipopt")
    assert sum(step.iterations for step in result.steps) >= len(result.steps)  # the locked steps iterate


def test_runner_is_deterministic():
    """Two fresh runners give bit-identical shapes (no hidden state between runs)."""
    steps = (Step((0,), TAU1), Step((0, 8), TAU2))
    env = Environment(GRAVITY)
    a = SequenceRunner(robot(), ModelOptions()).run(steps, env)
    b = SequenceRunner(robot(), ModelOptions()).run(steps, env)
    for sa, sb in zip(_all_steps(a), _all_steps(b), strict=True):
        np.testing.assert_array_equal(sa.x, sb.x)
        assert sa.iterations == sb.iterations


# ------------------------------------------------------------------------------ 10. snap-through
@pytest.mark.parametrize("locking", FORMULATIONS)
def test_larger_accepted_substeps_land_on_the_small_substeps_equilibrium(locking):
    """The shipped acceptance rule (corrector move within ``corrector_ratio`` = 0.5 of the predicted step) takes
    the seed's case 2 in fewer substeps than a rule ten times stricter, and every step lands on the same
    equilibrium (the branch reached by continuous loading) with the same stability verdict."""
    steps = (Step((16,), TAU1), Step((8, 16), TAU2))
    env = Environment(GRAVITY)
    shipped = SequenceRunner(robot(), ModelOptions(locking=locking)).run(steps, env)
    strict = SequenceRunner(robot(), ModelOptions(locking=locking),
                            continuation=ContinuationOptions(corrector_ratio=0.05)).run(steps, env)
    assert ContinuationOptions().corrector_ratio == 0.5
    for a, b in zip(_all_steps(shipped), _all_steps(strict), strict=True):
        assert a.success and b.success, (a.message, b.message)
        assert a.stability.stable == b.stability.stable
        np.testing.assert_allclose(a.disk_frames[:, :3, 3], b.disk_frames[:, :3, 3], rtol=0.0, atol=1e-9)
    assert sum(s.substeps for s in shipped.steps) < sum(s.substeps for s in strict.steps)


def test_a_corrector_runs_the_configured_method_with_at_most_corrector_iterations(monkeypatch):
    """``ContinuationOptions.corrector_iterations`` (30, below the solver's 100) caps the configured method in a
    corrector: the seed's case 2 needs Newton correctors, and they run with that cap. With a cap of 1 they all
    fail, the substeps halve instead, and every step lands on the same equilibrium."""
    attempts = []
    attempt = backends._Backend.attempt

    def spy(self, problem, x0, p):
        x, report = attempt(self, problem, x0, p)
        attempts.append((self.name, self.max_iterations, report.success))
        return x, report

    monkeypatch.setattr(backends._Backend, "attempt", spy)
    steps = (Step((16,), TAU1), Step((8, 16), TAU2))
    env = Environment(GRAVITY)
    results = {}
    for cap in (ContinuationOptions().corrector_iterations, 1):
        attempts.clear()
        results[cap] = SequenceRunner(robot(), ModelOptions(),
                                      continuation=ContinuationOptions(corrector_iterations=cap)).run(steps, env)
        assert attempts and {name for name, _, _ in attempts} == {"newton"}
        assert {limit for _, limit, _ in attempts} == {cap}
        assert any(ok for _, _, ok in attempts) == (cap > 1)
    assert ContinuationOptions().corrector_iterations == 30 < SolverOptions().max_iterations
    with pytest.raises(OptionsError, match="corrector_iterations must be >= 1; got 0"):
        ContinuationOptions(corrector_iterations=0)
    shipped, capped = results[30], results[1]
    for a, b in zip(_all_steps(shipped), _all_steps(capped), strict=True):
        assert a.success and b.success, (a.message, b.message)
        np.testing.assert_allclose(a.disk_frames, b.disk_frames, rtol=0, atol=1e-9)
    assert sum(s.substeps for s in capped.steps) > sum(s.substeps for s in shipped.steps)


def test_release_that_folds_snaps_to_the_stable_unlocked_equilibrium():
    """Robustness scene 791 (frictionless): three locks hold a high-tension shape; releasing them all folds the
    fade within its first 2 %, and the robot snaps to the stable equilibrium its overdamped motion settles in."""
    load = (PointWrench(16, force=(-0.01928, 0.00084, -0.01727)),)
    steps = (
        Step((), (0.7929, 0.0, 0.0)),
        Step((0, 8, 16), (0.6973, 2.9029, 2.2961), loads=load),
        Step((), (0.0, 0.0, 1.1033)),
    )
    result = sequence(steps, "internal_moment", GRAVITY)
    assert result.success, result.final.message
    released = result.steps[-1]
    assert "snap-through while the layout change faded" in released.message
    assert released.snap_through_at is not None and released.snap_through_at < 0.05
    assert released.residual_norm < 1e-10
    assert released.stability.stable
    # it did move: the snap carries the tip far from where the locks held it
    assert np.linalg.norm(released.tip_position - result.steps[-2].tip_position) > 0.02


def test_stop_before_snap_ends_a_stalled_path_where_it_stalls_without_a_snap(monkeypatch):
    """The same fold with a ``stop_before_snap`` hook that says stop (as the stick-slip active set does where
    the hole modes change): the fade's path ends at the fold's last equilibrium, and no snap is tried (a runner of
    its own: the session-cached ``sequence`` would hand back the other test's result)."""
    asked: list[float] = []

    def stop(x: np.ndarray, lam: float, p: np.ndarray) -> bool:
        asked.append(lam)
        return True

    def no_snap(*args, **kwargs):
        raise AssertionError("a snap was tried")

    monkeypatch.setattr(sequence_module, "continue_along", partial(continuation.continue_along, stop_before_snap=stop))
    monkeypatch.setattr(continuation, "_snap", no_snap)
    load = (PointWrench(16, force=(-0.01928, 0.00084, -0.01727)),)
    steps = (
        Step((), (0.7929, 0.0, 0.0)),
        Step((0, 8, 16), (0.6973, 2.9029, 2.2961), loads=load),
        Step((), (0.0, 0.0, 1.1033)),
    )
    result = SequenceRunner(robot(), ModelOptions(locking="internal_moment")).run(steps, Environment(GRAVITY))
    assert asked and 0.0 < asked[0] < 0.05, asked  # first asked at the fold's last equilibrium
    released = result.steps[-1]
    assert "snap-through while the layout change faded" not in released.message


@pytest.mark.slow
def test_release_without_equilibrium_at_the_old_loads_settles_under_the_new_ones():
    """Robustness scene 26 (mu = 0.256): in step 2 tendon 2 drops from 3.18 N to 2.55 N (release direction) while
    locks hold the shape. Releasing every lock at those loads leaves no equilibrium (the release-direction
    capstan rule cannot hold 1.5 times the 90-degree tension at this friction), so the fade stops at a fold; the
    new loads pull tendons 1 and 2, and the robot settles in their stable equilibrium."""
    rough = robot(friction_coefficient=0.25601)
    steps = (
        Step((0, 8, 16), (0.0, 3.1783, 0.0)),
        Step((4, 12, 16), (0.0, 2.5505, 2.0746)),
        Step((), (1.9229, 2.6259, 0.0)),
    )
    result = sequence(steps, "internal_moment", NO_GRAVITY, rough)
    assert result.success, result.final.message
    final = result.final
    assert "no stable equilibrium beyond it at the old loads" in final.message
    assert final.snap_through_at is not None
    assert final.method == "pseudo_transient"
    assert final.residual_norm < 1e-10
    assert final.stability.stable
    # it is the stable equilibrium a multi-start search finds at the new loads
    final_problem = step_problem(final)
    census = equilibrium_census(final_problem, step_parameters(final_problem, final), bends_deg=(30, 90, 150, 270),
                                directions_deg=(0, 90, 180, 270))
    assert census.stable >= 1
    assert min(abs(b - total_bend_deg(final_problem, final.x)) for b in census.stable_bends_deg) < 1e-6
