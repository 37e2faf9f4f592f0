"""Tests of the statics model itself (docs/model.md sections 2-6): straight state, 90 degree bend, symmetry,
small-deflection beam limit, exact Jacobians, an independent transcription of the residual, smooth
kinematics.

Problems are built once per session (``build_statics_problem`` is cached; see ``helpers``).
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from helpers import (
    FORMULATIONS,
    GRAVITY,
    NO_GRAVITY,
    TAU1,
    TAU2,
    problem,
    robot,
    rotate_frames,
    sequence,
    solve,
    straight_portion_lengths,
    tip_bending_angle,
)
from tdcr_nlp.loading import Step
from tdcr_nlp.model.problem import ModelOptions, build_statics_problem
from tdcr_nlp.solve.backends import residual_norm

LOCK_LAYOUTS = ((), (0, 8))


def _parameters(prob, tensions=(0.0, 0.0, 0.0), gravity=NO_GRAVITY, locked_lengths=None, **kw):
    if locked_lengths is None and prob.portions:
        locked_lengths = straight_portion_lengths(prob)
    return prob.parameters(tensions=np.asarray(tensions, float), gravity=np.asarray(gravity, float),
                           locked_lengths=locked_lengths, **kw)


# ------------------------------------------------------------------------------ 1. straight state
@pytest.mark.parametrize("layout", LOCK_LAYOUTS, ids=["unlocked", "locked_0_8"])
@pytest.mark.parametrize("locking", FORMULATIONS)
def test_zero_load_straight_state_is_exact_equilibrium(locking, layout):
    prob = problem(locking, layout)
    p = _parameters(prob)
    x0 = np.zeros(prob.n_x)
    # Exactly zero: every load vanishes and ell* is computed by the very same chord sums at x = 0.
    r = prob.residual(x0, p).full().ravel()
    assert np.all(r == 0.0), f"max |r| = {np.max(np.abs(r))}"

    sol = solve(prob, p, x0)
    assert sol.success
    assert np.all(sol.x == 0.0), "Newton moved away from an exact root"
    tip = prob.frames(sol.x)[-1]
    assert tip[0, 3] == 0.0 and tip[1, 3] == 0.0
    # z is a sum of n equal floats l = L/n: equal to L up to a few ulps of L.
    assert tip[2, 3] == pytest.approx(robot().length, abs=1e-15)
    np.testing.assert_array_equal(tip[:3, :3], np.eye(3))


@pytest.mark.parametrize("layout", LOCK_LAYOUTS, ids=["unlocked", "locked_0_8"])
@pytest.mark.parametrize("locking", FORMULATIONS)
def test_zero_load_newton_returns_to_straight_from_perturbed_start(locking, layout):
    prob = problem(locking, layout)
    p = _parameters(prob)
    rng = np.random.default_rng(1)
    x0 = 0.2 * rng.standard_normal(prob.n_x) * prob.x_scale  # curvatures ~ 0.2/L, moments ~ 0.2 M_s
    sol = solve(prob, p, x0)
    assert sol.success, sol.message
    # Residual <= 1e-10 with a stiffness of order 0.1 (dimensionless) leaves |x| / x_scale < ~1e-9.
    assert prob.scaled_norm(sol.x) < 1e-9
    tip = prob.frames(sol.x)[-1, :3, 3]
    np.testing.assert_allclose(tip, [0.0, 0.0, robot().length], atol=1e-10)


# ------------------------------------------------------------------------------ 2. 90 degree bend
def test_ninety_degree_tension_bends_tip_about_ninety_degrees():
    rob = robot()
    i_c = rob.backbone_second_moment
    i_b = rob.rods.second_moment
    tau = math.pi * rob.youngs_modulus * (i_c + 3 * i_b) / (2 * rob.length * rob.tendons[0].radius)
    assert rob.ninety_degree_tension() == pytest.approx(tau, rel=1e-14)
    prob = problem("internal_moment", ())
    sol = solve(prob, _parameters(prob, (tau, 0.0, 0.0)))
    assert sol.success, sol.message
    frames = prob.frames(sol.x)
    angle = math.degrees(tip_bending_angle(frames))
    assert angle == pytest.approx(90.0, rel=0.05)  # seed VI-C: "about" 90 degrees
    # the tendon at 0 deg bends the robot towards +x, in the x-z plane
    tip = frames[-1, :3, 3]
    assert tip[0] > 0.1 and abs(tip[1]) < 1e-12


# ------------------------------------------------------------------------------ 3. symmetry
# Rotating the robot rigidly by +120 deg about the base z axis maps the tendon hole at psi to psi + 120 deg
# (tendon 0 -> position of tendon 1, 1 -> 2, 2 -> 0) and the rod set {60, 180, 300} onto itself; gravity
# along z and the disk masses are invariant. So if tensions t give shape S, the tensions t' with
# t'_1 = t_0, t'_2 = t_1, t'_0 = t_2, i.e. t' = (t2, t0, t1) = np.roll(t, 1), give Rz(+120) S.
SYMMETRY_TENSIONS = np.array([1.31, 0.42, 0.77])
SHIFTS = [(1, +120.0), (-1, -120.0)]


def _assert_rotated(frames, frames_shifted, angle_deg):
    expected = rotate_frames(frames, math.radians(angle_deg))
    # Solves converge to |r| ~ 1e-14; shapes are then accurate to ~1e-13 m, far inside 1e-9.
    np.testing.assert_allclose(frames_shifted[:, :3, 3], expected[:, :3, 3], atol=1e-9, rtol=0)
    np.testing.assert_allclose(frames_shifted[:, :3, :3], expected[:, :3, :3], atol=1e-9, rtol=0)


@pytest.mark.parametrize("gravity", [NO_GRAVITY, GRAVITY], ids=["no_gravity", "gravity"])
@pytest.mark.parametrize("shift,angle", SHIFTS, ids=["roll+1", "roll-1"])
def test_tendon_shift_rotates_unlocked_shape(shift, angle, gravity):
    prob = problem("internal_moment", ())
    shapes = []
    for tensions in (SYMMETRY_TENSIONS, np.roll(SYMMETRY_TENSIONS, shift)):
        sol = solve(prob, _parameters(prob, tensions, gravity), fallback=("least_squares",))
        assert sol.success, sol.message
        shapes.append(prob.frames(sol.x))
    assert np.linalg.norm(shapes[0][-1, :2, 3]) > 0.05  # a real bend (5 cm off axis), not a trivial check
    _assert_rotated(shapes[0], shapes[1], angle)
    # and the wrong direction does not match (the test can tell +120 from -120)
    wrong = rotate_frames(shapes[0], math.radians(-angle))
    assert np.max(np.abs(wrong[:, :3, 3] - shapes[1][:, :3, 3])) > 1e-3


@pytest.mark.parametrize("mu", [0.0, 0.2], ids=["frictionless", "friction"])
@pytest.mark.parametrize("locking", FORMULATIONS)
def test_tendon_shift_rotates_locked_sequence_with_gravity(locking, mu):
    t_a = SYMMETRY_TENSIONS
    t_b = np.array([0.55, 1.9, 0.49])
    results = []
    for shift in (0, 1):
        # lock, change tensions (some pulled, some released: the friction directions permute too), go back
        steps = (
            Step((0,), tuple(np.roll(t_a, shift))),
            Step((0, 8), tuple(np.roll(t_b, shift))),
            Step((0, 8), tuple(np.roll(t_a, shift))),
        )
        res = sequence(steps, locking, GRAVITY, robot(friction_coefficient=mu))
        assert res.success, [s.message for s in res.steps]
        results.append(res)
    for step, step_shifted in zip(results[0].steps, results[1].steps, strict=True):
        _assert_rotated(step.disk_frames, step_shifted.disk_frames, +120.0)
    # the locked step really changed the shape (the lock matters for the check)
    assert np.linalg.norm(results[0].steps[1].tip_position - results[0].steps[0].tip_position) > 1e-2


# ------------------------------------------------------------------------------ 4. beam limit
# Tip force F along +x at disk n, straight robot, no gravity, no tension. Moment balance of subsegment j about
# its proximal disk O_{j-1} (docs/model.md section 4), linearised: the arm from O_{j-1} to the tip is L - (j-1) l,
# so EI kx_j = F (L - (j-1) l), kappa_j = F l (n - j + 1) / EI (EI = E I_total: the rod factor
# 1/(1 - r_b k cos psi) adds only O(k^2) because sum cos psi_b = 0).
# Small-angle tip deflection: subsegment j contributes its own arc deflection kappa_j l^2 / 2 plus its end
# rotation kappa_j l carried over the remaining length (n - j) l:
#     delta_n = sum_j kappa_j l^2 (n - j + 1/2) = (F l^3 / EI) sum_{m=1..n} m (m - 1/2)
#             = (F l^3 / EI) n (n + 1) (4 n - 1) / 12
#             = F L^3 / (3 EI) * (n + 1)(4 n - 1) / (4 n^2) = F L^3/(3 EI) * (1 + 3/(4 n) - 1/(4 n^2)).
# The PCC discretisation (curvature frozen at the proximal-disk value on each subsegment) thus overestimates
# the continuum deflection by 3/(4n) - 1/(4n^2): 4.59 % for n = 16, 17.2 % for n = 4, i.e. O(1/n).


def _discrete_gap(n):
    return 3.0 / (4 * n) - 1.0 / (4 * n * n)


def _tip_deflection(prob, force):
    n = prob.robot.n_disks
    wrenches = np.zeros((n, 6))
    wrenches[n - 1, 0] = force
    sol = solve(prob, _parameters(prob, wrenches=wrenches))
    assert sol.success, sol.message
    return prob.frames(sol.x)[-1, :3, 3], sol


@pytest.mark.parametrize("n_disks", [16, 4, pytest.param(48, marks=pytest.mark.slow)])
def test_small_tip_force_matches_discrete_cantilever_formula(n_disks):
    rob = robot() if n_disks == 16 else robot(n_disks=n_disks, lock_disks=(0, n_disks))
    prob = problem("internal_moment", (), rob)
    ei, length, n = rob.bending_stiffness_total, rob.length, rob.n_disks
    sub = length / n
    force = 1e-3  # [N]
    theta_tip = force * length**2 / (2 * ei)  # ~0.026 rad for the seed robot

    # the closed form above, checked against the explicit sum it came from
    kappa = force * (length - np.arange(n) * sub) / ei  # kappa_j, j = 1..n
    rotation_before = np.concatenate([[0.0], np.cumsum(kappa * sub)[:-1]])  # slope at disk j-1
    # sum over subsegments: own arc deflection + (slope at its proximal disk) * its length
    explicit = np.sum(kappa * sub**2 / 2 + rotation_before * sub)
    continuum = force * length**3 / (3 * ei)
    discrete = continuum * (n + 1) * (4 * n - 1) / (4 * n * n)
    assert explicit == pytest.approx(discrete, rel=1e-12)
    assert discrete / continuum - 1 == pytest.approx(_discrete_gap(n), rel=1e-12)

    tip, sol = _tip_deflection(prob, force)
    # (a) the model is the discrete formula up to the geometric nonlinearity, O(theta_tip^2) relative
    #     (measured ~theta^2/2 = 3.3e-4 at n = 16); 1.5 theta^2 ~ 1e-3 bounds it.
    nonlinear = 1.5 * theta_tip**2
    assert tip[0] == pytest.approx(discrete, rel=nonlinear)
    q, _ = prob.split_x(sol.x)
    np.testing.assert_allclose(q[:, 0], kappa, rtol=nonlinear, atol=0)  # kappa_j = F (L - (j-1) l)/EI
    np.testing.assert_allclose(q[:, 1:], 0.0, atol=1e-12)
    # (b) the gap to F L^3/(3EI) is the O(1/n) discretisation error derived above
    gap = tip[0] / continuum - 1
    assert gap == pytest.approx(_discrete_gap(n), abs=nonlinear * (1 + _discrete_gap(n)))
    assert 0 < gap < _discrete_gap(n) + nonlinear


def test_small_tip_force_deflection_is_linear_to_second_order():
    prob = problem("internal_moment", ())
    force = 1e-3
    d = {f: _tip_deflection(prob, f)[0][0] for f in (force / 2, force, 2 * force)}
    # delta(F) is odd in F: delta = a F + b F^3, so delta(2F)/(2 delta(F)) - 1 = 3 b F^2 / a + O(F^4).
    err_full = d[2 * force] / (2 * d[force]) - 1
    err_half = d[force] / (2 * d[force / 2]) - 1
    assert abs(err_full) < 2e-3  # ~3 * theta_tip^2 / 2 with theta_tip = 0.026 rad
    # O(F^2): halving F divides the deviation from linearity by 4 (to 5 %: the O(F^4) term)
    assert err_full / err_half == pytest.approx(4.0, rel=0.05)


# ------------------------------------------------------------------------------ 5. exact Jacobian
JACOBIAN_CASES = [
    ("internal_moment", 0.0, NO_GRAVITY),
    ("rod_axial", 0.0, GRAVITY),
    ("internal_moment", 0.2, GRAVITY),
    ("rod_axial", 0.2, GRAVITY),
]


def _random_locked_state(prob, seed):
    """A bent, twisted state (some subsegments above the series switch k l = 0.1) and parameters."""
    rng = np.random.default_rng(seed)
    n = prob.robot.n_disks
    q = np.column_stack([rng.uniform(-9, 9, n), rng.uniform(-9, 9, n), rng.uniform(-1, 1, n)])  # [1/m]
    moments = rng.uniform(-1, 1, (len(prob.portions), prob.n_moment_components)) * 2e-3  # [N m]
    x = np.concatenate([q.ravel(), moments.ravel()])
    sub = prob.rod_lengths_per_subsegment(x)
    ell = np.array([sub[a:b].sum(axis=0) for a, b in prob.portions])
    ell_star = ell * (1 + 2e-4 * rng.standard_normal(ell.shape))  # rods strained ~2e-4: forces of a few N
    direction = np.array([1.0, -1.0, 0.3])  # pull, release, in between (continuation values)
    return x, ell_star, rng.uniform(0.3, 3.0, 3), direction


@pytest.mark.parametrize("locking,mu,gravity", JACOBIAN_CASES,
                         ids=["im", "ra_gravity", "im_friction_gravity", "ra_friction_gravity"])
def test_residual_jacobian_matches_central_differences(locking, mu, gravity):
    rob = robot(friction_coefficient=mu)
    prob = problem(locking, (0, 8), rob)
    x, ell_star, tensions, direction = _random_locked_state(prob, seed=7)
    wrenches = np.zeros((rob.n_disks, 6))
    wrenches[-1] = [0.01, -0.02, 0.005, 1e-4, 0.0, -2e-4]
    p = _parameters(prob, tensions, gravity, ell_star, wrenches=wrenches, friction_direction=direction)
    jac, r = prob.residual_jacobian(x, p)
    jac = jac.full()
    assert np.all(np.isfinite(jac))
    if locking == "rod_axial":
        forces = prob.rod_forces(x, p).full()
        assert np.max(np.abs(forces)) > 0.1  # the rod forces are really active
    if mu > 0:
        t = prob.tendon_piece_tensions(x, p).full()
        assert np.ptp(t[0]) > 0.1  # friction really changes the piece tensions
    # Central differences with h_i = 1e-4 x_scale_i (curvatures ~4e-4 1/m, moments ~5e-7 N m). Truncation
    # h^2 r'''/6 is ~1e-11 here. Rounding is eps |r| / h, amplified for rod_axial: each rod length is a sum of
    # 80 chord norms (rounding ~1e-17 m) multiplied by E A_b / ell* ~ 1e5 N/m, which gives ~3e-9 at this h
    # (measured: the error grows as 1/h below h = 1e-4, and as h^2 above 1e-3). Columns of J are >= ~0.19
    # in max-norm, so a tolerance of 1e-7 times each column's max-norm leaves a factor ~20 (rod_axial) to
    # ~1000 (internal_moment), while a wrong term in J would be of the order of the column itself.
    fd = np.zeros_like(jac)
    for i in range(prob.n_x):
        h = 1e-4 * prob.x_scale[i]
        step = np.zeros(prob.n_x)
        step[i] = h
        fd[:, i] = (prob.residual(x + step, p).full().ravel() - prob.residual(x - step, p).full().ravel()) / (2 * h)
    column_scale = np.max(np.abs(jac), axis=0)
    assert np.all(column_scale > 0.1)
    assert np.all(np.abs(jac - fd) <= 1e-7 * column_scale), np.max(np.abs(jac - fd) / column_scale)
    # and the second output is the residual itself
    np.testing.assert_array_equal(r.full(), prob.residual(x, p).full())


@pytest.mark.parametrize("locking,mu,gravity", JACOBIAN_CASES,
                         ids=["im", "ra_gravity", "im_friction_gravity", "ra_friction_gravity"])
def test_residual_parameter_direction_matches_central_differences(locking, mu, gravity):
    """dr/dp along a load direction (used by the continuation predictor and the compliance)."""
    rob = robot(friction_coefficient=mu)
    prob = problem(locking, (0, 8), rob)
    x, ell_star, tensions, direction = _random_locked_state(prob, seed=11)
    p = _parameters(prob, tensions, gravity, ell_star, friction_direction=direction)
    rng = np.random.default_rng(12)
    blocks = prob.parameter_blocks
    dp = np.zeros(prob.n_p)
    # a mixed load change, each block at its natural size: N, m/s^2, N and N m, m, Pa
    dp[blocks.slices["tensions"]] = rng.uniform(-1, 1, 3)
    dp[blocks.slices["gravity"]] = rng.uniform(-5, 5, 3)
    dp[blocks.slices["wrenches"]] = 1e-2 * rng.standard_normal(6 * rob.n_disks)
    dp[blocks.slices["locked_lengths"]] = 1e-5 * rng.standard_normal(ell_star.size)
    dp[blocks.slices["youngs_modulus"]] = 1e9
    directional = prob.residual_parameter_direction(x, p, dp).full().ravel()
    full = prob.residual_parameter_jacobian(x, p).full() @ dp
    # the same derivative two ways (forward mode and the full Jacobian): equal to rounding
    np.testing.assert_allclose(directional, full, rtol=1e-10, atol=1e-12 * np.max(np.abs(full)))
    # central differences along dp with h = 1e-4: r is smooth in p (polynomial in tensions and loads,
    # rational in ell* and E), truncation ~h^2 and rounding ~1e-16 |r| / h ~ 1e-12; 1e-6 of max|dr| is ample.
    h = 1e-4
    fd = (prob.residual(x, p + h * dp).full().ravel() - prob.residual(x, p - h * dp).full().ravel()) / (2 * h)
    scale = np.max(np.abs(directional))
    assert scale > 1e-3
    np.testing.assert_allclose(directional, fd, rtol=0, atol=1e-6 * scale)


# ------------------------------------------------------------------------------ 7. independent transcription
# A direct NumPy transcription of docs/model.md sections 2-6 (Rodrigues' formula instead of the series, the plain
# hole angle instead of the smoothed one, explicit load sums): the library's residual must be the same function.


def _skew(v):
    return np.array([[0, -v[2], v[1]], [v[2], 0, -v[0]], [-v[1], v[0], 0]])


def _expm_so3(w):
    """exp([w]x) by Rodrigues' formula (w not tiny in the tests)."""
    theta = np.linalg.norm(w)
    if theta == 0:
        return np.eye(3)
    k = _skew(w / theta)
    return np.eye(3) + math.sin(theta) * k + (1 - math.cos(theta)) * k @ k


def _arc(q, s):
    """docs/model.md section 2: R = exp(s [(-ky, kx, 0)]x) Rz(eps s), p = (kx s^2 C, ky s^2 C, s S)."""
    kx, ky, eps = q
    theta = s * math.hypot(kx, ky)
    c = (1 - math.cos(theta)) / theta**2 if theta > 0 else 0.5
    sn = math.sin(theta) / theta if theta > 0 else 1.0
    ce, se = math.cos(eps * s), math.sin(eps * s)
    rz = np.array([[ce, -se, 0], [se, ce, 0], [0, 0, 1]])
    rot = _expm_so3(s * np.array([-ky, kx, 0.0])) @ rz
    return rot, np.array([kx * s * s * c, ky * s * s * c, s * sn])


def _unit(v):
    return v / np.linalg.norm(v)


def _angle(a, b):
    return math.atan2(np.linalg.norm(np.cross(a, b)), float(np.dot(a, b)))


def reference_residual(rob, locking, layout, x, tensions, gravity, wrenches, locked_lengths, direction, w=10):
    """An independent NumPy transcription of docs/model.md sections 2-6 (dimensionless residual)."""
    n, l, L = rob.n_disks, rob.subsegment_length, rob.length
    rods = rob.rods
    locks = sorted(set(layout))
    portions = [(locks[i], locks[i + 1]) for i in range(len(locks) - 1)]
    n_m = 2 if locking == "internal_moment" else 0
    q = np.asarray(x[: 3 * n]).reshape(n, 3)
    m_int = np.asarray(x[3 * n :]).reshape(len(portions), n_m) if n_m else np.zeros((len(portions), 0))
    rel = [_arc(q[j], l) for j in range(n)]
    Q, O = [np.eye(3)], [np.zeros(3)]
    for j in range(n):
        Q.append(Q[j] @ rel[j][0])
        O.append(O[j] + Q[j] @ rel[j][1])
    z = [Qj[:, 2] for Qj in Q]

    def hole(j, angle, radius):
        return O[j] + Q[j] @ np.array([radius * math.cos(angle), radius * math.sin(angle), 0.0])

    loads = [[] for _ in range(n + 1)]  # (point, force) per disk
    moments = [np.zeros(3) for _ in range(n + 1)]
    mu = rob.friction_coefficient
    for k, tendon in enumerate(rob.tendons):
        e = tendon.end_disk
        h = [hole(j, tendon.angle, tendon.radius) for j in range(e + 1)]
        t = [None] + [tensions[k]] * e  # t[j]: piece j
        if mu > 0:
            incoming, t_in = np.array([0.0, 0.0, 1.0]), tensions[k]
            for j in range(e):  # holes 0..e-1 the tendon passes
                outgoing = _unit(h[j + 1] - h[j])
                t[j + 1] = t_in * math.exp(-direction[k] * mu * _angle(incoming, outgoing))
                t_in, incoming = t[j + 1], outgoing
        for j in range(1, e + 1):
            f = t[j] * _unit(h[j - 1] - h[j])
            if j < e:
                f = f + t[j + 1] * _unit(h[j + 1] - h[j])
                f = f - np.dot(z[j], f) * z[j] - (t[j] - t[j + 1]) * z[j]
            loads[j].append((h[j], f))
    masses = rob.disk_masses
    for j in range(1, n + 1):
        loads[j].append((O[j], masses[j - 1] * np.asarray(gravity)))
        loads[j].append((O[j], wrenches[j - 1, :3]))
        moments[j] = moments[j] + wrenches[j - 1, 3:]

    # rod lengths per subsegment, w chords
    def rod_lengths(j):
        out = []
        for angle in rods.angles:
            b = np.array([rods.radius * math.cos(angle), rods.radius * math.sin(angle), 0.0])
            pts = [b]
            for m in range(1, w + 1):
                r_s, p_s = _arc(q[j], m * l / w)
                pts.append(p_s + r_s @ b)
            out.append(sum(np.linalg.norm(pts[m] - pts[m - 1]) for m in range(1, w + 1)))
        return np.array(out)

    sub = np.array([rod_lengths(j) for j in range(n)])
    ell = np.array([sub[a:b].sum(axis=0) for a, b in portions]).reshape(len(portions), rods.count)
    ell_star = np.asarray(locked_lengths).reshape(len(portions), rods.count)
    if locking == "rod_axial":
        for i, (a, b) in enumerate(portions):
            for k, angle in enumerate(rods.angles):
                f = rob.youngs_modulus * rods.area * (ell[i, k] - ell_star[i, k]) / ell_star[i, k]
                g = {j: hole(j, angle, rods.radius) for j in range(a, b + 1)}
                for j in range(max(a, 1), b + 1):
                    vec = np.zeros(3)
                    if j > a:
                        vec = vec + f * _unit(g[j - 1] - g[j])
                    if j < b:
                        vec = vec + f * _unit(g[j + 1] - g[j])
                    if a < j < b:
                        vec = vec - np.dot(z[j], vec) * z[j]
                    loads[j].append((g[j], vec))

    E, G = rob.youngs_modulus, rob.shear_modulus
    i_c, i_b = rob.backbone_second_moment, rods.second_moment
    j_total = 2 * i_c + rods.count * 2 * i_b
    scale = rob.bending_stiffness_total / L
    rows = []
    for j in range(1, n + 1):
        m_net = np.zeros(3)
        for i in range(j, n + 1):
            for point, force in loads[i]:
                m_net = m_net + np.cross(point - O[j - 1], force)
            m_net = m_net + moments[i]
        m_net = Q[j - 1].T @ m_net
        kx, ky, eps = q[j - 1]
        factor = i_c + sum(i_b / (1 - rods.radius * (kx * math.cos(a) + ky * math.sin(a))) for a in rods.angles)
        r_j = rel[j - 1][0]
        m_el = E * factor * np.array([-ky, kx, 0.0]) + G * j_total * eps * r_j[:, 2]
        row = m_el - m_net
        for i, (a, b) in enumerate(portions):
            if a < j <= b and n_m:
                row = row + r_j @ np.array([m_int[i, 0], m_int[i, 1], 0.0])
        rows.append(row / scale)
    if n_m:
        c = np.cos(rods.angles)
        s = np.sin(rods.angles)
        for i in range(len(portions)):
            d = ell[i] - ell_star[i]
            rows.append(np.array([d @ c, d @ s]) / L)
    return np.concatenate(rows)


REFERENCE_CASES = [
    ("internal_moment", (0, 8), 0.0),
    ("internal_moment", (0, 4, 12), 0.0),
    ("rod_axial", (0, 4, 12), 0.0),
    ("rod_axial", (0, 8), 0.2),
    ("internal_moment", (), 0.2),
]


@pytest.mark.parametrize("locking,layout,mu", REFERENCE_CASES,
                         ids=["im_0_8", "im_0_4_12", "ra_0_4_12", "ra_0_8_friction", "unlocked_friction"])
def test_residual_matches_independent_transcription_of_model(locking, layout, mu):
    rob = robot(friction_coefficient=mu)
    # with friction: hole-angle smoothing d = 1e-12 rad (the default 1e-6 changes each capstan factor by
    # ~mu d); without friction the default options, whose built problems are shared with the other tests
    options = ModelOptions(locking=locking, friction_smoothing=1e-12) if mu > 0 else ModelOptions(locking=locking)
    prob = build_statics_problem(rob, options, layout)
    rng = np.random.default_rng(3)
    n = rob.n_disks
    q = np.column_stack([rng.uniform(-9, 9, n), rng.uniform(-9, 9, n), rng.uniform(-1, 1, n)])
    moments = rng.uniform(-1, 1, (len(prob.portions), prob.n_moment_components)) * 2e-3
    x = np.concatenate([q.ravel(), moments.ravel()])
    sub = prob.rod_lengths_per_subsegment(x)
    ell = np.array([sub[a:b].sum(axis=0) for a, b in prob.portions]).reshape(len(prob.portions), rob.n_rods)
    ell_star = ell * (1 + 2e-4 * rng.standard_normal(ell.shape))
    tensions = rng.uniform(0.3, 3.0, 3)
    gravity = np.array([0.3, -2.0, -9.81])
    wrenches = np.zeros((n, 6))
    wrenches[-1] = [0.01, -0.02, 0.005, 1e-4, 0.0, -2e-4]
    wrenches[5] = [0.0, 0.03, 0.0, 0.0, 2e-4, 0.0]
    direction = np.array([1.0, -1.0, 0.3])
    p = prob.parameters(tensions=tensions, gravity=gravity, wrenches=wrenches, locked_lengths=ell_star,
                        friction_direction=direction)
    r = prob.residual(x, p).full().ravel()
    expected = reference_residual(rob, locking, layout, x, tensions, gravity, wrenches, ell_star, direction,
                                  w=prob.options.rod_points)
    assert r.shape == expected.shape
    assert np.max(np.abs(expected)) > 1.0  # a state far from equilibrium: every term matters
    # |r| ~ 3; rounding is ~1e-14, amplified to ~1e-12 for rod_axial (rod lengths times E A_b / ell*) and
    # the residual smoothing of the hole angle is ~d = 1e-12 rad: 1e-10 leaves a factor > 10.
    np.testing.assert_allclose(r, expected, rtol=0, atol=1e-10)


# ------------------------------------------------------------------------------ 6. smooth kinematics
@pytest.mark.parametrize("locking,mu", [("internal_moment", 0.0), ("rod_axial", 0.0),
                                        ("internal_moment", 0.2), ("rod_axial", 0.2)])
def test_jacobian_finite_at_straight_state(locking, mu):
    rob = robot(friction_coefficient=mu)
    prob = problem(locking, (0, 8), rob)
    p = _parameters(prob, TAU1, GRAVITY)
    jac, r = prob.residual_jacobian(np.zeros(prob.n_x), p)
    assert np.all(np.isfinite(jac.full())) and np.all(np.isfinite(r.full()))
    pose, jpose = prob.tip_pose_jacobian(np.zeros(prob.n_x))
    assert np.all(np.isfinite(jpose.full()))
    # at x = 0 the derivative of the tip position along kx_j is the small-angle lever (L - (j - 1/2) l) l
    rob_l = rob.subsegment_length
    d_tip_x = jpose.full()[0, 0 : 3 * rob.n_disks : 3]
    expected = (rob.length - (np.arange(rob.n_disks) + 0.5) * rob_l) * rob_l
    np.testing.assert_allclose(d_tip_x, expected, rtol=1e-12)
    # Newton from exactly straight with a tension is well defined (no NaN, converges)
    sol = solve(prob, p)
    assert sol.success, sol.message


def test_frames_orthonormal_at_random_state():
    prob = problem("internal_moment", (0, 8))
    rng = np.random.default_rng(3)
    for _ in range(3):
        x = rng.uniform(-10, 10, prob.n_x)
        frames = prob.frames(x)
        assert frames.shape == (prob.robot.n_disks + 1, 4, 4)
        np.testing.assert_array_equal(frames[0], np.eye(4))
        rot = frames[:, :3, :3]
        eye = np.broadcast_to(np.eye(3), rot.shape)
        # 16 chained products of rotations: round-off ~16 * 1e-16
        np.testing.assert_allclose(np.einsum("jba,jbc->jac", rot, rot), eye, atol=1e-13)
        np.testing.assert_allclose(np.linalg.det(rot), 1.0, atol=1e-13)
        np.testing.assert_array_equal(frames[:, 3, :], np.tile([0.0, 0.0, 0.0, 1.0], (len(frames), 1)))
        # inextensible backbone: each chord |O_j - O_{j-1}| = l S(theta) * ... <= l
        chords = np.linalg.norm(np.diff(frames[:, :3, 3], axis=0), axis=1)
        assert np.all(chords <= prob.robot.subsegment_length * (1 + 1e-12))


def test_residual_norm_helper_is_max_norm():
    prob = problem("internal_moment", ())
    p = _parameters(prob, TAU2)
    x = np.full(prob.n_x, 0.5)
    r = prob.residual(x, p).full().ravel()
    assert residual_norm(prob, x, p) == np.max(np.abs(r))
