"""Tests of the inverse problems: the full-space NLP, same shape, planning, lock placement, calibration.

Quick tests use a six-disk version of the seed robot (symbolic builds well under a second); the acceptance
tests on the 16-disk robot are marked ``slow``. Every NLP answer is also checked against an
independent forward run where it matters, so a wrong bookkeeping or derivative shows up as a failure.
"""

from __future__ import annotations

import csv
import json
import math
from dataclasses import replace
from functools import cache

import casadi as ca
import numpy as np
import pytest

from tdcr_nlp.analysis.compliance import compliance
from tdcr_nlp.analysis.inverse import (
    InverseOptions,
    PlanTarget,
    calibrate,
    constant_curvature_tensions,
    engagement_orders,
    find_same_shape,
    measurement_records,
    measurements_from_records,
    place_locks,
    plan_actuation,
    synthetic_measurements,
    target_from_sequence,
)
from tdcr_nlp.analysis.sequence import SequenceRunner, next_locked_lengths, run_sequence, step_parameters, step_problem
from tdcr_nlp.analysis.studies import lock_position_study
from tdcr_nlp.errors import ModelError
from tdcr_nlp.loading import Environment, PointWrench, Step
from tdcr_nlp.model.inverse_nlp import (
    apply_locked_length_rules,
    build_sequence_nlp,
    layout_masks,
    locked_length_rules,
    nlp_spec,
    sequence_signature,
)
from tdcr_nlp.model.problem import ModelOptions
from tdcr_nlp.model.rotations import rotation_angles, rotation_matrix
from tdcr_nlp.results_io import to_record
from tdcr_nlp.robot import seed_robot

GRAVITY = Environment((0.0, 0.0, -9.81))


@cache
def small_robot(disk_mass: float = 0.0, friction: float = 0.0):
    """The seed robot with six disks and locks on disks 0, 2, 3, 4 and 6 (fast symbolic builds)."""
    return seed_robot(n_disks=6, lock_disks=(0, 2, 3, 4, 6), disk_mass=disk_mass, friction_coefficient=friction)


@cache
def full_robot():
    """The seed robot (16 disks), weightless, locks at 0, 4, 8, 12, 16 (the seed's VI-B study)."""
    return seed_robot(lock_disks=(0, 4, 8, 12, 16), disk_mass=0.0)


def _constraints(nlp, w, p) -> np.ndarray:
    return ca.Function("g", [nlp.nlp["x"], nlp.nlp["p"]], [nlp.nlp["g"]])(w, p).full().ravel()


def _warm(nlp, result, s=0):
    w = np.zeros(nlp.n_w)
    steps = {st.index: st for st in (result.rest, *result.steps)}
    for e in nlp.steps[s]:
        nlp.variables.set(w, ("x", s, e), steps[e].x / nlp.x_scale(s, e))
        if e > 0 and nlp.variables.has(("tau", s, e)):
            nlp.variables.set(w, ("tau", s, e), steps[e].tensions / nlp.tension_scale)
    return w


# ====================================================================================== the NLP layer
def test_locked_length_rules_mirror_the_sequence_runner():
    rng = np.random.default_rng(7)
    n, n_b = 6, 3
    sub = 0.04 * (1 + 0.01 * rng.standard_normal((n, n_b)))  # (n, n_b) as next_locked_lengths takes it
    cases = [
        ((0,), {}, ((0, 3),)),  # new
        ((0, 3), {(0, 3): np.array([0.12, 0.121, 0.119])}, ((0, 3), (3, 6))),  # kept (sum of one) + new
        ((0, 6), {(0, 6): np.array([0.24, 0.241, 0.239])}, ((0, 2), (2, 6))),  # split
        ((0, 3, 6), {(0, 3): np.array([0.12, 0.121, 0.119]), (3, 6): np.array([0.121, 0.12, 0.12])}, ((0, 6),)),  # sum
        ((0, 3), {(0, 3): np.array([0.12, 0.121, 0.119])}, ((2, 4),)),  # overlaps unlocked span: new
    ]
    for old_layout, old_locked_lengths, new_portions in cases:
        expected = next_locked_lengths(old_layout, old_locked_lengths, sub, new_portions)
        old_portions = tuple(old_locked_lengths)
        rules = locked_length_rules(old_layout, old_portions, new_portions)
        masks_new = [ca.DM(layout_masks_from_portions(new_portions, n)[i]) for i in range(len(new_portions))]
        masks_old = [ca.DM(layout_masks_from_portions(old_portions, n)[i]) for i in range(len(old_portions))]
        got = apply_locked_length_rules(rules, [ca.DM(v) for v in old_locked_lengths.values()], ca.DM(sub.T), masks_new,
                                        masks_old)
        for portion, value in zip(new_portions, got, strict=True):
            np.testing.assert_allclose(np.asarray(value).ravel(), expected[portion], rtol=1e-14, atol=0)


def layout_masks_from_portions(portions, n):
    masks = np.zeros((len(portions), n))
    for i, (a, b) in enumerate(portions):
        masks[i, a:b] = 1.0
    return masks


def test_layout_masks_match_the_forward_problem():
    masks, clamped = layout_masks((0, 3, 6), 6)
    np.testing.assert_array_equal(masks, [[1, 1, 1, 0, 0, 0], [0, 0, 0, 1, 1, 1]])
    np.testing.assert_array_equal(clamped, [1, 0, 0, 1, 0, 0, 1])
    # one signature for every single-portion-after-bend sequence; a split is a different signature
    assert sequence_signature([(6,), (3, 6)]) == sequence_signature([(0,), (0, 2)])
    assert sequence_signature([(0, 6), (0, 3, 6)]) != sequence_signature([(0,), (0, 3, 6)])
    assert sequence_signature([(0, 3)])[0] is True  # a first step with a portion needs the rest state


@pytest.mark.parametrize("locking, friction, rod_length", [
    ("internal_moment", 0.0, "chords"), ("rod_axial", 0.0, "chords"), ("internal_moment", 0.15, "chords"),
    ("rod_axial", 0.0, "exact"),
])
def test_nlp_equilibria_vanish_at_the_forward_solution(locking, friction, rod_length):
    """The NLP's constraints (parameter assembly, symbolic locked lengths) are zero at the forward solution.

    A three-step sequence with a split, a kept portion and gravity, plus a first step with a portion (rest state
    as an unknown) in a second sequence.
    """
    robot = small_robot(disk_mass=0.5e-3, friction=friction)
    model = ModelOptions(locking=locking, rod_length=rod_length)
    seq_a = [Step((0,), (1.2, 0.2, 0.0)), Step((0, 6), (0.2, 1.0, 0.3)),
             Step((0, 3, 6), (0.0, 0.4, 1.5), loads=(PointWrench(6, (0.01, 0.0, -0.02)),))]
    seq_b = [Step((0, 3), (0.8, 0.0, 0.3)), Step((0, 3, 6), (0.1, 1.1, 0.2))]
    results = [run_sequence(robot, seq, GRAVITY, model) for seq in (seq_a, seq_b)]
    assert all(r.success for r in results)
    layouts = tuple(tuple(s.locked for s in seq) for seq in (seq_a, seq_b))
    nlp = build_sequence_nlp(nlp_spec(robot, model, layouts))
    p = nlp.base_parameters(robot)
    nlp.set_layouts(p, layouts)
    nlp.parameters.set(p, "gravity", GRAVITY.gravity)
    w = np.zeros(nlp.n_w)
    for s, (seq, result) in enumerate(zip((seq_a, seq_b), results, strict=True)):
        for e, step in enumerate(result.steps, start=1):
            nlp.parameters.set(p, ("friction_direction", s, e), step.friction_direction)
        for e, step in enumerate(seq, start=1):
            wrench = np.zeros((robot.n_disks, 6))
            for load in step.loads:
                wrench[load.disk - 1, :3] += load.force
            nlp.parameters.set(p, ("wrenches", s, e), wrench)
        w_s = _warm(nlp, result, s)
        for key in nlp.variables.slices:
            if isinstance(key, tuple) and key[1] == s:
                nlp.variables.set(w, key, nlp.variables.get(w_s, key))
    g = _constraints(nlp, w, p)
    for key in nlp.constraints.keys("equilibrium"):
        assert np.max(np.abs(nlp.constraints.get(g, key))) < 1e-9, key
    positions = nlp.positions(w, p).full().T
    np.testing.assert_allclose(positions[: robot.n_disks + 1], results[0].final.disk_positions, atol=1e-12)
    np.testing.assert_allclose(positions[robot.n_disks + 1 :], results[1].final.disk_positions, atol=1e-12)
    # and a perturbed locked length (a wrong bookkeeping) would not vanish: perturb step 1's shape of seq_a
    w_bad = np.array(w)
    key = ("x", 0, 1)
    w_bad[nlp.variables.slices[key].start] += 1e-3
    g_bad = _constraints(nlp, w_bad, p)
    assert np.max(np.abs(nlp.constraints.get(g_bad, ("equilibrium", 0, 2)))) > 1e-8


def test_nlp_cmi_matches_the_ift_compliance():
    robot = small_robot()
    seq = [Step((6,), (0.3, 1.6, 0.3)), Step((3, 6), (2.0, 0.3, 0.3))]
    result = run_sequence(robot, seq)
    for form in ("solve", "lifted"):
        nlp = build_sequence_nlp(nlp_spec(robot, ModelOptions(), (tuple(s.locked for s in seq),), compliance=True,
                                          compliance_form=form))
        p = nlp.base_parameters(robot)
        nlp.set_layouts(p, (tuple(s.locked for s in seq),))
        w = _warm(nlp, result)
        if form == "lifted":  # the sensitivity unknowns at their consistent values
            prob = step_problem(result.final)
            final_p = step_parameters(prob, result.final)
            jac = prob.residual_jacobian(result.final.x, final_p)[0].full()
            n = robot.n_disks
            col = prob.parameter_blocks.slices["wrenches"].start + 6 * (n - 1)
            jf = prob.residual_parameter_jacobian(result.final.x, final_p).full()[:, col : col + 3]
            sens = -np.linalg.solve(jac, jf)
            unit = robot.length / nlp.tension_scale
            nlp.variables.set(w, "S", (sens / (prob.x_scale[:, None] * unit)).ravel(order="F"))
        np.testing.assert_allclose(float(nlp.cmi(w, p)), compliance(result.final).cmi, rtol=1e-9)


def test_rotation_angles_round_trip():
    angles = np.array([0.01, -0.3, 2.0])
    np.testing.assert_allclose(rotation_angles(rotation_matrix(angles)), angles, atol=1e-14)
    rotation = rotation_matrix(angles)
    np.testing.assert_allclose(rotation @ rotation.T, np.eye(3), atol=1e-15)


# ====================================================================================== 1. same shape
SMALL_TARGET = [Step((6,), (0.3, 1.6, 0.3)), Step((3, 6), (2.0, 0.3, 0.3))]
SMALL_START = [Step((6,), (1.0, 1.0, 0.0)), Step((3, 6), (1.0, 0.0, 1.0))]


def test_same_shape_recovers_a_known_target_quick():
    robot = small_robot()
    target = target_from_sequence(robot, SMALL_TARGET)
    result = find_same_shape(robot, target, SMALL_START)
    assert result.success, result.message
    assert result.initial_max_disk_error_m > 5e-3  # really a different start
    assert result.verified_max_disk_error_m < 1e-6
    assert result.nlp_max_disk_error_m < 1e-6
    assert result.branch_gap_m < 1e-9
    assert np.all(result.tensions >= 0) and np.all(result.tensions <= InverseOptions().max_tension)
    # the locked step's tensions are identifiable (the unlocked step's common mode is not)
    np.testing.assert_allclose(result.tensions[1], SMALL_TARGET[1].tensions, atol=2e-3)
    json.dumps(to_record(result))


def test_same_shape_cmi_phase_moves_the_cmi_within_the_tolerance():
    robot = small_robot()
    proximal = [Step((0,), (1.0, 0.0, 0.0)), Step((0, 3), (0.0, 2.0, 2.0))]
    target = target_from_sequence(robot, proximal)
    start = [Step((6,), (0.0, 2.0, 2.0)), Step((3, 6), (1.0, 0.0, 0.0))]
    fit = find_same_shape(robot, target, start)
    tolerance = 1e-3
    low = find_same_shape(robot, target, start, cmi_objective="min", shape_tolerance=tolerance)
    high = find_same_shape(robot, target, start, cmi_objective="max", shape_tolerance=tolerance)
    for result in (fit, low, high):
        assert result.success, result.message
    assert low.verified_max_disk_error_m <= tolerance * 1.001
    assert high.verified_max_disk_error_m <= tolerance * 1.001
    assert low.cmi < fit.cmi < high.cmi
    np.testing.assert_allclose(low.nlp_cmi, low.cmi, rtol=1e-6)  # the NLP's IFT CMI is the verified one


def test_same_shape_unreachable_tolerance_is_reported_infeasible():
    robot = small_robot()
    # an inextensible backbone cannot stretch: move disk 3 of a reachable shape 2 mm along its axis
    target = target_from_sequence(robot, SMALL_TARGET)
    target[3, 2] += 2e-3
    result = find_same_shape(robot, target, SMALL_START, shape_tolerance=1e-4)
    assert not result.success
    assert "infeasible" in result.message
    assert result.verified_max_disk_error_m > 1e-4
    assert result.branch_gap_m < 1e-9  # the NLP itself converged to the closest shape
    with pytest.raises(ModelError, match="cmi_objective needs a shape_tolerance"):
        find_same_shape(robot, target, SMALL_START, cmi_objective="max")  # no tolerance given


def test_same_shape_with_friction_and_gravity_quick():
    """With friction the pull/release directions follow the found tensions (fixed point), as the forward run."""
    robot = small_robot(disk_mass=0.5e-3, friction=0.1)
    target = target_from_sequence(robot, [Step((6,), (0.3, 1.6, 0.3)), Step((3, 6), (2.0, 0.3, 0.9))], GRAVITY)
    result = find_same_shape(robot, target, SMALL_START, environment=GRAVITY)
    assert result.success, result.message
    assert result.verified_max_disk_error_m < 1e-6 < 1e-3 < result.initial_max_disk_error_m


@pytest.mark.slow
def test_same_shape_recovers_a_known_target_to_a_micrometre():
    robot = full_robot()
    target = target_from_sequence(robot, [Step((16,), (0.49, 2.45, 0.49)), Step((8, 16), (2.94, 0.49, 0.49))])
    result = find_same_shape(robot, target, [Step((16,), (1.0, 1.0, 0.0)), Step((8, 16), (1.0, 0.0, 1.0))])
    assert result.success, result.message
    assert result.initial_max_disk_error_m > 0.05
    assert result.verified_max_disk_error_m < 1e-6


@pytest.mark.slow
@pytest.mark.parametrize("d", [4, 8, 12])
def test_seed_vi_b_pair_is_matched_better_than_the_swap(d):
    robot = full_robot()
    tau = robot.ninety_degree_tension()
    proximal = [Step((0,), (tau, 0.0, 0.0)), Step((0, d), (0.0, 2 * tau, 2 * tau))]
    swapped = [Step((16,), (0.0, 2 * tau, 2 * tau)), Step((d, 16), (tau, 0.0, 0.0))]
    target = target_from_sequence(robot, proximal)
    result = find_same_shape(robot, target, swapped)
    assert result.success, result.message
    assert result.initial_max_disk_error_m > 4e-5  # the seed's strategy: 0.05-2.2 mm apart
    assert result.verified_max_disk_error_m < 1e-6
    assert result.verified_max_disk_error_m < 1e-2 * result.initial_max_disk_error_m


# ====================================================================================== 2. planning
def test_engagement_orders_deduplicate_equivalent_plans():
    orders = engagement_orders((0, 3, 6), max_steps=2)
    assert orders == [(0,), (0, 3), (0, 6), (3, 6)]
    assert len(engagement_orders((0, 3, 6), max_steps=3)) == 7


def test_constant_curvature_tensions_give_a_ninety_degree_bend():
    robot = small_robot()
    length = robot.length
    radius = 2 * length / math.pi
    tensions = constant_curvature_tensions(robot, (radius, 0.0, radius))
    np.testing.assert_allclose(tensions, [robot.ninety_degree_tension(), 0.0, 0.0], rtol=1e-12, atol=1e-12)


def test_plan_reaches_a_tip_only_a_locked_sequence_can_reach():
    robot = small_robot()
    tip = target_from_sequence(robot, [Step((0,), (1.0, 0.0, 0.0)), Step((0, 3), (0.0, 2.0, 2.0))])[-1]
    plan = plan_actuation(robot, PlanTarget(tip_position=tuple(tip)), lock_disks=(0, 3, 6), stiffness="max")
    assert plan.success, plan.message
    best = plan.best
    assert best.feasible and best.tip_error_m <= 1e-4 * 1.001
    assert len(best.layouts) == 2  # one bend alone (a 2-DOF surface) does not reach this tip
    unlocked = [a for a in plan.alternatives if len(a.order) == 1][0]
    assert not unlocked.feasible and "closest approach" in unlocked.message
    feasible = [a for a in plan.alternatives if a.feasible]
    assert [a.rank for a in plan.alternatives] == list(range(1, len(plan.alternatives) + 1))
    assert all(a.score <= b.score for a, b in zip(feasible, feasible[1:], strict=False))
    # verified independently: the best plan's tensions through the forward runner
    steps = [Step(layout, tuple(t)) for layout, t in zip(best.layouts, best.tensions, strict=True)]
    check = SequenceRunner(robot).run(steps)
    best_tip = check.final.tip_position
    assert abs(np.linalg.norm(best_tip - tip) - best.tip_error_m) < 1e-9  # the plan reports what a re-run gives
    assert np.linalg.norm(best_tip - tip) <= 1e-4 * 1.001
    np.testing.assert_allclose(compliance(check.final).cmi, best.cmi, rtol=1e-9)
    json.dumps(to_record(plan))


def test_plan_out_of_reach_and_negative_tension_are_reported():
    robot = small_robot()
    far = plan_actuation(robot, PlanTarget(tip_position=(0.0, 0.0, 0.3)), lock_disks=(0, 3, 6), stiffness="none")
    assert not far.success and far.best is None
    assert "out of reach" in far.message
    two_tendons = replace(robot, tendons=robot.tendons[:2])  # tendons at 0 and 120 degrees only
    wrong_side = (0.1 * math.cos(math.radians(240)), 0.1 * math.sin(math.radians(240)), 0.2)
    negative = plan_actuation(two_tendons, PlanTarget(tip_position=wrong_side), orders=[(0,)], stiffness="none")
    assert not negative.success
    assert "negative tension" in negative.message


def test_plan_with_a_tip_direction():
    robot = small_robot()
    final = run_sequence(robot, [Step((0,), (0.8, 0.4, 0.0)), Step((0, 3), (0.0, 0.2, 1.5))]).final
    target = PlanTarget(tip_position=tuple(final.tip_position), tip_direction=tuple(final.disk_frames[-1, :3, 2]),
                        position_tolerance=1e-4, direction_tolerance=math.radians(0.5))
    plan = plan_actuation(robot, target, orders=[(0, 3)], stiffness="none")
    assert plan.success, plan.message
    assert plan.best.direction_error_rad <= math.radians(0.5) * 1.001


@pytest.mark.slow
def test_plan_seed_robot_prefers_the_stiff_proximal_lock():
    robot = seed_robot(lock_disks=(0, 8, 16), disk_mass=0.0)
    tau = robot.ninety_degree_tension()
    tip = target_from_sequence(robot, [Step((0,), (tau, 0.0, 0.0)), Step((0, 8), (0.0, 2 * tau, 2 * tau))])[-1]
    plan = plan_actuation(robot, PlanTarget(tip_position=tuple(tip)), stiffness="max")
    assert plan.success, plan.message
    assert plan.best.order == (0, 8)
    assert sum(a.feasible for a in plan.alternatives) == 2


# ====================================================================================== 3. lock placement
def test_place_locks_agrees_with_the_brute_force_study_quick():
    robot = small_robot()
    result = place_locks(robot, n_locks=1)
    assert result.success and result.method == "exhaustive"
    rows = lock_position_study(robot, lockings=("internal_moment",))
    for (shape, configuration), optimum in result.optima.items():
        study = {r["d"]: r["cmi_m_N"] for r in rows if r["shape"] == shape and r["configuration"] == configuration}
        assert optimum.disks == (min(study, key=study.get),)
        np.testing.assert_allclose(optimum.cmi, min(study.values()), rtol=1e-12)
        for candidate in result.candidates:
            if candidate.shape == shape and candidate.configuration == configuration:
                np.testing.assert_allclose(candidate.cmi, study[candidate.disks[0]], rtol=1e-12)
    json.dumps(to_record(result))


def test_place_locks_two_locks_local_search_finds_the_exhaustive_optimum():
    robot = small_robot()
    exhaustive = place_locks(robot, shapes=("C",), configurations=(1,), n_locks=2)
    local = place_locks(robot, shapes=("C",), configurations=(1,), n_locks=2, max_exhaustive=1)
    assert exhaustive.method == "exhaustive" and local.method == "local"
    assert len(exhaustive.candidates) == math.comb(5, 2)
    best = exhaustive.optima[("C", 1)]
    assert best.cmi == min(c.cmi for c in exhaustive.candidates)
    assert local.optima[("C", 1)].cmi >= best.cmi  # a local search can only be as good
    most = place_locks(robot, shapes=("C",), configurations=(1,), n_locks=2, objective="max").optima[("C", 1)]
    assert most.cmi == max(c.cmi for c in exhaustive.candidates)


@pytest.mark.slow
def test_place_locks_seed_robot_matches_fig7_study():
    robot = seed_robot(disk_mass=0.0)
    result = place_locks(robot, n_locks=1)
    rows = lock_position_study(robot, lockings=("internal_moment",))
    for (shape, configuration), optimum in result.optima.items():
        study = {r["d"]: r["cmi_m_N"] for r in rows if r["shape"] == shape and r["configuration"] == configuration}
        assert optimum.disks == (min(study, key=study.get),)


# ====================================================================================== 4. calibration
def _small_configurations():
    return {
        "a": [Step((0,), (1.2, 0.2, 0.2)), Step((0, 3), (0.2, 1.0, 0.2))],
        "b": [Step((6,), (0.2, 1.3, 0.2)), Step((3, 6), (0.2, 0.2, 1.1))],
        "c": [Step((0,), (0.2, 0.2, 1.4))],
        "d": [Step((0,), (0.9, 0.9, 0.2)), Step((0, 3), (0.2, 0.2, 0.9))],
    }


def test_calibration_recovers_exact_parameters_quick():
    robot = small_robot(disk_mass=0.5e-3)
    configs = _small_configurations()
    true_e, true_angles = 50e9, np.radians([1.5, -2.0, 3.0])
    data = synthetic_measurements(robot, configs, true_e, true_angles, environment=GRAVITY)
    result = calibrate(robot, configs, data, holdout=("d",), environment=GRAVITY)
    assert result.success, result.message
    np.testing.assert_allclose(result.youngs_modulus, true_e, rtol=1e-7)
    np.testing.assert_allclose(result.angles, true_angles, atol=1e-8)
    assert result.test_ids == ("d",) and result.test_rms_m < 1e-7
    assert [(s.group, s.disk) for s in result.statistics] == [("all", 3), ("all", 6)]
    assert "| Average |" in result.table_markdown()
    json.dumps(to_record(result))


@pytest.mark.slow
def test_calibration_gauss_newton_and_ipopt_agree_with_noise():
    """IPOPT's calibration is the slow half (the default run checks Gauss-Newton's exact recovery above)."""
    robot = small_robot()
    configs = _small_configurations()
    data = synthetic_measurements(robot, configs, 56e9, np.radians([-1.0, 0.5, 2.0]), noise_std=0.5e-3, seed=4,
                                  environment=GRAVITY, gravity_in_measurement_frame=True)
    kwargs = dict(environment=GRAVITY, gravity_in_measurement_frame=True)
    gn = calibrate(robot, configs, data, method="gauss_newton", **kwargs)
    ip = calibrate(robot, configs, data, method="ipopt", **kwargs)
    assert gn.success and ip.success, (gn.message, ip.message)
    np.testing.assert_allclose(gn.youngs_modulus, ip.youngs_modulus, rtol=1e-7)
    np.testing.assert_allclose(gn.angles, ip.angles, atol=1e-8)


def test_measurement_csv_round_trip_and_errors(tmp_path):
    data = {"x1": np.array([[16, 0.01, 0.02, 0.2], [8, 0.0, 0.01, 0.1]])}
    path = tmp_path / "measurements.csv"
    with path.open("w", newline="") as handle:
        writer = csv.DictWriter(handle, fieldnames=["config_id", "disk", "x_m", "y_m", "z_m"])
        writer.writeheader()
        writer.writerows(measurement_records(data))
    with path.open() as handle:
        back = measurements_from_records(csv.DictReader(handle))
    np.testing.assert_allclose(back["x1"], data["x1"][[1, 0]])  # sorted by disk
    with pytest.raises(ModelError, match="missing column"):
        measurements_from_records([{"config_id": "a", "disk": 1, "x_m": 0, "y_m": 0}])
    with pytest.raises(ModelError, match="record 0"):
        measurements_from_records([{"config_id": "a", "disk": "one", "x_m": 0, "y_m": 0, "z_m": 0}])


@pytest.mark.slow
def test_calibration_acceptance_half_millimetre_noise():
    """Calibration target: E within 1 %, base rotation within 0.1 degree, from data with 0.5 mm noise."""
    robot = seed_robot(lock_disks=(0, 4, 8, 12, 16))
    rng = np.random.default_rng(11)
    configs = {}
    for i in range(15):
        t1 = tuple(0.49 + rng.uniform(0.0, 2.5, 3) * (rng.uniform(size=3) < 0.6))
        t2 = tuple(0.49 + rng.uniform(0.0, 2.5, 3) * (rng.uniform(size=3) < 0.6))
        kind = i % 3
        if kind == 0:
            configs[f"case1_{i}"] = [Step((0,), t1), Step((0, 8), t2)]
        elif kind == 1:
            configs[f"case2_{i}"] = [Step((16,), t1), Step((8, 16), t2)]
        else:
            configs[f"case3_{i}"] = [Step((0,), t1), Step((0, 4), t2),
                                     Step((0, 4, 12), tuple(0.49 + rng.uniform(0.0, 2.0, 3)))]
    true_e, true_angles = 49e9, np.radians([1.0, -2.0, 3.0])
    data = synthetic_measurements(robot, configs, true_e, true_angles, noise_std=0.5e-3, environment=GRAVITY, seed=5)
    holdout = tuple(k for i, k in enumerate(configs) if i % 5 == 4)
    groups = {k: k.split("_")[0] for k in configs}
    result = calibrate(robot, configs, data, holdout=holdout, environment=GRAVITY, groups=groups)
    assert result.success, result.message
    assert abs(result.youngs_modulus / true_e - 1) < 0.01
    angle_error = np.degrees(np.arccos(np.clip((np.trace(result.rotation.T @ rotation_matrix(true_angles)) - 1) / 2, -1,
                                               1)))
    assert angle_error < 0.1
    assert np.max(np.abs(np.degrees(result.angles - true_angles))) < 0.1
    # held-out errors are noise-sized (0.5 mm per coordinate: ~0.87 mm per point)
    assert result.test_rms_m < 1.5e-3
