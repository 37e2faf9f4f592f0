"""Tests of the Cosserat reference model (tdcr_nlp.model.cosserat): exact rod solutions, the beam limit, grid
convergence, the comparison with the PCC model and a locked (rod_axial) two-step sequence.

Symbolic builds are cached per (robot geometry, grid, scheme, portion count), so the default grid
(RK4, 4 intervals per subsegment) is built once for the module.
"""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from tdcr_nlp.analysis.sequence import run_sequence
from tdcr_nlp.errors import ModelError
from tdcr_nlp.loading import Step
from tdcr_nlp.model.cosserat import CosseratOptions, LockedRods, build_cosserat_problem, gauss_legendre_collocation
from tdcr_nlp.solve.cosserat import (cosserat_two_step, node_states, solution_parameters, solution_problem,
                                     solve_cosserat)
from tdcr_nlp.robot import seed_robot

SEED = seed_robot()
SMALL = seed_robot(n_disks=4, lock_disks=(0, 2, 4))  # cheap builds for the exact-solution tests
TAU1 = (2.94, 0.49, 0.49)  # seed case 1 tensions [N] (configs/paper_case1.yaml)
TAU2 = (0.49, 2.45, 0.49)


def _bending_stiffness_with_factor(robot, kappa: float, phi: float) -> float:
    """E (I_c + sum_k I_b / (1 - r_b kappa cos(psi_k - phi))) for a bend towards angle phi (docs/model.md section 4)."""
    rods = robot.rods
    total = robot.backbone_second_moment
    for angle in rods.angles:
        total += rods.second_moment / (1.0 - rods.radius * kappa * math.cos(angle - phi))
    return robot.youngs_modulus * total


# ------------------------------------------------------------------------------------- collocation
def test_gauss_legendre_collocation_is_exact_for_polynomials():
    for degree in (1, 2, 3):
        tau, c, b = gauss_legendre_collocation(degree)
        assert b.sum() == pytest.approx(1.0, abs=1e-15)
        points = np.concatenate([[0.0], tau])
        for power in range(degree + 1):  # derivative of t^power at the collocation points
            values = points**power
            expected = power * tau ** (power - 1) if power else np.zeros(degree)
            assert np.allclose(values @ c, expected, atol=1e-12)


# ------------------------------------------------------------------------------------ zero load
@pytest.mark.parametrize("scheme", ["rk4", "collocation"])
def test_zero_load_is_straight(scheme):
    options = CosseratOptions(scheme=scheme, intervals_per_subsegment=2)
    problem = build_cosserat_problem(SEED, options)
    x0 = problem.straight_state()
    p = problem.parameters(tensions=np.zeros(3))
    assert np.max(np.abs(problem.residual(x0, p).full())) < 1e-14
    sol = solve_cosserat(SEED, (0.0, 0.0, 0.0), options=options)
    assert sol.success and sol.method == "direct"
    frames = sol.disk_frames
    assert frames.shape == (SEED.n_disks + 1, 4, 4)
    s = np.arange(SEED.n_disks + 1) * SEED.subsegment_length
    assert np.allclose(frames[:, :3, 3], np.column_stack([0 * s, 0 * s, s]), atol=1e-13)
    assert np.allclose(frames[:, :3, :3], np.eye(3), atol=1e-13)
    assert sol.tip_position == pytest.approx([0.0, 0.0, SEED.length], abs=1e-13)


# ------------------------------------------------------------------------------ pure tip moment
EXACT_GRIDS = {
    # scheme options and the discretisation error bound [m] on the disk positions (kappa h = 0.0375 / 0.075)
    "rk4_N8": (CosseratOptions(intervals_per_subsegment=8), 1e-8),
    "gauss3_N4": (CosseratOptions(scheme="collocation", collocation_degree=3, intervals_per_subsegment=4), 2e-12),
}


@pytest.mark.parametrize("phi_deg", [0.0, 200.0])
@pytest.mark.parametrize("factor", [False, True], ids=["K_diag", "rod_factor"])
@pytest.mark.parametrize("grid", sorted(EXACT_GRIDS))
def test_pure_tip_moment_gives_constant_curvature(grid, factor, phi_deg):
    """A tip moment M perpendicular to the bending direction phi bends the rod into a circular arc.

    Without the rods' factor kappa = M / (E I_tot); with it kappa solves kappa E I(kappa, phi) = M
    (the factor only depends on the bending direction relative to the rods, constant along the arc).
    """
    robot = SMALL
    base_options, bound = EXACT_GRIDS[grid]
    options = replace(base_options, rod_curvature_factor=factor)
    phi = math.radians(phi_deg)
    kappa_target = 1.2 / robot.length  # ~69 degrees of total bend
    if factor:
        moment = kappa_target * _bending_stiffness_with_factor(robot, kappa_target, phi)
    else:
        moment = kappa_target * robot.bending_stiffness_total
    # bending towards (cos phi, sin phi) needs the moment about (-sin phi, cos phi)
    wrenches = np.zeros((robot.n_disks, 6))
    wrenches[-1, 3:] = moment * np.array([-math.sin(phi), math.cos(phi), 0.0])
    sol = solve_cosserat(robot, (0.0, 0.0, 0.0), wrenches=wrenches, options=options)
    assert sol.success
    s = np.arange(robot.n_disks + 1) * robot.subsegment_length
    radial = (1.0 - np.cos(kappa_target * s)) / kappa_target
    exact = np.column_stack([radial * math.cos(phi), radial * math.sin(phi), np.sin(kappa_target * s) / kappa_target])
    assert np.max(np.abs(sol.disk_positions - exact)) < bound
    # the internal moment is constant: n = 0 and m = M at every grid node (before the tip's jump to zero)
    _, pre = node_states(sol)
    assert np.allclose(pre[15:18].T, wrenches[-1, 3:], rtol=0, atol=1e-12 * moment)
    assert np.max(np.abs(pre[12:15])) < 1e-12
    tip_angle = math.acos(np.clip(sol.disk_frames[-1, 2, 2], -1, 1))
    assert tip_angle == pytest.approx(kappa_target * robot.length, rel=1e-7)


def test_rod_factor_changes_the_moment_curvature_law_at_second_order():
    """Symmetric rods (120 degrees apart): the factor's first-order terms cancel."""
    robot = SMALL
    kappa = 1.2 / robot.length
    ratio = _bending_stiffness_with_factor(robot, kappa, 0.3) / robot.bending_stiffness_total - 1.0
    rods_share = robot.rods.count * robot.rods.second_moment * robot.youngs_modulus / robot.bending_stiffness_total
    x = robot.rods.radius * kappa
    assert ratio == pytest.approx(rods_share * x**2 / 2, rel=0.05)


# ------------------------------------------------------------------------------ exact derivatives
@pytest.mark.parametrize("scheme", ["rk4", "collocation"])
def test_jacobian_matches_finite_differences_on_a_locked_bent_state(scheme):
    robot = SMALL
    options = CosseratOptions(scheme=scheme, collocation_degree=2, intervals_per_subsegment=2)
    bent = solve_cosserat(robot, (2.0, 0.3, 0.0), options=options)
    assert bent.success
    problem = build_cosserat_problem(robot, options, (0, 2))
    lengths = solution_problem(bent).portion_lengths(bent.x, ((0, 2),)) * (1.0 - 1e-4)  # rods in tension
    p = problem.parameters((2.0, 0.3, 0.0), gravity=(0.0, 0.0, -9.81), locked_lengths=lengths)
    x = problem.complete(bent.x, p)
    rng = np.random.default_rng(1)
    direction = rng.standard_normal(problem.n_x)
    jac = problem.residual_jacobian(x, p)[0].full()
    step = 1e-6
    fd = (problem.residual(x + step * direction, p).full() - problem.residual(x - step * direction,
                                                                              p).full()) / (2 * step)
    assert np.allclose(jac @ direction, fd.ravel(), rtol=1e-6, atol=1e-6 * np.max(np.abs(fd)))


# --------------------------------------------------------------------------- Euler-Bernoulli limit
def test_small_tip_force_matches_euler_bernoulli():
    robot = SEED
    force = 2e-4  # F L^2 / (E I) = 0.01: geometric nonlinearity ~1e-5 relative
    wrenches = np.zeros((robot.n_disks, 6))
    wrenches[-1, :3] = (force, 0.0, 0.0)
    sol = solve_cosserat(robot, (0.0, 0.0, 0.0), wrenches=wrenches)
    assert sol.success
    beam = force * robot.length**3 / (3.0 * robot.bending_stiffness_total)
    assert sol.tip_position[0] == pytest.approx(beam, rel=1e-3)
    assert abs(sol.tip_position[1]) < 1e-15
    # and in the other direction, by symmetry of the round section stack (rods at 60/180/300 degrees)
    wrenches[-1, :3] = (0.0, force, 0.0)
    sol_y = solve_cosserat(robot, (0.0, 0.0, 0.0), wrenches=wrenches)
    assert sol_y.tip_position[1] == pytest.approx(beam, rel=1e-3)


# ------------------------------------------------------------------------------ grid convergence
def _observed_orders(scheme: str, degree: int, grids=(1, 2, 4)) -> tuple[np.ndarray, np.ndarray]:
    robot = SEED
    tensions = (0.5 * robot.ninety_degree_tension(), 0.0, 0.0)  # a 45 degree bend
    reference = solve_cosserat(
        robot, tensions, options=CosseratOptions(scheme="collocation", collocation_degree=3, intervals_per_subsegment=4)
    )
    assert reference.success
    errors = []
    for n_sub in grids:
        options = CosseratOptions(scheme=scheme, collocation_degree=degree, intervals_per_subsegment=n_sub)
        sol = solve_cosserat(robot, tensions, options=options)
        assert sol.success
        errors.append(np.linalg.norm(sol.tip_position - reference.tip_position))
    errors = np.array(errors)
    orders = np.log2(errors[:-1] / errors[1:])
    print(f"\n{scheme} d={degree}: tip errors [m] {errors} observed orders {orders}")
    return errors, orders


def test_grid_convergence_rk4_is_fourth_order():
    errors, orders = _observed_orders("rk4", 3)  # degree unused by rk4
    assert errors[-1] < 2e-7  # N = 4: 0.1 micrometre at the tip
    assert np.all(orders > 3.5) and np.all(orders < 4.5)


def test_grid_convergence_collocation_has_order_2d():
    errors, orders = _observed_orders("collocation", 2)
    assert np.all(orders > 3.7) and np.all(orders < 4.3)


def test_resampled_warm_start_converges_fast():
    robot = SEED
    tensions = (robot.ninety_degree_tension(), 0.0, 0.0)
    coarse_options = CosseratOptions(scheme="collocation", collocation_degree=2, intervals_per_subsegment=1)
    coarse = solve_cosserat(robot, tensions, options=coarse_options)
    fine_options = CosseratOptions(scheme="collocation", collocation_degree=2, intervals_per_subsegment=2)
    fine_problem = build_cosserat_problem(robot, fine_options)
    coarse_problem = solution_problem(coarse)
    x0 = fine_problem.resample_from(coarse_problem, coarse.x, solution_parameters(coarse_problem, coarse))
    fine = solve_cosserat(robot, tensions, options=fine_options, x0=x0)
    assert fine.success and fine.method == "direct"
    assert fine.iterations <= 5
    assert np.linalg.norm(fine.tip_position - coarse.tip_position) < 1e-4


# ------------------------------------------------------------------------------ PCC vs Cosserat
def _pcc_cosserat_gap(n_disks: int) -> tuple[float, float, float]:
    """Tip gap [m] and tip bend angles [deg] (PCC, Cosserat) of the unlocked 90 degree one-tendon bend."""
    robot = SEED if n_disks == SEED.n_disks else seed_robot(n_disks=n_disks, lock_disks=(0, n_disks))
    tau = robot.ninety_degree_tension()
    pcc = run_sequence(robot, [Step((0,), (tau, 0.0, 0.0))]).final
    assert pcc.success
    options = CosseratOptions(intervals_per_subsegment=max(2, 64 // n_disks))
    cosserat = solve_cosserat(robot, (tau, 0.0, 0.0), options=options)
    assert cosserat.success
    assert np.max(np.abs(cosserat.disk_positions[:, 1])) < 1e-12  # both bend in the x-z plane only
    gap = float(np.linalg.norm(pcc.disk_frames[-1, :3, 3] - cosserat.disk_frames[-1, :3, 3]))
    pcc_angle = math.degrees(math.acos(pcc.disk_frames[-1, 2, 2]))
    cos_angle = math.degrees(math.acos(cosserat.disk_frames[-1, 2, 2]))
    print(f"\nn = {n_disks}: PCC vs Cosserat tip gap {1e3 * gap:.3f} mm ({100 * gap / robot.length:.2f} % of L); "
          f"tip bend PCC {pcc_angle:.3f} deg, Cosserat {cos_angle:.3f} deg")
    return gap, pcc_angle, cos_angle


def test_unlocked_bend_agrees_with_pcc_to_a_few_percent_of_length():
    gap, pcc_angle, cos_angle = _pcc_cosserat_gap(SEED.n_disks)
    assert gap < 0.05 * SEED.length  # measured 5.2 mm = 2.2 % of L
    assert abs(pcc_angle - cos_angle) < 5.0


@pytest.mark.slow
def test_pcc_and_cosserat_converge_to_each_other_as_the_disks_get_denser():
    """Same L, more disks: the PCC's constant-curvature subsegments approach the rod; the gap is O(l^2)."""
    gaps = np.array([_pcc_cosserat_gap(n)[0] for n in (8, 16, 32)])
    ratios = gaps[:-1] / gaps[1:]
    print(f"gap ratios per halving of the disk spacing: {ratios}")
    assert np.all(ratios > 3.0) and np.all(ratios < 5.5)


# ------------------------------------------------------------------------------------ locking
def test_locked_two_step_converges_and_rods_act():
    robot = SEED
    options = CosseratOptions(intervals_per_subsegment=2)  # a coarser grid keeps the test quick
    first, second = cosserat_two_step(robot, TAU1, TAU2, lock=(0, 8), options=options)
    assert first.success and second.success, second.message
    assert second.locked.portions == ((0, 8),)
    assert second.rod_forces.shape == (1, robot.n_rods)
    assert np.all(np.isfinite(second.rod_forces)) and np.max(np.abs(second.rod_forces)) > 1e-3
    # locked lengths come from step 1's shape: at step 1's tensions the locked system is at rest there
    problem = solution_problem(second)
    p1 = problem.parameters(TAU1, locked_lengths=second.locked.lengths)
    x1 = problem.complete(first.x, p1)  # step 1's states plus the lifted rod lengths and (zero) forces
    assert x1.size == problem.n_x > first.x.size
    # (up to the rod-force rows' round-off: E A_b / ell* times the rounding of the lifted lengths)
    assert np.max(np.abs(problem.residual(x1, p1).full())) < 1e-11
    assert np.max(np.abs(x1[problem.n_states + robot.n_rods * robot.n_disks :])) < 1e-10  # forces / F_s: zero
    # rod_axial: the rods of the locked portion keep (nearly) their length: strain of order f / (E A)
    strain = (problem.portion_lengths(second.x, ((0, 8),)) - second.locked.lengths) / second.locked.lengths
    assert np.allclose(strain, second.rod_forces / (robot.youngs_modulus * robot.rods.area), atol=1e-14)
    # the lock makes a difference against the unlocked robot at step 2's tensions
    unlocked = solve_cosserat(robot, TAU2, options=options, x0=first.x)
    assert unlocked.success
    gap = np.linalg.norm(unlocked.tip_position - second.tip_position)
    print(f"\nlocked vs unlocked tip at step 2: {1e3 * gap:.2f} mm; rod forces {second.rod_forces} N")
    assert gap > 1e-3


def test_locked_solve_needs_a_start_and_valid_locks():
    with pytest.raises(ModelError, match="needs a start equilibrium"):
        solve_cosserat(SEED, TAU1, locked=LockedRods(layout=(0, 8), lengths=np.full((1, 3), 0.12)))
    with pytest.raises(ModelError, match="engaged lock 5 is not one of the robot's lock disks"):
        build_cosserat_problem(SEED, CosseratOptions(), (0, 5))
    with pytest.raises(ModelError, match="scheme must be one of"):
        CosseratOptions(scheme="euler")


# -------------------------------------------------------------------------------- slow checks
@pytest.mark.slow
def test_rk4_and_collocation_agree_on_fine_grids_with_gravity_and_tip_load():
    robot = SEED
    wrenches = np.zeros((robot.n_disks, 6))
    wrenches[-1, :3] = (0.0, 0.0, -0.03)  # 3 g at the tip
    tensions = (robot.ninety_degree_tension(), 0.0, 0.0)
    a = solve_cosserat(robot, tensions, wrenches=wrenches, gravity=(0.0, 0.0, -9.81),
                       options=CosseratOptions(intervals_per_subsegment=8))
    b = solve_cosserat(
        robot, tensions, wrenches=wrenches, gravity=(0.0, 0.0, -9.81),
        options=CosseratOptions(scheme="collocation", collocation_degree=3, intervals_per_subsegment=4),
    )
    assert a.success and b.success
    assert np.max(np.abs(a.disk_positions - b.disk_positions)) < 1e-7
