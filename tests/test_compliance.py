"""Tests of the tip compliance (docs/model.md section 11; ``tdcr_nlp.analysis.compliance``).

Exact compliance is checked against central differences of re-solved equilibria; the translational block
against Maxwell-Betti (symmetric positive definite); the straight robot against the closed form of the PCC
discretisation; the 120-degree routing symmetry and linearity at small load; and the near-singular flag on the
paper's literal three-component locking form.

Conventions (docs/model.md section 11, compliance.py): ``C`` is 6x6, rows ``(dp [m], dtheta [rad])``, columns
``(force [N], moment [N m])``, base frame, tip wrench at the centre of disk ``n`` (row ``n-1`` of the
``(n, 6)`` ``wrenches`` parameter), ``R(w) ~ (I + [dtheta]x) R(0)``.

Runners and solved states are built once per module (module-scoped fixtures); the symbolic builds are shared
with the other test modules through ``build_statics_problem``'s cache.
"""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from tdcr_nlp.analysis.compliance import compliance
from tdcr_nlp.analysis.sequence import SequenceRunner, StepResult, step_parameters, step_problem
from tdcr_nlp.loading import Environment, PointWrench, Step
from tdcr_nlp.model.problem import ModelOptions
from tdcr_nlp.robot import Robot, seed_robot
from tdcr_nlp.solve.backends import NewtonSolver

FORMULATIONS = ("internal_moment", "rod_axial")
NO_GRAVITY = Environment((0.0, 0.0, 0.0))
GRAVITY = Environment((0.0, 0.0, -9.81))

SEED = seed_robot()  # locks at (0, 8, 16)
SEED_CASE3 = seed_robot(lock_disks=(0, 4, 12))
SEED_FRICTION = seed_robot(friction_coefficient=0.1)
TAU90 = SEED.ninety_degree_tension()  # pi E I_total / (2 L r_d) ~ 0.411 N

# name -> (robot, steps, environment)
CASES = {
    # (a) unlocked robot bent by one tendon at the 90-degree tension (no gravity, no friction)
    "unlocked_bend": (SEED, (Step((0,), (TAU90, 0.0, 0.0)),), NO_GRAVITY),
    # (b) the seed's case 1 (configs/paper_case1.yaml) with gravity
    "case1": (SEED, (Step((0,), (2.94, 0.49, 0.49)), Step((0, 8), (0.49, 2.45, 0.49))), GRAVITY),
    # (c) the seed's case 3 (configs/paper_case3.yaml) with gravity
    "case3": (
        SEED_CASE3,
        (Step((0,), (2.45, 0.49, 0.49)), Step((0, 4), (0.49, 2.94, 0.49)), Step((0, 4, 12), (0.49, 0.49, 3.43))),
        GRAVITY,
    ),
    # friction: case 1 on the robot with mu = 0.1 (tensions and pull/release directions held)
    "case1_friction": (
        SEED_FRICTION,
        (Step((0,), (2.94, 0.49, 0.49)), Step((0, 8), (0.49, 2.45, 0.49))),
        GRAVITY,
    ),
}


# ------------------------------------------------------------------------------------------ fixtures
@pytest.fixture(scope="module")
def runner():
    """``runner(robot, locking)``: one SequenceRunner per robot and formulation for the module."""
    cache: dict[tuple, SequenceRunner] = {}

    def get(robot: Robot, locking: str = "internal_moment") -> SequenceRunner:
        key = (robot, locking)
        if key not in cache:
            cache[key] = SequenceRunner(robot, ModelOptions(locking=locking))
        return cache[key]

    return get


@pytest.fixture(scope="module")
def solved(runner):
    """``solved(case, locking)``: the final step of a case of ``CASES`` (solved once per module)."""
    cache: dict[tuple, StepResult] = {}

    def get(case: str, locking: str = "internal_moment") -> StepResult:
        key = (case, locking)
        if key not in cache:
            robot, steps, environment = CASES[case]
            result = runner(robot, locking).run(steps, environment)
            assert result.success and len(result.steps) == len(steps), [s.message for s in result.steps]
            cache[key] = result.final
        return cache[key]

    return get


@pytest.fixture(scope="module")
def straight(runner) -> StepResult:
    """The straight, unloaded, unlocked seed robot (rest state without gravity)."""
    rest = runner(SEED).run([], NO_GRAVITY).rest
    assert rest.success, rest.message
    return rest


@pytest.fixture(scope="module")
def newton() -> NewtonSolver:
    """Newton with the library's default tolerance (|r| <= 1e-10, stops at |r| < 1e-12)."""
    return NewtonSolver()


# ------------------------------------------------------------------------------------------ helpers
def log_so3(rotation: np.ndarray) -> np.ndarray:
    """Rotation vector ``w`` with ``exp([w]x) = rotation`` (angle below pi)."""
    axis_sin = 0.5 * np.array(
        [rotation[2, 1] - rotation[1, 2], rotation[0, 2] - rotation[2, 0], rotation[1, 0] - rotation[0, 1]]
    )
    sin_angle = np.linalg.norm(axis_sin)
    angle = math.atan2(sin_angle, 0.5 * (np.trace(rotation) - 1.0))
    return axis_sin if sin_angle < 1e-300 else axis_sin * (angle / sin_angle)


def solve_with_tip_wrench(step: StepResult, newton: NewtonSolver, tip_wrench: np.ndarray) -> np.ndarray:
    """Disk frames of the equilibrium of ``step`` with ``tip_wrench`` added at disk n.

    Same problem (layout), same parameters (tensions, gravity, friction directions, locked lengths); Newton
    from ``step.x``.
    """
    problem = step_problem(step)
    p0 = step_parameters(problem, step)
    n = problem.robot.n_disks
    wrenches = problem.parameter_blocks.get(p0, "wrenches").reshape(n, 6)
    wrenches[n - 1] += tip_wrench
    p = problem.parameter_blocks.with_block(p0, "wrenches", wrenches)
    x, attempt = newton.attempt(problem, step.x, p)
    assert attempt.success, attempt
    return problem.frames(x)


def finite_difference_compliance(step: StepResult, newton: NewtonSolver, h_force: float, h_moment: float) -> np.ndarray:
    """Central differences of re-solved equilibria: ``dp = (p(+h) - p(-h)) / 2h``,
    ``dtheta = log(R(+h) R(-h)^T) / 2h`` (left, i.e. base-frame, rotation vector as in docs/model.md section 11)."""
    matrix = np.zeros((6, 6))
    for column in range(6):
        h = h_force if column < 3 else h_moment
        unit = np.zeros(6)
        unit[column] = h
        plus = solve_with_tip_wrench(step, newton, unit)[-1]
        minus = solve_with_tip_wrench(step, newton, -unit)[-1]
        matrix[:3, column] = (plus[:3, 3] - minus[:3, 3]) / (2.0 * h)
        matrix[3:, column] = log_so3(plus[:3, :3] @ minus[:3, :3].T) / (2.0 * h)
    return matrix


BLOCKS = {
    "dp/df": (slice(0, 3), slice(0, 3)),
    "dp/dm": (slice(0, 3), slice(3, 6)),
    "dtheta/df": (slice(3, 6), slice(0, 3)),
    "dtheta/dm": (slice(3, 6), slice(3, 6)),
}


def block_errors(approx: np.ndarray, exact: np.ndarray) -> dict[str, float]:
    """Per 3x3 block: max |approx - exact| / max |exact| (each block in its own units)."""
    return {
        name: float(np.max(np.abs(approx[rows, cols] - exact[rows, cols])) / np.max(np.abs(exact[rows, cols])))
        for name, (rows, cols) in BLOCKS.items()
    }


def asymmetry(block: np.ndarray) -> float:
    """``|A - A^T|_F / |A|_F``."""
    return float(np.linalg.norm(block - block.T) / np.linalg.norm(block))


def rot_z(angle: float) -> np.ndarray:
    c, s = math.cos(angle), math.sin(angle)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


# ------------------------------------------------------------------------------ 1. exact vs finite differences
# Step sizes. The nonlinearity scales of this robot are EI/L^2 ~ 0.019 N and EI/L ~ 4.6e-3 N m
# (EI = E (I_c + 3 I_b) ~ 1.11e-3 N m^2, L = 0.24 m). h_force = 1e-5 N and h_moment = L h_force = 2.4e-6 N m are
# ~5e-4 of those scales, so the central-difference truncation error, O((h/scale)^2) with an O(10) constant, is
# ~3e-8 relative (measured 3.3e-8 worst, unlocked bend; it is 3.3e-6 at h_force = 1e-4 N, only 3x under the
# tolerance, and falls 100x per decade of h as expected). Roundoff: Newton stops at |r| < 1e-12 (dimensionless),
# i.e. tip errors ~ L * 1e-12 / sigma_min ~ 1e-13 m against 2 h C ~ 1e-5 m, <~1e-8 relative (measured <~5e-10 at
# h = 1e-6 N). Both are far below the 1e-5 tolerance of the acceptance criterion.
H_FORCE = 1e-5  # [N]
H_MOMENT = SEED.length * H_FORCE  # [N m]
FD_TOLERANCE = 1e-5  # relative, per block, to the block's max-abs entry


@pytest.mark.parametrize("locking", FORMULATIONS)
@pytest.mark.parametrize("case", list(CASES))
def test_exact_compliance_matches_central_differences(solved, newton, case, locking):
    """Exact (implicit-function theorem) compliance == central differences of re-solved equilibria.

    Error measure: per 3x3 block (dp/df [m/N], dp/dm [m/(N m)], dtheta/df [rad/N], dtheta/dm [rad/(N m)]),
    max-abs error over the block's max-abs entry. Per block because the blocks have different units and
    magnitudes (dtheta/dm ~ 200 rad/(N m) against dp/df ~ 1 m/N here): a Frobenius norm of the whole matrix
    would be dominated by the rotational block and let a translational error 100x the tolerance pass. Not
    entry-wise, because planar states have entries that are zero up to rounding (1e-18).
    """
    step = solved(case, locking)
    assert step.residual_norm <= 1e-10
    exact = compliance(step)
    assert not exact.near_singular
    numeric = finite_difference_compliance(step, newton, H_FORCE, H_MOMENT)
    errors = block_errors(numeric, exact.matrix)
    print(f"\n{case} / {locking}: FD vs exact relative error per block "
          + ", ".join(f"{k} {v:.2e}" for k, v in errors.items()) + f"; cond {exact.jacobian_condition:.3g}")
    assert max(errors.values()) < FD_TOLERANCE, errors


def test_finite_difference_check_detects_a_wrong_rotation_convention(solved, newton):
    """The comparison can fail: the body-frame rotation vector (R^T dR instead of dR R^T) is rejected."""
    step = solved("case1")
    exact = compliance(step).matrix
    tip_rotation = step.disk_frames[-1, :3, :3]
    body = exact.copy()
    body[3:] = tip_rotation.T @ exact[3:]  # the same perturbation as a body-frame rotation vector
    numeric = finite_difference_compliance(step, newton, H_FORCE, H_MOMENT)
    errors = block_errors(numeric, body)
    assert errors["dtheta/df"] > 1e-2 and errors["dtheta/dm"] > 1e-2


def test_friction_case_really_has_friction(solved):
    """The friction state of the FD test is not frictionless: piece tensions vary along the tendons."""
    step = solved("case1_friction")
    pieces = step.tendon_tensions  # (n_tendons, n) [N]
    spread = (pieces.max(axis=1) - pieces.min(axis=1)) / step.tensions
    assert np.all(spread > 0.05), spread
    frictionless = solved("case1")
    assert np.linalg.norm(step.tip_position - frictionless.tip_position) > 1e-3


# ------------------------------------------------------------------------------ 2. Maxwell-Betti
def test_unlocked_translational_block_positive_definite(solved):
    """Unlocked, frictionless, no gravity, bent by one tendon: x^T C_tt x > 0 for every x (symmetric part SPD)."""
    block = compliance(solved("unlocked_bend")).translational
    eigenvalues = np.linalg.eigvalsh(0.5 * (block + block.T))
    print(f"\nunlocked bend: eigenvalues of sym(C[:3,:3]) {eigenvalues} m/N")
    assert eigenvalues.min() > 1e-3 * eigenvalues.max()


def test_unlocked_translational_block_symmetric_where_the_model_allows(solved, runner):
    """Maxwell-Betti: the dead-load translational block of a conservative system is symmetric.

    The target is 1e-8 on the bent, unlocked robot; docs/model.md's PCC balance (curvature from the moment
    about each subsegment's proximal disk) is not the energy-consistent discretisation, so a bent state
    carries an O(1/n) asymmetry (2.8e-2 at n = 16; see the next test, which checks that it halves when n
    doubles). What holds to 1e-8 is the straight robot, where the block is exactly symmetric; the bent state's
    symmetric part is positive definite (previous test).
    """
    straight = compliance(runner(seed_robot(lock_disks=())).run([], NO_GRAVITY).rest).translational
    assert asymmetry(straight) < 1e-8
    bent = asymmetry(compliance(solved("unlocked_bend")).translational)
    print(f"\nunlocked bend asymmetry {bent:.3e} (n = 16)")
    assert bent > 1e-8  # documents that the bent state is not symmetric in this model


def test_translational_asymmetry_is_a_discretisation_effect(runner):
    """Diagnostic for the asymmetry: it is O(1/n) and present under purely dead loads too.

    In the PCC model each subsegment's curvature follows the moment about its proximal disk (docs/model.md section 4),
    which is not the generalised force of the virtual-work (energy) discretisation, so the discrete compliance is
    not Maxwell-Betti symmetric; the asymmetry vanishes like 1/n. (Closed form at the straight state:
    dtheta_y/df_x = (1 + 1/n) L^2 / (2 EI) while dp_x/dm_y = L^2 / (2 EI); see the straight-robot test.)
    The dead-load case (bent by a dead tip force, no tension) shows the tendons' rule is not the cause.
    """
    measured = {}
    for n in (16, 32):
        robot = seed_robot(n_disks=n, lock_disks=())
        tau = robot.ninety_degree_tension()
        run = runner(robot)
        tendon = run.run([Step((), (tau, 0.0, 0.0))], NO_GRAVITY)
        dead = run.run([Step((), (0.0, 0.0, 0.0), loads=(PointWrench(n, force=(0.02, 0.0, 0.0)),))], NO_GRAVITY)
        assert tendon.success and dead.success
        measured[n] = (asymmetry(compliance(tendon.final).translational),
                       asymmetry(compliance(dead.final).translational))
    print(f"\nasymmetry of C[:3,:3] (tendon bend, dead-force bend): n=16 {measured[16]}, n=32 {measured[32]}")
    for kind in (0, 1):
        assert measured[16][kind] > 1e-3  # real, not rounding
        ratio = measured[16][kind] / measured[32][kind]
        assert 1.8 < ratio < 2.4, ratio  # halves when n doubles: first order in 1/n


# ------------------------------------------------------------------------------ 3. straight robot closed form
def test_straight_robot_compliance_closed_form(straight):
    """Straight unlocked robot: the model equals the closed form of its PCC discretisation.

    Linear at zero load (exact, no truncation): a lateral tip force F at distance a_j = L - (j-1) l from disk
    j-1 gives kappa_j = F a_j / EI (EI = E (I_c + 3 I_b); the rods' factor 1/(1 - r_b kappa.psi) is 1 at
    zero curvature). Subsegment j adds kappa_j l^2/2 from its own arc and kappa_j l (L - j l) from its rotation.
    With m = n - j + 1 (a_j = m l, L - j l = (m-1) l):

        delta = F l^3 / EI * sum_m m (m - 1/2) = F l^3 / EI * n (n+1) (4n-1) / 12
              = F L^3 / (3 EI) * (1 + 3/(4n) - 1/(4n^2))      (1.0458984375 for n = 16, +4.59 %)

    Likewise: a tip moment gives kappa = M/EI everywhere, so dtheta/dm = L/EI (bending) and L/(GJ) (twist),
    dp_x/dm_y = L^2/(2 EI) exactly; dtheta_y/df_x = sum kappa_j l / F = (1 + 1/n) L^2 / (2 EI).
    Axial: the backbone is inextensible and an axial force has no moment on the straight robot: C[2,2] = 0.
    Tolerance 1e-9 relative: linear algebra on an exactly linear problem (measured ~1e-16).
    """
    robot = SEED
    n, l, length = robot.n_disks, robot.subsegment_length, robot.length
    ei = robot.bending_stiffness_total
    gj = robot.shear_modulus * 2.0 * (robot.backbone_second_moment + robot.n_rods * robot.rods.second_moment)
    c = compliance(straight).matrix
    discrete = n * (n + 1) * (4 * n - 1) / 12.0 * l**3 / ei
    beam = length**3 / (3.0 * ei)
    print(f"\nstraight: C[0,0] {c[0, 0]:.12g} C[1,1] {c[1, 1]:.12g} m/N, discrete formula {discrete:.12g}, "
          f"L^3/(3EI) {beam:.12g}, ratio {c[0, 0] / beam:.12g} (derived {1 + 3 / (4 * n) - 1 / (4 * n * n)}), "
          f"C[2,2] {c[2, 2]:.3g}")
    np.testing.assert_allclose([c[0, 0], c[1, 1]], discrete, rtol=1e-9)
    np.testing.assert_allclose(c[0, 0] / beam, 1.0 + 3.0 / (4 * n) - 1.0 / (4 * n * n), rtol=1e-9)
    assert abs(c[2, 2]) < 1e-9 * c[0, 0]
    # rotations and couplings (signs: +x force bends towards +x, kx > 0, rotating the tip about +y)
    np.testing.assert_allclose([c[3, 3], c[4, 4]], length / ei, rtol=1e-9)
    np.testing.assert_allclose(c[5, 5], length / gj, rtol=1e-9)
    np.testing.assert_allclose([c[0, 4], -c[1, 3]], length**2 / (2.0 * ei), rtol=1e-9)
    np.testing.assert_allclose([c[4, 0], -c[3, 1]], (1.0 + 1.0 / n) * length**2 / (2.0 * ei), rtol=1e-9)
    # nothing else couples
    expected_nonzero = {(0, 0), (1, 1), (3, 3), (4, 4), (5, 5), (0, 4), (1, 3), (4, 0), (3, 1)}
    others = [abs(c[i, j]) for i in range(6) for j in range(6) if (i, j) not in expected_nonzero]
    assert max(others) < 1e-9 * c[0, 0]


# ------------------------------------------------------------------------------ 6. near-singular flag
def test_paper_formulation_flags_planar_singularity(runner):
    """``internal_moment_paper`` in a planar locked scene is exactly singular (docs/model.md section 6.4): the step
    fails to converge or ``compliance`` reports ``near_singular``."""
    robot = SEED
    steps = [Step((0,), (TAU90, 0.0, 0.0)), Step((0, 8), (TAU90, 0.0, 0.0))]
    result = runner(robot, "internal_moment_paper").run(steps, NO_GRAVITY)
    converged = result.success and len(result.steps) == 2
    if converged:
        comp = compliance(result.final)
        print(f"\ninternal_moment_paper planar: converged; near_singular {comp.near_singular}, "
              f"condition {comp.jacobian_condition:.3g}")
        assert comp.near_singular
        assert comp.jacobian_condition > 1e12
    else:
        print(f"\ninternal_moment_paper planar: did not converge: {result.final.message}")
    # the well-posed formulation is not flagged in the same scene
    good = runner(robot, "internal_moment").run(steps, NO_GRAVITY)
    assert good.success
    assert not compliance(good.final).near_singular


# ------------------------------------------------------------------------------ 7. symmetry and linearity
def test_straight_compliance_invariant_under_routing_symmetry(straight, runner):
    """Three tendons and three rods at 120 degrees: the straight robot's lateral compliance is isotropic,
    and rotating the whole routing by 120 degrees leaves the compliance unchanged (to 1e-9 relative)."""
    c = compliance(straight).matrix
    np.testing.assert_allclose(c[1, 1], c[0, 0], rtol=1e-9)
    np.testing.assert_allclose(c[3, 3], c[4, 4], rtol=1e-9)
    angle = 2.0 * math.pi / 3.0
    rotated = replace(
        SEED,
        tendons=tuple(replace(t, angle=t.angle + angle) for t in SEED.tendons),
        rods=replace(SEED.rods, angles=tuple(a + angle for a in SEED.rods.angles)),
    )
    rest = runner(rotated).run([], NO_GRAVITY).rest
    assert rest.success
    np.testing.assert_allclose(compliance(rest).matrix, c, rtol=0, atol=1e-9 * np.max(np.abs(c)))


def test_bent_compliance_rotates_with_the_tendon(runner, solved):
    """Bending with tendon k instead of tendon 0 (120 k degrees further) rotates the compliance:
    C_k = B C_0 B^T, B = diag(Rz(120 k), Rz(120 k)) (rods also sit at 120-degree spacing), to 1e-9 relative
    of max|C| (both states solved to |r| < 1e-10; measured ~5e-15)."""
    c0 = compliance(solved("unlocked_bend")).matrix
    tip0 = solved("unlocked_bend").tip_position
    for k in (1, 2):
        tensions = tuple(TAU90 if i == k else 0.0 for i in range(3))
        step = runner(SEED).run([Step((0,), tensions)], NO_GRAVITY).final
        assert step.success
        rz = rot_z(k * 2.0 * math.pi / 3.0)
        np.testing.assert_allclose(step.tip_position, rz @ tip0, atol=1e-9)
        b = np.kron(np.eye(2), rz)
        np.testing.assert_allclose(compliance(step).matrix, b @ c0 @ b.T, rtol=0, atol=1e-9 * np.max(np.abs(c0)))


def test_linearity_at_small_load(straight, newton):
    """A small lateral tip force F on the straight robot deflects it by C[0,0] F (1 + O(F^2)).

    The lateral deflection is odd in F, so the deviation from linear is cubic: measured
    delta/(C F) - 1 = -3.3e-6 at F = 1e-4 N (about (F / (EI/L^2))^2 / 10). Asserted: |deviation| < 1e-5 at
    1e-4 N, doubling F doubles the deflection to 1e-4, and the deviation grows 4x (3.6-4.4) when F doubles.
    """
    c00 = compliance(straight).matrix[0, 0]
    deviation, deflection = {}, {}
    for force in (1e-4, 2e-4):
        tip = solve_with_tip_wrench(straight, newton, np.array([force, 0, 0, 0, 0, 0]))[-1, :3, 3]
        deflection[force] = tip[0]
        deviation[force] = tip[0] / (c00 * force) - 1.0
        assert abs(tip[1]) < 1e-12
    print(f"\nlinearity: delta/(C F) - 1 = {deviation}")
    assert abs(deviation[1e-4]) < 1e-5
    assert abs(deflection[2e-4] / (2.0 * deflection[1e-4]) - 1.0) < 1e-4
    assert 3.6 < deviation[2e-4] / deviation[1e-4] < 4.4
