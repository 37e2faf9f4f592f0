"""The second-order PCC variant ``balance: virtual_work`` (docs/model.md section 4.1)."""

from __future__ import annotations

import math
from dataclasses import replace
from pathlib import Path

import casadi as ca
import numpy as np
import pytest

from tdcr_nlp.analysis.compliance import compliance
from tdcr_nlp.analysis.sequence import SequenceRunner, run_sequence
from tdcr_nlp.cli import main
from tdcr_nlp.errors import ModelError
from tdcr_nlp.loading import Environment, PointWrench, Step
from tdcr_nlp.model.loads import ArcBalance
from tdcr_nlp.model.problem import ModelOptions, build_core, dense_reference_core, geometry_key
from tdcr_nlp.model.virtual_work import arc_virtual_work, radial_weight
from tdcr_nlp.results_io import to_record
from tdcr_nlp.robot import seed_robot
from tdcr_nlp.scenario import load_scenario
from test_jacobian import LOCKS, bent_state, small_robot

CONFIGS = Path(__file__).resolve().parent.parent / "configs"
VIRTUAL_WORK = ModelOptions(balance="virtual_work")
GRAVITY = Environment((0.0, 0.0, -9.81))


def asymmetry(matrix: np.ndarray) -> float:
    """``max |C - C^T| / max |C|``."""
    return float(np.abs(matrix - matrix.T).max() / np.abs(matrix).max())


def test_default_balance_is_proximal_and_unknown_is_rejected():
    assert ModelOptions().balance == "proximal"
    with pytest.raises(ModelError, match="balance must be one of"):
        ModelOptions(balance="midpoint")
    with pytest.raises(ModelError, match="constant_curvature"):
        ModelOptions(balance="virtual_work", constant_curvature=True)


def test_virtual_work_defaults_to_exact_rod_lengths_and_keeps_explicit_chords(tmp_path):
    """``rod_length`` unset is the balance's own (docs/model.md section 6.1): chords for proximal (unchanged),
    exact for virtual_work; an explicit value is kept, in the API and in a scenario file."""
    assert ModelOptions().rod_length == "chords" and ModelOptions() == ModelOptions(rod_length="chords")
    assert VIRTUAL_WORK.rod_length == "exact"
    assert ModelOptions(balance="virtual_work", rod_length="chords").rod_length == "chords"
    assert replace(ModelOptions(), balance="virtual_work", rod_length=None).rod_length == "exact"
    text = (CONFIGS / "paper_case3.yaml").read_text()
    assert "balance" not in text and "rod_length" not in text
    for extra, expected in (("", "exact"), ("  rod_length: chords\n", "chords")):
        path = tmp_path / f"vw_{expected}.yaml"
        path.write_text(text.replace("model:\n", "model:\n  balance: virtual_work\n" + extra, 1))
        assert load_scenario(path).model.rod_length == expected
    assert load_scenario(CONFIGS / "paper_case3.yaml").model.rod_length == "chords"


def test_unknown_balance_in_a_scenario_is_named_with_its_key_path(tmp_path, capsys):
    text = (CONFIGS / "bend_90.yaml").read_text().replace("  rod_points: 10\n",
                                                          "  rod_points: 10\n  balance: midpoint\n")
    bad = tmp_path / "bad.yaml"
    bad.write_text(text)
    assert main(["validate", str(bad)]) == 2
    err = capsys.readouterr().err
    assert "model.balance" in err and "virtual_work" in err and "midpoint" in err
    good = tmp_path / "good.yaml"
    good.write_text(text.replace("balance: midpoint", "balance: virtual_work"))
    assert load_scenario(good).model.balance == "virtual_work"


@pytest.mark.parametrize("x", [0.0, 1e-3, -0.049, 0.051, -0.3, 0.6])
def test_radial_weight_is_the_integral_and_its_derivative(x):
    s = ca.SX.sym("x")
    g, dg = radial_weight(s)
    values = ca.Function("g", [s], [g, dg, ca.gradient(g, s)])(x)
    value, derivative, by_ad = (float(v) for v in values)
    nodes, weights = np.polynomial.legendre.leggauss(60)  # exact to round-off for these analytic integrands
    t, w = 0.5 * (nodes + 1.0), 0.5 * weights
    exact = float(w @ (t / (1.0 - x * t)))
    exact_derivative = float(w @ (t * t / (1.0 - x * t) ** 2))
    assert value == pytest.approx(exact, rel=1e-12)
    assert derivative == pytest.approx(exact_derivative, rel=1e-11)
    assert by_ad == pytest.approx(exact_derivative, rel=1e-11)


def test_elastic_term_is_modelmd_law_to_third_order():
    """Unloaded, the row is ``dW_el/du``: docs/model.md's ``M_el`` up to its non-conservative part, of third order in
    ``r_b |k|`` for three rods 120 degrees apart (checked: the gap shrinks ~8x per halving of the curvature)."""
    robot = seed_robot()
    row = arc_virtual_work(robot, robot.subsegment_length)
    balance = ArcBalance.of(robot, robot.youngs_modulus, robot.shear_modulus)
    q_sym = ca.SX.sym("q", 3)
    m_el = ca.Function("m", [q_sym], [balance.row(ca.SX.eye(3), ca.SX.zeros(3), q_sym, ca.SX.eye(3),
                                                    force=ca.SX.zeros(3), moment=ca.SX.zeros(3), moment_terms=[])])
    gaps = []
    for scale in (8.0, 4.0, 2.0):
        q = np.array([0.7, -0.4, 0.0]) * scale
        ours = row(q, np.zeros(3), np.zeros(3), robot.youngs_modulus, robot.shear_modulus).full().ravel()
        theirs = m_el(q).full().ravel()
        gaps.append(np.linalg.norm(ours - theirs) / np.linalg.norm(theirs))
    assert gaps[0] < 1e-4
    assert gaps[0] / gaps[1] > 6 and gaps[1] / gaps[2] > 6
    # torsion alone: G J eps, as the proximal row at zero bending
    q = np.array([0.0, 0.0, 3.0])
    np.testing.assert_allclose(row(q, np.zeros(3), np.zeros(3), robot.youngs_modulus,
                                   robot.shear_modulus).full().ravel(),
                               m_el(q).full().ravel(), rtol=1e-13, atol=1e-15)


@pytest.mark.parametrize("locking,planar,arcs,portions,friction", [
    ("internal_moment", False, 1, 0, 0.2), ("internal_moment", False, 2, 2, 0.2), ("internal_moment", True, 2, 1, 0.0),
    ("rod_axial", False, 1, 3, 0.2), ("rod_axial", False, 2, 2, 0.0), ("internal_moment_paper", False, 1, 1, 0.2),
])
def test_structured_jacobian_equals_the_dense_one(locking, planar, arcs, portions, friction):
    """The structured Jacobian (tdcr_nlp.model.jacobian) needs only that an arc's row depends on the loads
    beyond it through their resultant and on its own arc: true of the virtual-work row too."""
    rob = small_robot(friction)
    options = ModelOptions(locking=locking, planar=planar, arcs_per_subsegment=arcs, rod_points=3,
                           balance="virtual_work")
    core = build_core(geometry_key(rob), options, portions)
    dense = dense_reference_core(geometry_key(rob), options, portions)
    for seed in (1, 2):
        x, p = bent_state(core, rob, LOCKS, seed)
        jac, r = (v.full() for v in core.functions["residual_jacobian"](x, p))
        jac_dense, r_dense = (v.full() for v in dense.functions["residual_jacobian"](x, p))
        np.testing.assert_array_equal(r, r_dense)
        scale = np.max(np.abs(jac_dense))
        assert scale > 0.1
        np.testing.assert_allclose(jac, jac_dense, rtol=0, atol=1e-12 * scale)


def test_compliance_is_symmetric_under_conservative_loads():
    """Seed robot bent by gravity and a constant tip force (no tension, no friction): Maxwell-Betti holds to
    rounding with ``virtual_work``; docs/model.md's proximal balance is asymmetric by ~1e-2 on the same scene."""
    robot = seed_robot()
    step = Step((0,), (0.0, 0.0, 0.0), loads=(PointWrench(robot.n_disks, force=(0.15, 0.05, 0.0)),))
    measured = {}
    for balance in ("proximal", "virtual_work"):
        final = run_sequence(robot, [step], GRAVITY, ModelOptions(balance=balance)).final
        assert final.success
        assert math.degrees(math.acos(final.disk_frames[-1, 2, 2])) > 60.0  # bent
        measured[balance] = asymmetry(compliance(final).matrix)
    print(f"\ncompliance asymmetry, dead loads: {measured}")
    assert measured["virtual_work"] < 1e-9
    assert measured["proximal"] > 1e-3


def test_tendon_loads_under_the_pass_through_rule_are_not_conservative():
    """docs/model.md's in-plane rule at pass-through holes is not ``-tau grad(length)``: the tendon-bent robot's
    compliance stays asymmetric under ``virtual_work`` too (docs/model.md section 4.1)."""
    robot = seed_robot()
    final = run_sequence(robot, [Step((0,), (1.96, 0.49, 2.94))], GRAVITY, VIRTUAL_WORK).final
    assert final.success
    assert asymmetry(compliance(final).matrix) > 1e-3


def test_straight_tip_load_error_falls_as_one_over_n_squared():
    """Straight unlocked robot, lateral tip force. Piecewise-constant curvature by virtual work is the Ritz
    solution: ``kappa_a`` is the arc mean of ``F (L - s) / EI``, so ``delta = F/EI sum_a (int_a (L - s))^2 / l
    = F L^3 / (3 EI) (1 - 1/(4 n^2))`` (proximal: ``1 + 3/(4n) - 1/(4n^2)``)."""
    ratios = {}
    for n in (4, 8, 16):
        robot = seed_robot(n_disks=n, lock_disks=())
        rest = SequenceRunner(robot, VIRTUAL_WORK).run([], Environment()).rest
        c = compliance(rest).matrix
        beam = robot.length**3 / (3.0 * robot.bending_stiffness_total)
        ratios[n] = (c[0, 0] / beam, c[1, 1] / beam)
        np.testing.assert_allclose(ratios[n], 1.0 - 1.0 / (4 * n * n), rtol=1e-9)
    errors = {n: 1.0 - r[0] for n, r in ratios.items()}
    print(f"\nvirtual_work straight tip-load error 1 - C/(L^3/3EI): {errors}")
    assert errors[4] / errors[8] == pytest.approx(4.0, rel=1e-6)
    assert errors[8] / errors[16] == pytest.approx(4.0, rel=1e-6)


def test_planar_reduction_is_exact_for_virtual_work():
    scenario = load_scenario(CONFIGS / "bend_90.yaml")
    tips = []
    for planar in (False, True):
        options = replace(scenario.model, balance="virtual_work", planar=planar)
        final = run_sequence(scenario.robot, scenario.steps, scenario.environment, options).final
        assert final.success
        tips.append(final.disk_frames[-1, :3, 3])
    np.testing.assert_allclose(tips[0], tips[1], rtol=0, atol=1e-12)


@pytest.mark.parametrize("locking", ["internal_moment", "rod_axial"])
def test_locked_sequence_solves_close_to_proximal(locking):
    """Both lockings solve; the two balances differ by their discretisation error (a few mm: 3.9 mm with
    internal_moment since its internal moments act as the locked-length rows' multipliers, 7.2 mm before with
    ``R_a M_int``; 3.2 mm with rod_axial)."""
    robot = seed_robot()
    steps = [Step((0,), (1.5, 0.0, 0.3)), Step((0, 8), (0.3, 1.2, 0.0))]
    tips = {}
    for balance in ("proximal", "virtual_work"):
        result = run_sequence(robot, steps, GRAVITY, ModelOptions(locking=locking, balance=balance))
        assert all(step.success for step in result.steps)
        assert result.final.residual_norm < 1e-9
        tips[balance] = result.final.disk_frames[-1, :3, 3]
    gap = np.linalg.norm(tips["proximal"] - tips["virtual_work"])
    print(f"\n{locking}: proximal - virtual_work tip {1e3 * gap:.3f} mm")
    assert 1e-5 < gap < 2e-2


@pytest.mark.slow
def test_second_order_convergence_on_the_3d_bend_against_cosserat():
    """Seed robot's 3D bend (tensions (1.96, 0.49, 2.94) N, gravity) with 1, 2, 4, 8 arcs per disk spacing
    against the Cosserat rod (Gauss-Legendre degree 3, 4 intervals per spacing, the speed-accuracy reference).
    Measured (2026-12-15): gaps 2.695 / 1.021 / 0.278 / 0.071 mm, orders 1.40 / 1.87 / 1.97 (proximal: 24.3 /
    26.0 / 14.3 / 7.0 mm)."""
    from tdcr_nlp.model.cosserat import CosseratOptions
    from tdcr_nlp.solve.cosserat import cosserat_sequence

    scenario = load_scenario(CONFIGS / "unlocked_3d_bend.yaml")
    steps = scenario.steps[1:]
    assert steps[0].tensions == (1.96, 0.49, 2.94)
    reference = cosserat_sequence(scenario.robot, steps, scenario.environment,
                                  CosseratOptions(scheme="collocation", collocation_degree=3,
                                                  intervals_per_subsegment=4))[-1].tip_position
    gaps = {}
    for balance in ("proximal", "virtual_work"):
        for arcs in (1, 2, 4, 8) if balance == "virtual_work" else (1,):
            options = replace(scenario.model, balance=balance, arcs_per_subsegment=arcs)
            final = run_sequence(scenario.robot, steps, scenario.environment, options).final
            assert final.success
            gaps[balance, arcs] = float(np.linalg.norm(final.disk_frames[-1, :3, 3] - reference))
    vw = [gaps["virtual_work", k] for k in (1, 2, 4, 8)]
    orders = [math.log2(vw[i] / vw[i + 1]) for i in range(3)]
    print(f"\ngaps [mm] {np.round(1e3 * np.array(vw), 3)}, orders {np.round(orders, 2)}, "
          f"proximal {1e3 * gaps['proximal', 1]:.2f} mm")
    assert min(orders[1:]) >= 1.8
    assert vw[0] <= 0.5 * gaps["proximal", 1]


@pytest.mark.parametrize("q",
                         [(0.0, 0.0, 0.0), (1e-3, -2e-3, 0.5), (0.4, 0.2, -1.0), (9.0, -14.0, 3.0), (40.0, 25.0, 0.0)])
def test_arc_spin_is_the_derivative_of_the_arc_rotation(q):
    """The closed-form spin (left Jacobian of SO(3)) against CasADi's derivative of the arc transform, on
    both sides of the series switch."""
    from tdcr_nlp.model.kinematics import arc_transform
    from tdcr_nlp.model.virtual_work import arc_spin

    s = 0.015
    q_sym = ca.SX.sym("q", 3)
    rotation, _ = arc_transform(q_sym, s)
    by_ad = ca.horzcat(*[ca.vertcat(m[2, 1], m[0, 2], m[1, 0]) for m in
                         (ca.mtimes(ca.jacobian(ca.vec(rotation), q_sym[i]).reshape((3, 3)), rotation.T)
                          for i in range(3))])
    spins = ca.Function("spins", [q_sym], [arc_spin(q_sym, rotation, s), by_ad])
    ours, expected = (v.full() for v in spins(np.array(q)))
    np.testing.assert_allclose(ours, expected, rtol=0, atol=1e-14 * s)


@pytest.mark.parametrize("q", [(0.0, 0.0, 0.7), (1e-3, -2e-3, 0.5), (4.0, 5.0, -1.0), (6.6, 0.2, 0.0), (6.7, 0.1, 2.0),
                               (9.0, -14.0, 3.0), (40.0, 25.0, 0.0)])
def test_closed_form_load_work_is_the_arc_transforms_derivative(q):
    """``arc_load_work`` (closed form) against CasADi's derivatives of the arc transform, ``dp/dq^T F + spin^T
    (M - p x F)``, and its ``q``-Jacobian (the Jacobian's local block), on both sides of the series switch
    (``theta^2 = 1e-2`` at |k| = 6.67 1/m here)."""
    from tdcr_nlp.model.kinematics import arc_transform
    from tdcr_nlp.model.virtual_work import arc_load_work, arc_spin

    s = 0.015
    q_sym, f_sym, m_sym = ca.SX.sym("q", 3), ca.SX.sym("F", 3), ca.SX.sym("M", 3)
    rotation, position = arc_transform(q_sym, s)
    by_ad = (ca.mtimes(ca.jacobian(position, q_sym).T, f_sym)
             + ca.mtimes(arc_spin(q_sym, rotation, s).T, m_sym - ca.cross(position, f_sym)))
    ours = arc_load_work(q_sym, f_sym, m_sym, s)
    both = ca.Function("w", [q_sym, f_sym, m_sym], [ours, by_ad, ca.jacobian(ours, q_sym), ca.jacobian(by_ad, q_sym)])
    rng = np.random.default_rng(3)
    for _ in range(5):
        force, moment = rng.normal(size=3), 0.02 * rng.normal(size=3)
        value, expected, jac, expected_jac = (v.full() for v in both(np.array(q), force, moment))
        np.testing.assert_allclose(value, expected, rtol=0, atol=1e-14 * np.abs(expected).max())
        np.testing.assert_allclose(jac, expected_jac, rtol=0, atol=1e-12 * np.abs(expected_jac).max())


def test_model_auto_keeps_the_balance_and_its_reductions_stay_exact():
    """``model: auto`` with ``balance: virtual_work``: the planar reduction, the dropped terms and ``w`` are
    chosen as for the proximal balance and meet the tolerance against the full virtual-work model; constant
    curvature (the proximal balance's one-arc model) is not used."""
    from tdcr_nlp.analysis.model_selection import choose_model

    robot = seed_robot()
    tau = robot.ninety_degree_tension()
    s_shape = (Step((0,), (tau, 0.0, 0.0)), Step((0, 8), (0.0, 2 * tau, 2 * tau)))
    sideways = Environment((-9.81, 0.0, 0.0))
    choice = choose_model(robot, s_shape, sideways, VIRTUAL_WORK, 1e-6)
    assert choice.options.balance == "virtual_work" and choice.options.planar
    assert to_record(choice)["balance"] == "virtual_work"
    full = run_sequence(robot, s_shape, sideways, replace(VIRTUAL_WORK, rod_points=20))
    auto = run_sequence(robot, s_shape, sideways, choice.options)
    assert full.success and auto.success
    gap = max(float(np.max(np.linalg.norm(a.disk_positions - b.disk_positions, axis=1)))
              for a, b in zip(full.steps, auto.steps, strict=True))
    assert gap <= 1e-6
    unloaded = (Step((0,), (1.0, 0.3, 0.0)),)
    assert choose_model(robot, unloaded, Environment(), ModelOptions()).options.constant_curvature
    kept = choose_model(robot, unloaded, Environment(), VIRTUAL_WORK)
    assert not kept.options.constant_curvature and kept.options.balance == "virtual_work"
    assert any("balance virtual_work kept" in reason for reason in kept.reasons)
