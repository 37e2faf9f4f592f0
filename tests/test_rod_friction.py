"""Coulomb friction of the locked passive rods at the disk holes (docs/model.md section 3.5): nothing changes at
mu_rod = 0, the rows and loads equal an independent NumPy transcription of section 3.5, a solved state carries
the rod forces its stick-slip state implies (recomputed here from the documented formulas) with sliding holes on
their cone and stuck ones inside it, and the scenario key with its bad input."""

from __future__ import annotations

import math
from dataclasses import replace
from functools import cache

import numpy as np
import pytest
import yaml

from helpers import scenario_problems
from test_model import reference_residual
from tdcr_nlp.analysis.sequence import run_sequence, step_parameters, step_problem
from tdcr_nlp.cli import main
from tdcr_nlp.errors import ModelError
from tdcr_nlp.loading import Environment, PointWrench, Step
from tdcr_nlp.model.problem import ModelOptions, build_statics_problem
from tdcr_nlp.robot import seed_robot
from tdcr_nlp.scenario import parse_scenario

GRAVITY = Environment((0.0, 0.0, -9.81))
# hole-angle and normal-force smoothing 1e-12 (the default 1e-6 moves a cone by ~mu 1e-6 F_s): the formulas
# below use the plain magnitude
ROD_AXIAL = ModelOptions(locking="rod_axial", friction_smoothing=1e-12)
LAYOUT = (0, 4, 8)


def robot(mu_rod: float):
    return replace(seed_robot(n_disks=8, lock_disks=LAYOUT), rod_friction_coefficient=mu_rod)


def scene_steps(rob):
    """Bent unlocked, locked at (0, 4, 8), then the tensions turn the bend and a tip force pushes sideways."""
    tau = rob.ninety_degree_tension()
    return [Step((), (0.3 * tau, 1.2 * tau, 0.3 * tau)), Step(LAYOUT, (0.3 * tau, 1.2 * tau, 0.3 * tau)),
            Step(LAYOUT, (1.2 * tau, 0.3 * tau, 0.3 * tau), loads=(PointWrench(8, (0.0, 0.1, 0.0)),))]


@cache
def sequence(mu_rod: float):
    rob = robot(mu_rod)
    return run_sequence(rob, scene_steps(rob), GRAVITY, ROD_AXIAL)


# ------------------------------------------------------------------ the documented formulas, in NumPy
def arc(q, s):
    """docs/model.md section 2: ``R = exp(s [(-ky, kx, 0)]x) Rz(eps s)``, ``p = (kx s^2 f2, ky s^2 f2, s f1)``."""
    kx, ky, eps = q
    w = s * np.array([-ky, kx, 0.0])
    theta = float(np.linalg.norm(w))
    k = np.array([[0, -w[2], w[1]], [w[2], 0, -w[0]], [-w[1], w[0], 0]]) / theta
    bend = np.eye(3) + math.sin(theta) * k + (1 - math.cos(theta)) * k @ k
    twist = np.array([[math.cos(eps * s), -math.sin(eps * s), 0], [math.sin(eps * s), math.cos(eps * s), 0], [0, 0, 1]])
    f1, f2 = math.sin(theta) / theta, (1 - math.cos(theta)) / theta**2
    return bend @ twist, np.array([kx * s * s * f2, ky * s * s * f2, s * f1])


def frames_of(rob, q):
    """Disk rotations and origins (docs/model.md section 2) of the curvatures ``q`` (n, 3)."""
    rotations, origins = [np.eye(3)], [np.zeros(3)]
    for j in range(rob.n_disks):
        r_j, p_j = arc(q[j], rob.subsegment_length)
        origins.append(origins[j] + rotations[j] @ p_j)
        rotations.append(rotations[j] @ r_j)
    return rotations, origins


def rod_holes(rob, rotations, origins):
    """``g[k][j]``: the hole of rod ``k`` on disk ``j`` (base frame)."""
    rods = rob.rods
    return [[origins[j] + rotations[j] @ np.array([rods.radius * math.cos(a), rods.radius * math.sin(a), 0.0])
             for j in range(rob.n_disks + 1)] for a in rods.angles]


def unit(v):
    return v / np.linalg.norm(v)


def rod_disk_force(rob, g, z, f, j, clamped):
    """Section 3.5's load of one rod (holes ``g``, piece forces ``f[1..n]``) on disk ``j``: both pieces' pull,
    in full at an engaged lock, else its in-plane part and the friction difference along ``-z_j``."""
    n = rob.n_disks
    force = f[j] * unit(g[j - 1] - g[j]) + (f[j + 1] * unit(g[j + 1] - g[j]) if j < n else 0.0)
    if clamped:
        return force
    free = force - np.dot(z[j], force) * z[j]
    return free - (f[j] - f[j + 1]) * z[j] if j < n else free


def normal_force(rob, g, z, f, d):
    """``N_d``: the magnitude of the in-plane force the rod's pieces ``d`` and ``d + 1`` put on disk ``d``."""
    force = f[d] * unit(g[d - 1] - g[d]) + f[d + 1] * unit(g[d + 1] - g[d])
    return float(np.linalg.norm(force - np.dot(z[d], force) * z[d]))


def portions_of(layout):
    return list(zip(layout[:-1], layout[1:], strict=True))


def material(rob, length, force):
    return length / (1.0 + force / (rob.youngs_modulus * rob.rods.area))


def reference_rod_rows(rob, layout, sub, forces, ell_star, state, g, z):
    """The (n_b n,) rows of section 3.5: ``sub`` (n, n_b) rod lengths, ``forces`` (n_b, n), ``ell_star`` (d, n_b),
    ``state`` = (stuck, direction, sigma*) (n_b n,) each."""
    n, scale = rob.n_disks, rob.ninety_degree_tension()
    mscale = rob.youngs_modulus * rob.rods.area / (rob.length * scale)
    portion = {j: i for i, (a, b) in enumerate(portions_of(layout)) for j in range(a + 1, b + 1)}  # subsegment
    stuck, direction, sigma_ref = state
    rows = []
    for k in range(rob.n_rods):
        f = np.concatenate([[0.0], forces[k], [0.0]])
        for j in range(1, n + 1):
            e = k * n + j - 1
            if j not in portion:
                rows.append(f[j] / scale)
                continue
            i = portion[j]
            sigma = sum(material(rob, sub[m - 1, k], f[m]) for m in range(j, n + 1) if portion.get(m) == i)
            if portion.get(j - 1) != i:  # starts the portion
                rows.append((sigma - ell_star[i, k]) * mscale)
            elif stuck[e] > 0.5:
                rows.append((sigma - sigma_ref[e]) * mscale)
            else:
                cap = rob.rod_friction_coefficient * normal_force(rob, g[k], z, f, j - 1)
                rows.append((f[j] - f[j - 1] + direction[e] * cap) / scale)
    return np.array(rows)


def moment_rows_with_rods(rob, layout, q, forces, tensions, gravity, wrenches, direction, g, rotations, origins):
    """Section 4's rows (3n,) with the rod loads of section 3.5 added to the tendon, gravity and point loads of
    ``test_model.reference_residual`` (which, without locked portions, has no rod loads)."""
    n = rob.n_disks
    x = np.asarray(q).ravel()
    rows = reference_residual(rob, "rod_axial", (), x, tensions, gravity, wrenches, np.zeros((0, rob.n_rods)),
                              direction)
    z = [r[:, 2] for r in rotations]
    clamped = set(layout)
    scale = rob.bending_stiffness_total / rob.length
    loads = [[] for _ in range(n + 1)]
    for k in range(rob.n_rods):
        f = np.concatenate([[0.0], forces[k], [0.0]])
        for j in range(1, n + 1):
            loads[j].append((g[k][j], rod_disk_force(rob, g[k], z, f, j, j in clamped)))
    for j in range(1, n + 1):
        m_rods = sum(np.cross(point - origins[j - 1], force) for i in range(j, n + 1) for point, force in loads[i])
        rows[3 * (j - 1) : 3 * j] -= rotations[j - 1].T @ m_rods / scale
    return rows


# ------------------------------------------------------------------------------------------ mu_rod = 0
def test_mu_rod_zero_builds_nothing_and_changes_no_frame():
    plain = build_statics_problem(seed_robot(n_disks=8, lock_disks=LAYOUT), ROD_AXIAL, LAYOUT)
    zero = build_statics_problem(robot(0.0), ROD_AXIAL, LAYOUT)
    assert zero.n_rod_holes == 0 and zero.n_x == plain.n_x == 3 * 8 and zero.core is plain.core
    plain_robot = seed_robot(n_disks=8, lock_disks=LAYOUT)
    frictionless = run_sequence(plain_robot, scene_steps(plain_robot), GRAVITY, ROD_AXIAL)
    assert frictionless.success and sequence(0.0).success
    for a, b in zip(frictionless.steps, sequence(0.0).steps, strict=True):
        assert np.max(np.abs(a.disk_frames[:, :3, 3] - b.disk_frames[:, :3, 3])) <= 1e-12
    # with the rows built but a vanishing coefficient, every hole slides frictionlessly: the frictionless shape
    tiny = sequence(1e-9)
    assert step_problem(tiny.final).n_rod_holes == 3 * 8 and tiny.success
    for a, b in zip(frictionless.steps, tiny.steps, strict=True):
        assert np.max(np.abs(a.disk_frames[:, :3, 3] - b.disk_frames[:, :3, 3])) <= 1e-9
    # a real coefficient moves the tip (the test below checks by how much the forces say)
    assert np.linalg.norm(sequence(0.3).final.tip_position - frictionless.final.tip_position) > 1e-4


# ------------------------------------------------------------------------------------ the equations
def test_rows_and_loads_match_an_independent_transcription():
    rob = robot(0.3)
    prob = build_statics_problem(rob, ROD_AXIAL, LAYOUT)
    n, n_b = rob.n_disks, rob.n_rods
    assert prob.n_rod_holes == n_b * n and prob.n_x == 3 * n + n_b * n
    rng = np.random.default_rng(7)
    q = np.column_stack([rng.uniform(-6, 6, n), rng.uniform(-6, 6, n), rng.uniform(-1, 1, n)])
    forces = rng.uniform(-3.0, 3.0, (n_b, n))
    x = np.concatenate([q.ravel(), forces.ravel()])
    sub = prob.rod_lengths_per_subsegment(x)
    ell_star = np.array([sub[a:b].sum(axis=0) for a, b in portions_of(LAYOUT)]) * (1 + 1e-4)
    stuck = rng.integers(0, 2, n_b * n).astype(float)
    direction = rng.choice([-1.0, 1.0], n_b * n)
    sigma_ref = rng.uniform(0.01, 0.1, n_b * n)
    tensions = np.array([0.5, 2.0, 1.0])
    gravity = np.array([0.0, 0.0, -9.81])
    wrenches = np.zeros((n, 6))
    wrenches[-1, :3] = [0.02, -0.05, 0.01]
    p = prob.parameters(tensions=tensions, gravity=gravity, wrenches=wrenches, locked_lengths=ell_star)
    blocks = prob.parameter_blocks
    for name, value in (("hole_stuck", stuck), ("hole_direction", direction), ("hole_material", sigma_ref)):
        p = blocks.with_block(p, name, value)
    r = prob.residual(x, p).full().ravel()
    rotations, origins = frames_of(rob, q)
    g = rod_holes(rob, rotations, origins)
    z = [rot[:, 2] for rot in rotations]
    moments = moment_rows_with_rods(rob, LAYOUT, q, forces, tensions, gravity, wrenches, np.ones(3), g, rotations,
                                    origins)
    rows = reference_rod_rows(rob, LAYOUT, sub, forces, ell_star, (stuck, direction, sigma_ref), g, z)
    assert np.max(np.abs(rows)) > 1.0 and np.max(np.abs(moments)) > 1.0  # far from equilibrium: every term counts
    np.testing.assert_allclose(r[: 3 * n], moments, rtol=0, atol=1e-10)
    np.testing.assert_allclose(r[3 * n :], rows, rtol=0, atol=1e-9)
    assert np.max(np.abs(prob.rod_piece_forces(x).full() - forces)) == 0.0
    extreme = prob.rod_forces(x, p).full()[:n_b]
    for i, (a, b) in enumerate(portions_of(LAYOUT)):
        np.testing.assert_array_equal(extreme[:, i], forces[:, a:b].min(axis=1))


# ------------------------------------------------------------------------------------ a solved state
def implied_forces(rob, layout, sub, ell_star, state, g, z):
    """The piece forces (n_b, n) that the stick-slip ``state`` implies on the solved geometry (holes ``g``, rod
    lengths ``sub``), solved here per portion and rod by Newton on section 3.5's conditions: the portion's material
    is ``ell*``, a stuck hole keeps the material distal of it, a sliding one has ``f_d+1 - f_d = -dir mu N_d``."""
    n = rob.n_disks
    stuck, direction, sigma_ref = state
    mu = rob.rod_friction_coefficient
    out = np.zeros((rob.n_rods, n))
    for a, b in portions_of(layout):
        for k in range(rob.n_rods):

            def conditions(values, a=a, b=b, k=k):
                f = np.zeros(n + 2)
                f[a + 1 : b + 1] = values
                distal = [sum(material(rob, sub[m - 1, k], f[m]) for m in range(d + 1, b + 1)) for d in range(a, b)]
                rows = [(distal[0] - ell_star[k]) * 1e4]
                for d in range(a + 1, b):
                    e = k * n + d
                    if stuck[e] > 0.5:
                        rows.append((distal[d - a] - sigma_ref[e]) * 1e4)
                    else:
                        rows.append(f[d + 1] - f[d] + direction[e] * mu * normal_force(rob, g[k], z, f, d))
                return np.array(rows)

            values = np.zeros(b - a)
            for _ in range(30):
                res = conditions(values)
                jac = np.column_stack([(conditions(values + h) - conditions(values - h)) / 2e-7
                                       for h in np.eye(b - a) * 1e-7])
                values = values - np.linalg.solve(jac, res)
                if np.max(np.abs(res)) < 1e-13:
                    break
            out[k, a:b] = values
    return out


def test_a_solved_state_carries_the_rod_forces_its_stick_slip_state_implies():
    result = sequence(0.3)
    assert result.success
    step = result.final
    rob, n = step.robot, step.robot.n_disks
    prob = step_problem(step)
    state = step.hole_state
    assert state is not None and prob.n_rod_holes == rob.n_rods * n
    rotations = list(step.disk_frames[:, :3, :3])
    origins = list(step.disk_frames[:, :3, 3])
    g = rod_holes(rob, rotations, origins)
    z = [rot[:, 2] for rot in rotations]
    ell_star = {pq: step.locked_lengths[i] for i, pq in enumerate(step.portions)}
    implied = np.zeros((rob.n_rods, n))
    for a, b in portions_of(LAYOUT):
        implied[:, a:b] = implied_forces(rob, (a, b), step.subsegment_rod_lengths, ell_star[(a, b)],
                                         (state.stuck, state.direction, state.material), g, z)[:, a:b]
    model = prob.rod_piece_forces(step.x).full()
    assert np.max(np.abs(implied)) > 1.0  # the locked rods carry real forces
    np.testing.assert_allclose(model, implied, rtol=0, atol=1e-7)
    # the loads: the step is an equilibrium of section 4's balance with these rod forces
    moments = moment_rows_with_rods(rob, LAYOUT, step.curvatures, implied, step.tensions, step.gravity,
                                    step.wrenches, step.friction_direction, g, rotations, origins)
    assert np.max(np.abs(moments)) < 1e-8
    # and not of the frictionless one: one force per portion (its mean) leaves a real moment
    means = np.concatenate([np.repeat(implied[:, a:b].mean(axis=1, keepdims=True), b - a, axis=1)
                            for a, b in portions_of(LAYOUT)], axis=1)
    assert np.max(np.abs(moment_rows_with_rods(rob, LAYOUT, step.curvatures, means, step.tensions, step.gravity,
                                               step.wrenches, step.friction_direction, g, rotations,
                                               origins))) > 1e-4
    # the cone: sliding inner holes on it in their direction, stuck ones inside; both kinds occur
    mu, kinds = rob.rod_friction_coefficient, set()
    for a, b in portions_of(LAYOUT):
        for k in range(rob.n_rods):
            f = np.concatenate([[0.0], model[k], [0.0]])
            for d in range(a + 1, b):
                e = k * n + d
                cap = mu * normal_force(rob, g[k], z, f, d)
                change = f[d + 1] - f[d]
                if state.stuck[e] > 0.5:
                    kinds.add("stuck")
                    assert abs(change) <= cap * (1 + 1e-9) + 1e-9
                else:
                    kinds.add("sliding")
                    assert cap > 1e-3 and abs(change + state.direction[e] * cap) <= 1e-7
    assert kinds == {"stuck", "sliding"}
    np.testing.assert_allclose(step.rod_forces, np.array([model[:, a:b].min(axis=1) for a, b in portions_of(LAYOUT)]))


def test_memory_a_repeated_step_keeps_the_hole_state():
    r = robot(0.3)
    tau = r.ninety_degree_tension()
    steps = [Step((), (0.3 * tau, 1.2 * tau, 0.3 * tau)), Step(LAYOUT, (1.2 * tau, 0.3 * tau, 0.3 * tau)),
             Step(LAYOUT, (1.2 * tau, 0.3 * tau, 0.3 * tau))]
    result = run_sequence(r, steps, GRAVITY, ROD_AXIAL)
    assert result.success
    before, after = result.steps[-2], result.steps[-1]
    assert np.array_equal(before.hole_state.stuck, after.hole_state.stuck)
    assert np.max(np.abs(before.disk_frames - after.disk_frames)) <= 1e-12
    p = step_parameters(step_problem(after), after)
    assert np.max(np.abs(step_problem(after).residual(after.x, p).full())) <= 1e-10


# ------------------------------------------------------------------------------------------ input
SCENARIO = """
robot:
  length_m: 0.24
  n_disks: 8
  backbone: {diameter_m: 0.7e-3, youngs_modulus_Pa: 5.3e+10, poisson_ratio: 0.3}
  rods: {radius_m: 4.25e-3, angles_deg: [60, 180, 300], diameter_m: 0.5e-3}
  tendons:
    - {angle_deg: 0, radius_m: 4.25e-3, end_disk: 8}
  lock_disks: [0, 4, 8]
  rod_friction_coefficient: 0.3
model: {locking: rod_axial}
sequence:
  - {locked: [], tensions_N: [1.0]}
  - {locked: [0, 4, 8], tensions_N: [0.5]}
"""


def _problems(edit) -> str:
    return scenario_problems(SCENARIO, edit)


def test_scenario_key_reaches_the_robot_and_bad_input_is_named(tmp_path):
    assert parse_scenario(yaml.safe_load(SCENARIO)).robot.rod_friction_coefficient == 0.3
    assert parse_scenario(yaml.safe_load(SCENARIO.replace("  rod_friction_coefficient: 0.3\n", ""))) \
        .robot.rod_friction_coefficient == 0.0
    message = _problems(lambda d: d["robot"].update(rod_friction_coefficient=-0.1))
    assert "robot.rod_friction_coefficient" in message and "-0.1" in message
    message = _problems(lambda d: d["model"].update(locking="internal_moment"))
    assert "robot.rod_friction_coefficient" in message and "rod_axial" in message
    assert parse_scenario({**yaml.safe_load(SCENARIO), "model": {"locking": "internal_moment"},
                           "robot": {**yaml.safe_load(SCENARIO)["robot"], "rod_friction_coefficient": 0.0}})
    bad = tmp_path / "bad.yaml"
    bad.write_text(SCENARIO.replace("rod_friction_coefficient: 0.3", "rod_friction_coefficient: -1"))
    assert main(["validate", str(bad)]) == 2
    with pytest.raises(ModelError, match="rod_friction_coefficient"):
        robot(-0.5)
    with pytest.raises(ModelError, match="rod_axial"):
        build_statics_problem(robot(0.3), ModelOptions(), LAYOUT)


def test_a_lock_engaging_inside_a_locked_portion_splits_the_rod_material():
    """Rule 2 of docs/model.md section 7 with rod friction: each split portion's ``ell*`` is the material of its
    own pieces in the previous state (their stretch differs piece by piece), not the old ``ell*`` in proportion
    to the rod lengths."""
    r = robot(0.3)
    tau = r.ninety_degree_tension()
    steps = [Step((), (0.3 * tau, 1.2 * tau, 0.3 * tau)), Step((0, 8), (1.2 * tau, 0.3 * tau, 0.3 * tau)),
             Step(LAYOUT, (1.2 * tau, 0.3 * tau, 0.3 * tau))]
    result = run_sequence(r, steps, GRAVITY, ROD_AXIAL)
    assert result.success
    before, after = result.steps[-2], result.steps[-1]
    forces = before.rod_piece_forces
    assert forces is not None and np.ptp(forces, axis=1).max() > 5e-3  # friction: the stretch varies
    pieces = material(r, before.subsegment_rod_lengths, forces.T)  # (n, n_b)
    assert after.portions == ((0, 4), (4, 8))
    np.testing.assert_allclose(after.locked_lengths, [pieces[:4].sum(axis=0), pieces[4:].sum(axis=0)], rtol=1e-14)
    np.testing.assert_allclose(after.locked_lengths.sum(axis=0), before.locked_lengths[0], rtol=1e-9)
    proportional = before.locked_lengths[0] * before.subsegment_rod_lengths[:4].sum(axis=0) / \
        before.subsegment_rod_lengths.sum(axis=0)
    assert np.max(np.abs(proportional - after.locked_lengths[0])) > 1e-10  # the rule that is not used differs


def test_the_inverse_nlps_refuse_rod_friction():
    from tdcr_nlp.model.inverse_nlp import SequenceNlpSpec

    with pytest.raises(ModelError, match="rod friction"):
        SequenceNlpSpec(robot=robot(0.3), model=ROD_AXIAL, signatures=((True, ((0, ()),)),))


def test_solve_writes_the_rod_piece_forces(tmp_path):
    import json

    path = tmp_path / "rods.yaml"
    path.write_text(SCENARIO + "gravity_m_s2: [0.0, 0.0, -9.81]\ncompliance: true\n")
    assert main(["solve", str(path), "--out", str(tmp_path / "out"), "--no-plots", "--quiet"]) == 0
    doc = json.loads((tmp_path / "out" / "result.json").read_text())
    unlocked, locked = doc["steps"]  # the rest state is "rest_state"
    assert "rod_piece_forces_N" not in unlocked and locked["success"] and locked["stable"]
    forces = np.array(locked["rod_piece_forces_N"])
    assert forces.shape == (3, 8) and np.abs(forces).max() > 0.0
    np.testing.assert_allclose(locked["rod_forces_N"], [forces[:, :4].min(axis=1), forces[:, 4:].min(axis=1)])
    assert math.isfinite(doc["compliance"]["cmi"]) and doc["compliance"]["cmi"] > 0.0


def test_a_tip_load_cycle_on_prestressed_locked_rods_leaves_a_residual_that_grows_with_mu_rod():
    """Memory: locked, then re-tensioned (the rods carry about 1.6 N), a tip force applied and removed. Without
    friction the tip returns; with it the holes that slid under the load stick on the way back."""
    offsets = []
    for mu in (0.0, 0.1, 0.3):
        r = robot(mu)
        tau = r.ninety_degree_tension()
        turned = (1.2 * tau, 0.3 * tau, 0.3 * tau)
        steps = [Step((), (0.3 * tau, 1.2 * tau, 0.3 * tau)), Step(LAYOUT, turned),
                 Step(LAYOUT, turned, loads=(PointWrench(8, (0.1, 0.0, 0.0)),)), Step(LAYOUT, turned)]
        result = run_sequence(r, steps, GRAVITY, ROD_AXIAL)
        assert result.success and np.abs(result.steps[1].rod_forces).max() > 1.0
        assert np.linalg.norm(result.steps[2].tip_position - result.steps[1].tip_position) > 0.05  # the load moves it
        offsets.append(float(np.linalg.norm(result.steps[3].tip_position - result.steps[1].tip_position)))
    assert offsets[0] <= 1e-9 and 1e-4 < offsets[1] < offsets[2]


@pytest.mark.slow  # about 6 s on the shared 2-core machine
def test_rod_friction_with_stick_slip_tendons_settles_every_step():
    """Both kinds of holes in one active set (24 tendon holes, 24 rod entries), through a lock, a split, a release
    and a re-lock: every step converges, stable, with its hole state sized for its layout. Without switching only
    the worst violation after a few passes the last step's modes wandered for 60 passes without repeating."""
    r = replace(seed_robot(n_disks=8, lock_disks=LAYOUT, friction_coefficient=0.2), rod_friction_coefficient=0.3)
    tau = r.ninety_degree_tension()
    steps = [Step((), (0.3 * tau, 1.2 * tau, 0.3 * tau)), Step((0, 8), (0.3 * tau, 1.2 * tau, 0.3 * tau)),
             Step(LAYOUT, (1.2 * tau, 0.3 * tau, 0.3 * tau), loads=(PointWrench(8, (0.0, 0.1, 0.0)),)),
             Step((), (1.0 * tau, 0.3 * tau, 0.3 * tau)), Step(LAYOUT, (1.0 * tau, 0.8 * tau, 0.3 * tau))]
    result = run_sequence(r, steps, GRAVITY, ModelOptions(locking="rod_axial", friction_model="stick_slip"))
    assert result.success, [s.message for s in result.steps]
    assert [len(s.hole_state.stuck) for s in result.steps] == [24, 48, 48, 24, 48]
    for step in result.steps:
        problem = step_problem(step)
        assert step.stability.stable
        assert np.max(np.abs(problem.residual(step.x, step_parameters(problem, step)).full())) <= 1e-10
