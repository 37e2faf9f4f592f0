"""The speed-accuracy study's parts (tdcr_nlp.analysis.speed_accuracy): its Cosserat reference run through a
sequence with the locked-length bookkeeping (tdcr_nlp.solve.cosserat.cosserat_sequence), the study's rows
(errors against the reference, which models run with which solvers, progress), the Pareto front and the
default variants.

A four-disk robot and a coarse RK4 grid keep the Cosserat builds to about a second each.
"""

from __future__ import annotations

import numpy as np
import pytest

from tdcr_nlp.analysis.sequence import run_sequence
from tdcr_nlp.analysis.speed_accuracy import Scene, Variant, default_variants, pareto_front, speed_accuracy_study
from tdcr_nlp.loading import Environment, Step
from tdcr_nlp.model.cosserat import CosseratOptions, build_cosserat_problem
from tdcr_nlp.model.problem import ModelOptions
from tdcr_nlp.robot import seed_robot
from tdcr_nlp.solve.backends import SolverOptions
from tdcr_nlp.solve.cosserat import cosserat_sequence, layout_change_wrenches, solution_problem, solve_cosserat

ROBOT = seed_robot(n_disks=4, lock_disks=(0, 2, 4))
TAU = ROBOT.ninety_degree_tension()
GRID = CosseratOptions(intervals_per_subsegment=2)
GRAVITY = Environment((0.0, 0.0, -9.81))
# bend, lock the proximal half and pull another tendon, lock the distal half too and pull a third
THREE_STEPS = (Step((0,), (0.8 * TAU, 0.0, 0.0)), Step((0, 2), (0.4 * TAU, 0.8 * TAU, 0.0)),
               Step((0, 2, 4), (0.4 * TAU, 0.4 * TAU, 0.8 * TAU)))


def _rod_strain_ok(solution) -> float:
    """Largest |ell - ell*| - |f| / (E A) over the locked rods: rod_axial rods stretch only elastically."""
    problem, locked = solution_problem(solution), solution.locked
    lengths = problem.portion_lengths(solution.x, locked.portions)
    elastic = solution.rod_forces / (ROBOT.youngs_modulus * ROBOT.rods.area) * locked.lengths
    return float(np.max(np.abs(lengths - locked.lengths - elastic)))


@pytest.fixture(scope="module")
def three_steps():
    return cosserat_sequence(ROBOT, THREE_STEPS, GRAVITY, GRID)


def test_cosserat_sequence_locks_each_portion_at_the_shape_it_had(three_steps):
    first, second, third = three_steps
    assert all(s.success for s in three_steps), [s.message for s in three_steps]
    # step 1 is the unlocked solve itself
    direct = solve_cosserat(ROBOT, THREE_STEPS[0].tensions, gravity=GRAVITY.gravity, options=GRID)
    np.testing.assert_allclose(first.disk_frames, direct.disk_frames, rtol=0, atol=1e-12)
    assert first.locked is None
    # step 2: portion (0, 2) locked at the lengths its rods had in step 1's shape
    assert second.locked.portions == ((0, 2),)
    np.testing.assert_allclose(second.locked.lengths, [first.rod_lengths[0:2].sum(axis=0)], rtol=0, atol=1e-15)
    # step 3: (0, 2) keeps step 2's locked lengths; (2, 4) is locked at its lengths in step 2's shape
    assert third.locked.portions == ((0, 2), (2, 4))
    np.testing.assert_allclose(third.locked.lengths[0], second.locked.lengths[0], rtol=0, atol=0)
    np.testing.assert_allclose(third.locked.lengths[1], second.rod_lengths[2:4].sum(axis=0), rtol=0, atol=1e-15)
    for step in (second, third):
        assert step.residual_norm <= GRID.tolerance
        assert _rod_strain_ok(step) < 1e-12
        assert np.max(np.abs(step.rod_forces)) > 1e-3  # the locked rods carry load
    # the locks matter: the same tensions on the unlocked robot give another shape
    free = solve_cosserat(ROBOT, THREE_STEPS[2].tensions, gravity=GRAVITY.gravity, options=GRID, x0=second.x)
    assert np.linalg.norm(free.tip_position - third.tip_position) > 1e-3


def test_cosserat_sequence_locked_from_the_start_keeps_the_straight_rod_lengths():
    steps = (Step((0, 2), (0.0, TAU, 0.0)), Step((0, 2), (0.0, TAU, 0.5 * TAU)))
    first, second = cosserat_sequence(ROBOT, steps, Environment(), GRID)
    assert first.success and second.success
    np.testing.assert_allclose(first.locked.lengths, [[2 * ROBOT.subsegment_length] * ROBOT.n_rods], rtol=1e-12)
    np.testing.assert_array_equal(second.locked.lengths, first.locked.lengths)  # the same lock, kept
    for step in (first, second):
        assert _rod_strain_ok(step) < 1e-12
    assert np.linalg.norm(second.tip_position - first.tip_position) > 1e-3


def test_cosserat_sequence_releasing_loaded_locks_reaches_the_unlocked_equilibrium():
    """Released locks: the locked state is no equilibrium of the unlocked robot (the rods' forces are gone), but
    with the disk loads the release takes away as point wrenches it is one, and the load ramp that removes them
    ends at the unlocked equilibrium."""
    steps = (Step((0, 2), (0.0, TAU, 0.0)), Step((), (0.0, TAU, 0.0)))
    locked, released = cosserat_sequence(ROBOT, steps, Environment(), GRID)
    assert np.max(np.abs(locked.rod_forces)) > 1e-3  # the rods held the bend
    assert released.success and released.locked is None
    direct = solve_cosserat(ROBOT, (0.0, TAU, 0.0), options=GRID)
    np.testing.assert_allclose(released.disk_positions, direct.disk_positions, rtol=0, atol=1e-9)
    unlocked = build_cosserat_problem(ROBOT, GRID, ())
    p = unlocked.parameters(locked.tensions, locked.wrenches, locked.gravity)
    start = unlocked.complete(locked.x, p)
    assert np.max(np.abs(unlocked.residual(start, p).full())) > 0.1
    held = unlocked.parameters(locked.tensions, locked.wrenches + layout_change_wrenches(locked, unlocked, p),
                               locked.gravity)
    assert np.max(np.abs(unlocked.residual(start, held).full())) < 10 * GRID.tolerance


def test_cosserat_sequence_stops_at_the_first_failed_step():
    """Two Newton iterations and one continuation substep cannot bend the robot by 180 degrees: step 2 fails,
    and step 3 is not attempted."""
    hobbled = CosseratOptions(intervals_per_subsegment=2, max_iterations=2, continuation_iterations=1,
                              min_load_step=0.25)
    steps = (Step((0,), (0.0, 0.0, 0.0)), Step((0, 2), (2 * TAU, 0.0, 0.0)), Step((0, 2), (TAU, 0.0, 0.0)))
    solutions = cosserat_sequence(ROBOT, steps, Environment(), hobbled)
    assert [s.success for s in solutions] == [True, False]
    assert solutions[1].residual_norm > hobbled.tolerance


@pytest.fixture(scope="module")
def study():
    """A one-scene study: two Cosserat grids (one is the reference's own), two PCC variants, two solvers
    (the first variant with both), one repeat, with the progress calls recorded."""
    steps = (Step((0,), (0.5 * TAU, 0.0, 0.0)), Step((0, 2), (0.3 * TAU, 0.5 * TAU, 0.0)))
    scene = Scene("bend", ROBOT, steps, GRAVITY)
    calls = []
    rows = speed_accuracy_study(
        [scene],
        [Variant("IM", ModelOptions(locking="internal_moment")), Variant("RA", ModelOptions(locking="rod_axial"))],
        [("newton", SolverOptions()), ("chord", SolverOptions(method="chord"))],
        [("same as reference", GRID), ("finer", CosseratOptions(intervals_per_subsegment=3))],
        reference=GRID,
        repeats=1,
        all_solvers_for=("IM",),
        progress=lambda done, total, message: calls.append((done, total, message)),
    )
    return scene, rows, calls


def test_study_rows_cover_each_model_with_its_solvers_and_report_progress(study):
    scene, rows, calls = study
    assert [(r["family"], r["model"], r["solver"]) for r in rows] == [
        ("cosserat", "same as reference", "newton"), ("cosserat", "finer", "newton"),
        ("pcc", "IM", "newton"), ("pcc", "IM", "chord"), ("pcc", "RA", "newton")]
    assert all(r["scene"] == "bend" and r["steps"] == 2 and r["reference_ok"] and r["success"] for r in rows)
    assert [r["locking"] for r in rows] == ["rod_axial", "rod_axial", "internal_moment", "internal_moment", "rod_axial"]
    # one tick for the reference and one per row, numbered, with the total known from the start
    assert [(done, total) for done, total, _ in calls] == [(k, 6) for k in range(1, 7)]
    assert "Cosserat reference ok" in calls[0][2]


def test_study_errors_are_distances_to_the_reference(study):
    scene, rows, _ = study
    reference = cosserat_sequence(scene.robot, scene.steps, scene.environment, GRID)[-1].disk_positions
    same, finer = rows[0], rows[1]
    assert same["tip_error_m"] == 0.0 and same["max_disk_error_m"] == 0.0  # the reference against itself
    assert 0.0 < finer["tip_error_m"] <= finer["max_disk_error_m"] < 1e-3  # two grids of one rod model
    for row in rows[2:]:
        options = ModelOptions(locking=row["locking"])
        final = run_sequence(ROBOT, scene.steps, GRAVITY, options).final
        gaps = np.linalg.norm(final.disk_positions - reference, axis=1)
        assert row["tip_error_m"] == pytest.approx(gaps[-1], rel=1e-6, abs=1e-12)
        assert row["max_disk_error_m"] == pytest.approx(gaps.max(), rel=1e-6, abs=1e-12)
        assert row["unknowns"] == final.x.size and row["iterations"] >= 1
    # the PCC model is a different discretisation: millimetres off on a four-disk robot, not zero
    assert all(1e-5 < row["tip_error_m"] < 0.05 for row in rows[2:])


def test_pareto_front_keeps_exactly_the_undominated_points():
    points = [(1.0, 5.0), (2.0, 3.0), (3.0, 4.0), (0.5, 10.0), (2.0, 3.0), (4.0, 1.0), (4.0, 2.0)]
    assert pareto_front(points) == [3, 0, 1, 5]  # sorted by time; a tie keeps the first; (3, 4) is dominated
    rng = np.random.default_rng(12)
    cloud = [tuple(v) for v in rng.uniform(size=(60, 2))]
    front = pareto_front(cloud)
    assert [cloud[i][0] for i in front] == sorted(cloud[i][0] for i in front)
    for i, (t, e) in enumerate(cloud):
        dominated = any(u <= t and f <= e and (u, f) != (t, e) for u, f in cloud)
        assert (i in front) == (not dominated), (i, t, e)


def test_default_variants_are_labelled_by_their_options():
    unlocked = default_variants(locked=False)
    locked = default_variants(locked=True, constant_curvature_applies=True)
    for variants in (unlocked, locked):
        labels = [v.label for v in variants]
        assert len(labels) == len(set(labels))
        for variant in variants:
            options, label = variant.options, variant.label
            if label == "CC":
                assert options.constant_curvature
                continue
            assert options.locking == ("rod_axial" if label.endswith(" RA") else "internal_moment")
            assert (options.balance == "virtual_work") == (" VW " in label)
            arcs = int(label.split(" x")[1].split()[0]) if " x" in label else 1
            assert options.arcs_per_subsegment == arcs
            points = int(label.split("w=")[1].split()[0]) if "w=" in label else ModelOptions().rod_points
            assert options.rod_points == points
            vw_chords = " VW chords " in label
            assert options.rod_length == ("exact" if " VW " in label and not vw_chords else "chords")
    assert locked[0].label == "CC" and all(v.label != "CC" for v in unlocked)
    assert {v.options.rod_points for v in locked} >= {2, 5, 20} and all("w=" not in v.label for v in unlocked)
    assert {v.label for v in locked} >= {"PCC VW chords IM", "PCC VW chords RA"}
    assert all(" chords " not in v.label for v in unlocked)  # unlocked rods carry nothing: the length is moot
