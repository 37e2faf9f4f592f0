"""``balance: virtual_work`` with ``internal_moment`` locking: the internal moments as the multipliers of the
locked-length rows (docs/model.md section 4.1, ``tdcr_nlp.model.virtual_work.length_multiplier``)."""

from __future__ import annotations

import math
from dataclasses import replace
from pathlib import Path

import casadi as ca
import numpy as np
import pytest

from tdcr_nlp.analysis.compliance import compliance
from tdcr_nlp.analysis.sequence import run_sequence
from tdcr_nlp.loading import Environment, PointWrench, Step
from tdcr_nlp.model.jacobian import total_instructions
from tdcr_nlp.model.problem import ModelOptions, build_core, dense_reference_core, geometry_key
from tdcr_nlp.model.virtual_work import length_multiplier, rod_force_pattern
from tdcr_nlp.robot import seed_robot
from tdcr_nlp.scenario import load_scenario
from test_jacobian import LOCKS, bent_state, small_robot

CONFIGS = Path(__file__).resolve().parent.parent / "configs"
VW_IM = ModelOptions(balance="virtual_work", locking="internal_moment")
GRAVITY = Environment((0.0, 0.0, -9.81))


def asymmetry(matrix: np.ndarray) -> float:
    """``max |C - C^T| / max |C|``."""
    return float(np.abs(matrix - matrix.T).max() / np.abs(matrix).max())


def uneven_robot():
    """Four rods at uneven angles and another radius: ``S = N^T N`` is not a multiple of the identity."""
    rob = seed_robot(n_disks=6, lock_disks=LOCKS)
    assert rob.rods is not None
    return replace(rob, rods=replace(rob.rods, angles=(0.3, 1.9, 2.6, 4.4), radius=3.5e-3))


@pytest.mark.parametrize("rod_length,planar,uneven", [("chords", False, False), ("exact", False, False),
                                                      ("chords", True, False), ("exact", True, False),
                                                      ("chords", False, True), ("exact", False, True)])
def test_term_is_the_internal_moment_at_the_straight_state(rod_length, planar, uneven):
    """At ``q = 0`` the term is ``(mx, my, 0)``: the unknown keeps its meaning (the proximal row's ``R_a M_int``)
    to first order. In a planar bend with exact rod lengths the lengths are linear in ``kx`` (``l (1 - r_b a_k)``),
    so the term stays ``m`` at every bend; chord sums differ from that by their ``1/w^2`` error."""
    robot = uneven_robot() if uneven else seed_robot()
    options = replace(VW_IM, planar=planar, rod_length=rod_length)
    length = robot.subsegment_length
    multiplier = length_multiplier(robot, options, length, None if rod_length == "exact" else 10)
    assert multiplier is not None
    q, m = ca.SX.sym("q", 3), ca.SX.sym("m", 3)
    term = ca.Function("t", [q, m], [multiplier.term(q, [(1.0, ca.vertcat(m[:2], 0))])])
    moment = np.array([0.0, 0.031, 0.0]) if planar else np.array([0.023, -0.031, 0.0])
    np.testing.assert_allclose(term(np.zeros(3), moment).full().ravel(), moment, rtol=0, atol=1e-13)
    if planar:
        bent = term(np.array([6.0, 0.0, 0.0]), moment).full().ravel()
        gap = np.linalg.norm(bent - moment) / np.linalg.norm(moment)
        assert gap < (1e-14 if rod_length == "exact" else 3e-5)
    else:  # out of the plane the term turns with the bend: first order in l |k|
        state = np.array([6.0, -3.0, 1.5])
        bent = term(state, moment).full().ravel()
        turn = length * np.linalg.norm(state[:2])
        assert 0.1 * turn < np.linalg.norm(bent - moment) / np.linalg.norm(moment) < turn


@pytest.mark.parametrize("q", [(0.0, 0.0, 0.0), (1e-3, 2e-3, 0.3), (6.0, -3.0, 1.5), (40.0, 25.0, -8.0),
                               (-90.0, 10.0, 20.0)])
@pytest.mark.parametrize("chords", [1, 3, 10])
def test_one_transform_chord_sums_equal_the_chord_points_definition(q, chords):
    """The one chord rule (``arc_chord_lengths``, one arc transform per arc; the length rows, the Jacobian and the
    multiplier term all use it through ``subsegment_rod_lengths``) against its definition written here with one
    arc transform per chord point, ``sum_m |P(s_m) - P(s_{m-1})|``, ``P(s) = p(s) + R(s) c_k``: the same sums,
    gradients and Hessians to rounding (docs/model.md sections 4.1 and 6.1)."""
    from tdcr_nlp.model.kinematics import arc_transform
    from tdcr_nlp.model.loads import arc_chord_lengths, subsegment_rod_lengths

    robot = uneven_robot()
    rods = robot.rods
    assert rods is not None
    q_sym, f = ca.SX.sym("q", 3), ca.SX.sym("f", robot.n_rods)
    holes = [ca.DM([rods.radius * math.cos(a), rods.radius * math.sin(a), 0.0]) for a in rods.angles]
    frames = [arc_transform(q_sym, m * 0.015 / chords) for m in range(chords + 1)]
    points = [[p_s + ca.mtimes(r_s, c) for r_s, p_s in frames] for c in holes]
    definition = ca.vertcat(*[sum(ca.norm_2(pts[m] - pts[m - 1]) for m in range(1, chords + 1)) for pts in points])
    values = []
    for lengths in (definition, arc_chord_lengths(robot, q_sym, 0.015, chords),
                    subsegment_rod_lengths(robot, [q_sym], 0.015, chords)):
        gradient = ca.gradient(ca.dot(f, lengths), q_sym)
        function = ca.Function("l", [q_sym, f], [lengths, gradient, ca.jacobian(gradient, q_sym)])
        values.append([v.full() for v in function(np.array(q), np.array([1.0, -2.0, 0.5, 0.7]))])
    for form in values[1:]:
        for ours, theirs in zip(form, values[0], strict=True):
            np.testing.assert_allclose(ours, theirs, rtol=0, atol=1e-13 * max(np.abs(theirs).max(), 1e-3))


def test_rod_forces_of_a_moment_are_first_harmonic_and_balance():
    """``K m``: no net axial force on three rods 120 degrees apart, and the rods' moment about the backbone
    (``sum c_k x f_k e3`` with the sign of the virtual-work row) is ``m`` for any rod layout of rank 2."""
    for robot in (seed_robot(), uneven_robot()):
        rods = robot.rods
        assert rods is not None
        pattern = rod_force_pattern(robot, planar=False)
        n = np.array([[math.cos(a), math.sin(a)] for a in rods.angles])
        m = np.array([0.02, -0.05])
        f = pattern @ m
        # the straight rows' term: P (-r_b N^T f), P (a, b) = (-b, a)
        bend = -rods.radius * n.T @ f
        np.testing.assert_allclose([-bend[1], bend[0]], m, rtol=1e-13)
        if robot.n_rods == 3:
            assert abs(f.sum()) < 1e-12 * np.abs(f).max()


@pytest.mark.parametrize("rod_length,planar,arcs", [("chords", False, 1), ("exact", False, 2), ("chords", True, 2)])
def test_moment_rows_are_the_length_rows_gradient_times_the_multiplier(rod_length, planar, arcs):
    """KKT structure, checked against central differences of the locked-length rows ``c`` themselves: the
    internal moments' contribution to arc ``a``'s row is ``P (1 / l_a) (dc/dq_a)^T lambda``,
    ``lambda = -(L / r_b) S^-1 P^T m`` (planar: ``-(L / (r_b S_11)) my``)."""
    rob = small_robot(0.0)
    options = replace(VW_IM, planar=planar, rod_length=rod_length, rod_points=3, arcs_per_subsegment=arcs)
    core = build_core(geometry_key(rob), options, 2)
    x, p = bent_state(core, rob, LOCKS, 4)
    x[: core.n_x - 2 * core.n_moment_components] *= 0.5  # curvatures up to 2 /m
    residual = core.functions["residual"]
    n_mi = core.n_moment_components * core.n_portions
    n_q = core.n_x - n_mi
    n_rows = n_q  # moment rows (one per unknown of q)
    free = x.copy()
    free[n_q:] = 0.0
    contribution = (residual(x, p).full().ravel() - residual(free, p).full().ravel())[:n_rows] * core.moment_scale
    h = 1e-6
    dc = np.column_stack([(residual(x + h * e, p).full() - residual(x - h * e, p).full()).ravel()[n_rows:] / (2 * h)
                          for e in np.eye(core.n_x)[:n_q]])  # (rows of c, n_q)
    rods = rob.rods
    assert rods is not None
    n = np.array([[math.cos(a), math.sin(a)] for a in rods.angles])
    s = n.T @ n
    moments = x[n_q:].reshape(core.n_portions, core.n_moment_components)
    if planar:
        lam = -(rob.length / (rods.radius * s[0, 0])) * moments[:, 0]
    else:
        p_t = np.array([[0.0, 1.0], [-1.0, 0.0]])
        lam = np.concatenate([-(rob.length / rods.radius) * np.linalg.solve(s, p_t @ mi) for mi in moments])
    by_q = dc.T @ lam / (rob.subsegment_length / arcs)  # conjugate to q per arc
    if planar:
        expected = by_q  # the planar row is the y (kx-conjugate) component
    else:
        per_arc = by_q.reshape(-1, 3)
        expected = np.column_stack([-per_arc[:, 1], per_arc[:, 0], per_arc[:, 2]]).ravel()
    assert np.abs(expected).max() > 1e-3
    np.testing.assert_allclose(contribution, expected, rtol=0, atol=1e-6 * np.abs(expected).max())


@pytest.mark.parametrize("rod_length,planar,arcs,friction", [("chords", False, 1, 0.3), ("exact", False, 2, 0.0),
                                                             ("chords", True, 2, 0.2), ("exact", True, 1, 0.0)])
def test_structured_jacobian_matches_dense_and_central_differences(rod_length, planar, arcs, friction):
    """docs/model.md section 5.1 applies unchanged: the term depends on the arc's own ``q_a`` and on ``M_int``
    only, so its ``q`` derivative (``lambda . d2c/dq_a2``) sits in the same-subsegment block and its ``M_int``
    derivative in the internal-moment columns."""
    rob = small_robot(friction)
    options = replace(VW_IM, planar=planar, rod_length=rod_length, rod_points=3, arcs_per_subsegment=arcs)
    core = build_core(geometry_key(rob), options, 3)
    dense = dense_reference_core(geometry_key(rob), options, 3)
    x, p = bent_state(core, rob, LOCKS, 5)
    jac = core.functions["residual_jacobian"](x, p)[0].full()
    np.testing.assert_allclose(jac, dense.functions["residual_jacobian"](x, p)[0].full(), rtol=0,
                               atol=1e-12 * np.abs(jac).max())
    residual = core.functions["residual"]
    n_mi = core.n_moment_components * core.n_portions
    columns = []
    for i in range(core.n_x):
        h = 1e-6 * (1.0 if i < core.n_x - n_mi else 0.05)
        e = np.zeros(core.n_x)
        e[i] = h
        columns.append((residual(x + e, p).full() - residual(x - e, p).full()).ravel() / (2 * h))
    np.testing.assert_allclose(jac, np.column_stack(columns), rtol=0, atol=1e-6 * np.abs(jac).max())


@pytest.mark.slow  # two builds per size; the default run keeps tests/test_jacobian.py's linear-growth checks
def test_term_keeps_the_jacobian_linear_in_size():
    instructions = []
    for n in (8, 16, 32):
        rob = seed_robot(n_disks=n, lock_disks=(0, n // 2, n))
        instructions.append(total_instructions(build_core(geometry_key(rob), VW_IM, 2).functions["residual_jacobian"]))
    ratios = [b / a for a, b in zip(instructions[:-1], instructions[1:], strict=True)]
    assert all(1.5 < ratio <= 2.3 for ratio in ratios), (instructions, ratios)


def conservative_locked_steps(robot, layout: tuple) -> list:
    """Bent by gravity and a tip force, locked, then another tip force: no tension, no friction."""
    n = robot.n_disks
    return [Step((0,), (0.0, 0.0, 0.0), loads=(PointWrench(n, force=(0.15, 0.05, 0.0)),)),
            Step(layout, (0.0, 0.0, 0.0), loads=(PointWrench(n, force=(-0.05, 0.12, 0.0)),))]


# (0, 8) is slow: the default run keeps the two-portion layout, which has the one-portion layout's terms and more
@pytest.mark.parametrize("layout", [pytest.param((0, 8), marks=pytest.mark.slow), (0, 8, 16)])
def test_locked_compliance_is_symmetric_under_conservative_loads(layout):
    """A constrained energy minimum: Maxwell-Betti holds on the locked robot too (measured 2026-12-18: 1.4e-16
    and 3.9e-16; proximal 2.5e-2 and 4.5e-2; the former ``R_a M_int`` term 7.1e-2 and 1.4e-1)."""
    robot = seed_robot()
    steps = conservative_locked_steps(robot, layout)
    measured = {}
    for balance in ("proximal", "virtual_work"):
        result = run_sequence(robot, steps, GRAVITY, replace(VW_IM, balance=balance))
        assert result.success
        final = result.final
        assert math.degrees(math.acos(final.disk_frames[-1, 2, 2])) > 60.0  # bent
        assert np.abs(final.internal_moments).max() > 1e-4  # the lock carries load
        measured[balance] = asymmetry(compliance(final).matrix)
        if balance == "virtual_work":
            assert final.stability is not None and final.stability.stable
    print(f"\n{layout}: compliance asymmetry {measured}")
    assert measured["virtual_work"] < 1e-9
    assert measured["proximal"] > 1e-3


@pytest.mark.parametrize("rod_length", ["chords", "exact"])
def test_locked_lengths_hold_in_a_3d_locked_sequence(rod_length):
    """Both first-harmonic length combinations of every portion stay at their locked values (to the solver
    tolerance); the rods' sum, which ``internal_moment`` does not constrain, moves with twist."""
    scenario = load_scenario(CONFIGS / "paper_case3.yaml")
    options = replace(scenario.model, balance="virtual_work", rod_length=rod_length)
    result = run_sequence(scenario.robot, scenario.steps, scenario.environment, options)
    assert result.success
    rods = scenario.robot.rods
    assert rods is not None
    n = np.array([[math.cos(a), math.sin(a)] for a in rods.angles])
    for step in result.steps[1:]:
        assert step.rod_lengths.shape[0] >= 1
        drift = (step.rod_lengths - step.locked_lengths) @ n / scenario.robot.length
        assert np.abs(drift).max() < 1e-10
        assert np.abs(step.internal_moments).max() > 1e-4
    last = result.steps[-1]
    assert np.abs(last.rod_lengths - last.locked_lengths).max() > 1e-9  # not every rod length is held


def test_paper_form_keeps_the_rotated_moment():
    robot = seed_robot()
    assert length_multiplier(robot, replace(VW_IM, locking="internal_moment_paper"), 0.015, 10) is None
    assert length_multiplier(robot, replace(VW_IM, locking="rod_axial"), 0.015, 10) is None
    assert length_multiplier(robot, ModelOptions(), 0.015, 10) is None
    assert length_multiplier(replace(robot, rods=None, lock_disks=()), VW_IM, 0.015, 10) is None
    assert length_multiplier(robot, VW_IM, 0.015, 10) is not None


@pytest.mark.slow
@pytest.mark.parametrize("name", ["paper_case1", "paper_case2", "paper_case3"])
def test_locked_scene_gap_is_at_most_half_of_modelmd_pcc(name):
    """Issue 13's acceptance on the locked scenes of the speed-accuracy study: with ``internal_moment``, the
    virtual-work model's tip gap to the Cosserat reference (rod-axial locking, collocation degree 3, 4
    intervals per spacing) is at most half of MODEL.md PCC's. Measured 2026-12-18: 0.84 / 4.30 / 1.08 mm
    against 13.79 / 18.76 / 3.93 mm (the former ``R_a M_int`` term: 27.9 / 36.2 / 13.3 mm)."""
    from tdcr_nlp.model.cosserat import CosseratOptions
    from tdcr_nlp.solve.cosserat import cosserat_sequence

    scenario = load_scenario(CONFIGS / f"{name}.yaml")
    assert scenario.model.locking == "internal_moment"
    reference = cosserat_sequence(scenario.robot, scenario.steps, scenario.environment,
                                  CosseratOptions(scheme="collocation", collocation_degree=3,
                                                  intervals_per_subsegment=4))
    assert all(step.success for step in reference)
    gaps = {}
    for balance in ("proximal", "virtual_work"):
        result = run_sequence(scenario.robot, scenario.steps, scenario.environment,
                              replace(scenario.model, balance=balance))
        assert result.success
        gaps[balance] = float(np.linalg.norm(result.final.disk_positions[-1] - reference[-1].disk_positions[-1]))
    print(f"\n{name}: tip gap [mm] {', '.join(f'{k} {1e3 * v:.3f}' for k, v in gaps.items())}")
    assert gaps["virtual_work"] <= 0.5 * gaps["proximal"]


def test_step_reports_the_rod_forces_its_multipliers_stand_for():
    """A locked ``virtual_work`` / ``internal_moment`` step reports ``K M_int`` as its rod forces, so the buckling
    ratio sees them (planar S-shape: ``my`` only); the proximal balance still reports none."""
    robot = seed_robot()
    tau = robot.ninety_degree_tension()
    s_shape = (Step((0,), (tau, 0.0, 0.0)), Step((0, 8), (0.0, 2 * tau, 2 * tau)))
    planar = run_sequence(robot, s_shape, Environment(), replace(VW_IM, planar=True)).final
    assert planar.internal_moments.shape == (1, 1)
    my = planar.internal_moments[0, 0]
    np.testing.assert_allclose(planar.rod_forces[0], rod_force_pattern(robot, planar=True)[:, 1] * my, rtol=1e-14)
    assert np.abs(planar.rod_forces).max() > 0.1 and abs(planar.rod_forces.sum()) < 1e-12
    compressed = np.maximum(-planar.rod_forces, 0.0) / planar.rod_euler_load
    np.testing.assert_allclose(planar.rod_compression_ratio, compressed)
    assert planar.rod_compression_ratio.max() > 0.0
    proximal = run_sequence(robot, s_shape, Environment(), ModelOptions(planar=True)).final
    assert proximal.internal_moments.size and not np.any(proximal.rod_forces)


@pytest.mark.slow
def test_multiplier_rod_forces_are_the_first_harmonic_of_rod_axial_forces():
    """On paper_case1 the multipliers' rod forces are the first harmonic of the ``rod_axial`` model's rod forces
    to within 0.05 N (measured 0.003 N, forces of 2.2 N; the two formulations differ in the third, uniform
    component only to first order), in the full model: ``K M_int`` of its two components."""
    case = load_scenario(CONFIGS / "paper_case1.yaml")
    vw = replace(case.model, balance="virtual_work")
    moment = run_sequence(case.robot, case.steps, case.environment, vw).final
    axial = run_sequence(case.robot, case.steps, case.environment, replace(vw, locking="rod_axial")).final
    assert moment.portions and moment.internal_moments.shape == (1, 2)
    np.testing.assert_allclose(moment.rod_forces, moment.internal_moments @ rod_force_pattern(case.robot, False).T,
                               rtol=1e-14)
    n = np.array([[math.cos(a), math.sin(a)] for a in case.robot.rods.angles])
    harmonic = axial.rod_forces @ (n @ np.linalg.solve(n.T @ n, n.T)).T
    assert np.abs(moment.rod_forces).max() > 1.0
    np.testing.assert_allclose(moment.rod_forces, harmonic, atol=0.05)
    assert abs(moment.rod_forces.sum()) < 1e-12 and moment.rod_compression_ratio.max() > 0.1
