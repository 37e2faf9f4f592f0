"""The structured residual Jacobian (tdcr_nlp.model.jacobian): the same matrix as the dense AD Jacobian for
every option combination, equal to central differences, and of linear symbolic and serialised size in n."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from tdcr_nlp.model.jacobian import total_instructions
from tdcr_nlp.model.problem import FUNCTION_NAMES, ModelOptions, build_core, dense_reference_core, geometry_key
from tdcr_nlp.robot import Tendon, seed_robot

LOCKS = (0, 2, 4, 6)


def small_robot(friction: float) -> object:
    """Six disks, three tendons to the tip and one ending at disk 3 (two segments), three rods."""
    rob = seed_robot(n_disks=6, lock_disks=LOCKS, friction_coefficient=friction)
    return replace(rob, tendons=tuple(rob.tendons) + (Tendon(0.5, 3.0e-3, 3),))


def bent_state(core, robot, locks: tuple, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """A random bent state (curvatures up to 4 /m, internal moments ~0.05 N m) with friction, gravity, point
    wrenches and the lock layout of ``locks`` (consecutive pairs are the portions)."""
    rng = np.random.default_rng(seed)
    x = rng.uniform(-4.0, 4.0, core.n_x)
    n_mi = core.n_moment_components * core.n_portions
    if n_mi:
        x[core.n_x - n_mi:] = rng.uniform(-0.05, 0.05, n_mi)
    blocks, n = core.parameter_blocks, robot.n_disks
    p = np.zeros(blocks.size)
    p[blocks.slices["tensions"]] = rng.uniform(0.5, 3.0, len(robot.tendons))
    p[blocks.slices["friction_direction"]] = rng.choice([-1.0, 1.0], len(robot.tendons))
    p[blocks.slices["friction_coefficient"]] = robot.friction_coefficient
    p[blocks.slices["gravity"]] = [1.0, -2.0, -9.81]
    p[blocks.slices["disk_masses"]] = rng.uniform(0.5e-3, 2e-3, n)
    p[blocks.slices["wrenches"]] = 0.05 * rng.standard_normal(6 * n)
    p[blocks.slices["youngs_modulus"]] = robot.youngs_modulus
    portions = list(zip(locks[:-1], locks[1:], strict=False))[: core.n_portions]
    masks = np.zeros((core.n_portions, n))
    clamped = np.zeros(n + 1)
    for i, (a, b) in enumerate(portions):
        masks[i, a:b] = 1.0
        clamped[[a, b]] = 1.0
    p[blocks.slices["portion_masks"]] = masks.ravel()
    p[blocks.slices["clamped"]] = clamped
    p[blocks.slices["locked_lengths"]] = rng.uniform(0.02, 0.05, core.n_portions * robot.n_rods)
    return x, p


CASES = [  # (locking, planar, arcs per subsegment, gravity/wrench terms, portions, friction)
    ("internal_moment", False, 1, True, 0, 0.2),
    ("internal_moment", False, 1, True, 3, 0.2),
    ("internal_moment", False, 2, True, 2, 0.2),
    ("internal_moment", True, 1, True, 2, 0.2),
    ("internal_moment", True, 2, False, 1, 0.0),
    ("rod_axial", False, 1, True, 3, 0.2),
    ("rod_axial", False, 2, True, 2, 0.2),
    ("rod_axial", True, 1, True, 3, 0.2),
    ("rod_axial", False, 1, False, 2, 0.0),
    ("internal_moment_paper", False, 1, True, 1, 0.2),
    ("internal_moment_paper", False, 2, True, 3, 0.0),
]
EXACT_CASES = [  # the same with rod_length: exact (docs/model.md section 6.1)
    ("internal_moment", False, 1, True, 3, 0.2),
    ("rod_axial", True, 2, False, 3, 0.0),
]
# Slow (two core builds each, a dense and a structured one): the default run keeps the two exact cases above, one
# per formulation (3D with every load term and friction; planar with two arcs), and checks the exact lengths'
# Jacobian against central differences at a locked bent state below.
SLOW_EXACT_CASES = [
    ("internal_moment", False, 2, True, 2, 0.2),
    ("internal_moment", True, 1, True, 2, 0.2),
    ("rod_axial", False, 1, True, 3, 0.2),
    ("rod_axial", False, 2, True, 2, 0.2),
    ("internal_moment_paper", False, 1, True, 1, 0.2),
]


@pytest.mark.parametrize("locking,planar,arcs,terms,portions,friction,rod_length",
                         [case + ("chords",) for case in CASES] + [case + ("exact",) for case in EXACT_CASES]
                         + [pytest.param(*case, "exact", marks=pytest.mark.slow) for case in SLOW_EXACT_CASES])
def test_structured_jacobian_equals_the_dense_one(locking, planar, arcs, terms, portions, friction, rod_length):
    rob = small_robot(friction)
    options = ModelOptions(locking=locking, planar=planar, arcs_per_subsegment=arcs, gravity_terms=terms,
                           wrench_terms=terms, rod_points=3, rod_length=rod_length)
    core = build_core(geometry_key(rob), options, portions)
    dense = dense_reference_core(geometry_key(rob), options, portions)
    assert core.functions["residual_jacobian"].name() == "residual_jacobian"
    for seed in (1, 2):
        x, p = bent_state(core, rob, LOCKS, seed)
        jac, r = (v.full() for v in core.functions["residual_jacobian"](x, p))
        jac_dense, r_dense = (v.full() for v in dense.functions["residual_jacobian"](x, p))
        assert jac.shape == (core.n_x, core.n_x)
        assert core.functions["residual_jacobian"].sparsity_out(0).is_dense()
        np.testing.assert_array_equal(r, r_dense)
        scale = np.max(np.abs(jac_dense))
        assert scale > 0.1  # the scaled Jacobian is O(1)
        np.testing.assert_allclose(jac, jac_dense, rtol=0, atol=1e-12 * scale)


def test_constant_curvature_keeps_its_small_dense_jacobian():
    rob = seed_robot(n_disks=6, lock_disks=LOCKS, friction_coefficient=0.0)
    core = build_core(geometry_key(rob), ModelOptions(constant_curvature=True), 0)
    x, p = bent_state(core, rob, LOCKS, 3)
    h = 1e-6
    residual = core.functions["residual"]
    fd = np.column_stack([(residual(x + h * e, p).full() - residual(x - h * e, p).full()).ravel() / (2 * h)
                          for e in np.eye(3)])
    jac = core.functions["residual_jacobian"](x, p)[0].full()
    np.testing.assert_allclose(jac, fd, rtol=0, atol=1e-6 * np.max(np.abs(jac)))


@pytest.mark.parametrize("planar, arcs, constant", [(False, 1, False), (True, 1, False), (False, 2, False),
                                                     (True, 2, False), (False, 1, True)])
def test_tip_pose_jacobian_from_the_arc_twists_equals_automatic_differentiation(planar, arcs, constant):
    """The tip pose's curvature Jacobian built from the arc twists (``model/jacobian.py``) is the AD Jacobian of the
    same pose (to rounding), at a random strongly bent state, and has a fraction of its instructions."""
    import casadi as ca

    rob = seed_robot(n_disks=8, lock_disks=(0, 4, 8))
    options = ModelOptions(planar=planar, arcs_per_subsegment=arcs, constant_curvature=constant)
    function = build_core(geometry_key(rob), options, 0).functions["tip_pose_jacobian_of_curvatures"]
    q = ca.SX.sym("q", function.size1_in(0))
    automatic = ca.Function("ad", [q], [ca.jacobian(function(q)[0], q)])
    values = np.random.default_rng(5).normal(scale=8.0, size=q.shape[0])  # curvatures up to ~20/m: a strong bend
    ours, reference = function(values)[1].full(), automatic(values).full()
    assert np.max(np.abs(reference)) > 0.01  # d(tip)/d(kappa) is of the order of L^2 / 2 = 0.029 m^2
    np.testing.assert_allclose(ours, reference, rtol=0, atol=1e-13 * np.max(np.abs(reference)))
    if not constant:  # the pose and its Jacobian together, against the AD Jacobian alone
        assert total_instructions(function) < automatic.n_instructions()


def test_local_pieces_lose_their_repeated_subexpressions_and_keep_every_value_bit_for_bit():
    """The structured Jacobian's local pieces go through ``ca.cse`` (``local_piece_function``): fewer instructions, and
    the same values bit for bit as the plain Function of the same outputs (what lets the change keep every result
    exactly). Checked on the piece with the most repetition, one subsegment's rod-length derivative (chords)."""
    import casadi as ca

    from tdcr_nlp.model.jacobian import local_piece_function
    from tdcr_nlp.model.loads import subsegment_rod_lengths

    rob = seed_robot(lock_disks=LOCKS, friction_coefficient=0.0)
    q = ca.SX.sym("q", 3, 2)
    lengths = subsegment_rod_lengths(rob, [q[:, 0], q[:, 1]], rob.length / rob.n_disks / 2, 10)
    derivative = [ca.jacobian(lengths, ca.vec(q))]
    plain, local = ca.Function("plain", [q], derivative), local_piece_function("local", [q], derivative)
    assert local.n_instructions() < plain.n_instructions()
    rng = np.random.default_rng(7)
    for _ in range(20):
        value = rng.normal(scale=[[8.0, 8.0], [8.0, 8.0], [2.0, 2.0]])  # curvatures [1/m], twist [rad/m]
        np.testing.assert_array_equal(local(value).full(), plain(value).full())


@pytest.mark.parametrize("locking", ["internal_moment", "rod_axial"])
def test_local_pieces_stay_call_nodes_and_give_the_inlined_values_bit_for_bit(locking, monkeypatch):
    """The factor Function calls each distinct local piece (``never_inline``) instead of copying it per disk and
    arc: it stores far fewer instructions, and its Jacobian (and the tip pose's, through the arc twists) equals,
    bit for bit, that of the same build with every piece inlined (friction, gravity, point wrenches, one locked
    portion)."""
    import casadi as ca

    from tdcr_nlp.model import jacobian as jacobian_module
    from tdcr_nlp.model.statics_build import build_core_uncached

    rob = small_robot(0.1)
    options = ModelOptions(locking=locking)
    called = build_core_uncached(geometry_key(rob), options, 1)
    monkeypatch.setattr(jacobian_module, "local_piece_function",
                        lambda name, inputs, outputs: ca.Function(name, inputs, ca.cse(outputs)))
    inlined = build_core_uncached(geometry_key(rob), options, 1)

    def factors(core):
        return next(f for f in core.functions["residual_jacobian"].find_functions()
                    if f.name() == "residual_jacobian_factors")

    pieces = {f.name() for f in factors(called).find_functions()}
    assert any(name.startswith("disk_window") for name in pieces)
    assert any(name.startswith("arc_balance_derivative") for name in pieces)
    assert not factors(inlined).find_functions()
    assert factors(called).n_instructions() < 0.6 * factors(inlined).n_instructions()
    for seed in range(3):
        x, p = bent_state(called, rob, LOCKS[:2], seed)
        np.testing.assert_array_equal(called.functions["residual_jacobian"](x, p)[0].full(),
                                      inlined.functions["residual_jacobian"](x, p)[0].full())
        np.testing.assert_array_equal(called.functions["tip_pose_jacobian"](x)[1].full(),
                                      inlined.functions["tip_pose_jacobian"](x)[1].full())


@pytest.mark.parametrize("locking,rod_length", [("internal_moment", "chords"), ("rod_axial", "chords"),
                                                ("internal_moment", "exact"), ("rod_axial", "exact")])
def test_jacobian_matches_central_differences_at_a_locked_bent_state(locking, rod_length):
    """Friction 0.3 (pull and release), gravity and point wrenches, locks (0, 4, 8) on an 8-disk robot."""
    rob = seed_robot(n_disks=8, lock_disks=(0, 4, 8), friction_coefficient=0.3)
    core = build_core(geometry_key(rob), ModelOptions(locking=locking, rod_length=rod_length), 2)
    x, p = bent_state(core, rob, (0, 4, 8), seed=7)
    residual = core.functions["residual"]
    jac = core.functions["residual_jacobian"](x, p)[0].full()
    columns = []
    for i in range(core.n_x):
        h = 1e-6 * (1.0 if i < 3 * rob.n_disks else 0.05)  # curvatures [1/m] ~ 1, moments [N m] ~ 0.05
        e = np.zeros(core.n_x)
        e[i] = h
        columns.append((residual(x + e, p).full() - residual(x - e, p).full()).ravel() / (2 * h))
    fd = np.column_stack(columns)
    # truncation ~h^2 |r'''| and rounding ~1e-16 |r| / h: 1e-6 of the largest entry is ample, and far below
    # any structural error (a missing term is of the size of the entries themselves)
    scale = np.max(np.abs(jac))
    np.testing.assert_allclose(jac, fd, rtol=0, atol=1e-6 * scale)


def _sizes(n_values: tuple) -> tuple[list, list]:
    instructions, sizes = [], []
    for n in n_values:
        rob = seed_robot(n_disks=n, lock_disks=(0, n // 2, n), friction_coefficient=0.1)
        core = build_core(geometry_key(rob), ModelOptions(), 2)
        instructions.append(total_instructions(core.functions["residual_jacobian"]))
        sizes.append(sum(len(core.functions[name].serialize()) for name in FUNCTION_NAMES))
    return instructions, sizes


def _assert_linear(values: list) -> None:
    ratios = [b / a for a, b in zip(values[:-1], values[1:], strict=False)]
    assert all(ratio <= 2.3 for ratio in ratios), (values, ratios)


def test_instructions_and_cache_entry_grow_linearly_small_n():
    instructions, sizes = _sizes((4, 8, 16))
    _assert_linear(instructions)
    _assert_linear(sizes)


@pytest.mark.slow
def test_instructions_and_cache_entry_grow_linearly_up_to_128_disks():
    """The builds of 64 and 128 disks dominate (the default run checks 4, 8 and 16 disks above)."""
    instructions, sizes = _sizes((16, 32, 64, 128))
    _assert_linear(instructions)
    _assert_linear(sizes)


@pytest.mark.parametrize("arcs", [1, 2])
def test_backbone_curves_pass_through_every_disk_and_carry_the_rods_at_their_radius(arcs):
    """``backbone_curves`` (one arc's points mapped over the arcs) meets each disk frame's origin at the end of its
    subsegment, and every rod point lies at the rod radius from the backbone in its disk plane at the disks."""
    rob = seed_robot(n_disks=6, lock_disks=(0, 3, 6))
    core = build_core(geometry_key(rob), ModelOptions(arcs_per_subsegment=arcs), 0)
    q = np.random.default_rng(2).normal(scale=6.0, size=core.functions["rod_lengths"].size1_in(0))
    backbone, rods = (out.full() for out in core.functions["backbone_curves"](q))
    frames = core.functions["disk_frames_of_curvatures"](q).full().reshape(4, rob.n_disks + 1, 4).transpose(1, 0, 2)
    per_subsegment = (backbone.shape[1] - 1) // rob.n_disks
    assert rob.rods is not None
    for j in range(rob.n_disks + 1):
        column = j * per_subsegment
        np.testing.assert_allclose(backbone[:, column], frames[j, :3, 3], rtol=0, atol=1e-15)
        for b, angle in enumerate(rob.rods.angles):
            local = rob.rods.radius * np.array([np.cos(angle), np.sin(angle), 0.0])
            np.testing.assert_allclose(rods[3 * b : 3 * b + 3, column], frames[j, :3, 3] + frames[j, :3, :3] @ local,
                                       rtol=0, atol=1e-15)
