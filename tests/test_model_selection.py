"""model: auto -- the planar reduction on planar scenes, agreement with the full model, the reasons."""

from __future__ import annotations

import math
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from tdcr_nlp.analysis.model_selection import choose_model, planar_symmetry_problems
from tdcr_nlp.analysis.sequence import run_sequence
from tdcr_nlp.errors import ModelError
from tdcr_nlp.loading import Environment, PointWrench, Step
from tdcr_nlp.model.problem import ModelOptions
from tdcr_nlp.robot import RodSet, seed_robot
from tdcr_nlp.scenario import load_scenario

ROOT = Path(__file__).resolve().parents[1]
ROBOT = seed_robot()
TAU = ROBOT.ninety_degree_tension()
S_SHAPE = (Step((0,), (TAU, 0.0, 0.0)), Step((0, 8), (0.0, 2 * TAU, 2 * TAU)))


def max_disk_gap(a, b) -> float:
    return max(float(np.max(np.linalg.norm(x.disk_positions - y.disk_positions, axis=1)))
               for x, y in zip(a.steps, b.steps, strict=True))


@pytest.mark.parametrize("locking", ["internal_moment", "rod_axial"])
def test_planar_reduction_is_exact_on_a_planar_scene(locking):
    full = ModelOptions(locking=locking)
    planar = replace(full, planar=True)
    a = run_sequence(ROBOT, S_SHAPE, Environment((-9.81, 0.0, 0.0)), full)
    b = run_sequence(ROBOT, S_SHAPE, Environment((-9.81, 0.0, 0.0)), planar)
    assert a.success and b.success
    assert b.final.x.size < a.final.x.size / 2
    assert max_disk_gap(a, b) < 1e-12  # the same equations with ky = eps = 0 (no approximation)
    np.testing.assert_allclose(b.final.curvatures[:, 1:], 0.0, atol=0)
    assert np.max(np.abs(a.final.curvatures[:, 1:])) < 1e-12  # and the full model agrees that they vanish


@pytest.mark.parametrize("tolerance", [1e-5, 1e-6])
def test_auto_picks_planar_and_meets_the_tolerance(tolerance):
    choice = choose_model(ROBOT, S_SHAPE, Environment((-9.81, 0.0, 0.0)), ModelOptions(), tolerance)
    assert choice.options.planar and choice.options.gravity_terms and not choice.options.wrench_terms
    assert any("planar" in reason for reason in choice.reasons)
    full = run_sequence(ROBOT, S_SHAPE, Environment((-9.81, 0.0, 0.0)), ModelOptions(rod_points=20))
    auto = run_sequence(ROBOT, S_SHAPE, Environment((-9.81, 0.0, 0.0)), choice.options)
    assert full.success and auto.success
    assert max_disk_gap(full, auto) <= tolerance


def test_auto_keeps_the_full_model_for_3d_scenes():
    case1 = load_scenario(ROOT / "configs" / "paper_case1.yaml")
    choice = choose_model(case1.robot, case1.steps, case1.environment, case1.model, 1e-6)
    assert not choice.options.planar and choice.options.gravity_terms
    assert "step 2: tendon 1" in choice.reasons[0]  # 2.45 N at 120 deg against 0.49 N at 240 deg


def test_symmetry_checks_find_each_asymmetry():
    assert planar_symmetry_problems(ROBOT, S_SHAPE, Environment()) == []
    assert planar_symmetry_problems(ROBOT, S_SHAPE, Environment((0.0, -9.81, 0.0)))
    sideways = (Step((0,), (TAU, 0, 0), loads=(PointWrench(16, force=(0.0, 0.01, 0.0)),)),)
    assert planar_symmetry_problems(ROBOT, sideways, Environment())
    in_plane = (Step((0,), (TAU, 0, 0), loads=(PointWrench(16, force=(0.01, 0.0, -0.01), moment=(0.0, 1e-3, 0.0)),)),)
    assert planar_symmetry_problems(ROBOT, in_plane, Environment()) == []
    uneven = (Step((0,), (0.0, TAU, 0.5 * TAU)),)
    assert planar_symmetry_problems(ROBOT, uneven, Environment())
    lopsided = replace(ROBOT,
                       rods=RodSet(ROBOT.rods.radius, tuple(math.radians(a) for a in (30.0, 180.0, 300.0)), 0.5e-3))
    assert planar_symmetry_problems(lopsided, S_SHAPE, Environment())


def test_loads_keep_their_terms_and_unlocked_scenes_need_one_rod_point():
    loaded = (Step((0,), (TAU, 0, 0), loads=(PointWrench(16, force=(0.0, 0.0, -0.03)),)),)
    choice = choose_model(ROBOT, loaded, Environment(), ModelOptions(), 1e-6)
    assert choice.options.wrench_terms and choice.options.planar and choice.options.rod_points == 1
    full = run_sequence(ROBOT, loaded, Environment())
    auto = run_sequence(ROBOT, loaded, Environment(), choice.options)
    assert max_disk_gap(full, auto) < 1e-12


@pytest.mark.parametrize("tensions", [(2.0, 1.0, 0.3), (0.5, 2.5, 1.9), (3.0, 0.0, 3.0)])
def test_constant_curvature_is_exact_where_it_applies(tensions):
    steps = (Step((0,), tensions), Step((), tuple(0.5 * t for t in tensions)))
    choice = choose_model(ROBOT, steps, Environment(), ModelOptions(), 1e-6)
    assert choice.options.constant_curvature and "constant curvature" in choice.reasons[0]
    full = run_sequence(ROBOT, steps, Environment())
    auto = run_sequence(ROBOT, steps, Environment(), choice.options)
    assert full.success and auto.success and auto.final.x.size == 3
    assert max_disk_gap(full, auto) < 1e-12
    # compliance of a constant-curvature step is taken on the full model at the same state
    from tdcr_nlp.analysis.compliance import compliance

    np.testing.assert_allclose(compliance(auto.final).matrix, compliance(full.final).matrix, rtol=1e-8, atol=1e-12)


def test_constant_curvature_does_not_apply_with_friction_gravity_locks_or_mid_tendons():
    steps = (Step((0,), (2.0, 1.0, 0.3)),)
    assert not choose_model(replace(ROBOT, friction_coefficient=0.1), steps, Environment(),
                            ModelOptions()).options.constant_curvature
    assert not choose_model(ROBOT, steps, Environment((0.0, 0.0, -9.81)), ModelOptions()).options.constant_curvature
    assert not choose_model(ROBOT, (Step((0, 8), (2.0, 1.0, 0.3)),), Environment(),
                            ModelOptions()).options.constant_curvature
    with pytest.raises(ModelError, match="constant_curvature applies to an unlocked robot"):
        run_sequence(ROBOT, (Step((0, 8), (1.0, 0.0, 0.0)),), Environment(), ModelOptions(constant_curvature=True))


def test_rod_reference_picks_the_cheapest_measured_discretisation():
    """``reference="rod"``: the cheapest (balance, arcs per spacing) of ``ROD_GAP_M`` whose measured gap to the
    Cosserat rod, x2, meets the tolerance; virtual_work with exact rod lengths; the default reference keeps the
    balance and arcs as given."""
    from tdcr_nlp.analysis.model_selection import ROD_GAP_M, SAFETY_FACTOR

    case = load_scenario(ROOT / "configs" / "unlocked_3d_bend.yaml")
    pick = {}
    for tolerance in (0.1, 1e-2, 3e-3, 1e-3, 1e-5):
        choice = choose_model(case.robot, case.steps, case.environment, case.model, tolerance, reference="rod")
        pick[tolerance] = (choice.options.balance, choice.options.arcs_per_subsegment, choice.options.rod_length)
        assert "disk gap to the rod" in choice.reasons[-1]
        gap = ROD_GAP_M["unlocked"][pick[tolerance][:2]]
        assert (SAFETY_FACTOR * gap <= tolerance) == ("NOT within" not in choice.reasons[-1])
    assert pick[0.1] == ("proximal", 1, "chords")  # 24.3 mm x2 is within 0.1 m: MODEL.md PCC is the cheapest
    assert pick[1e-2] == ("virtual_work", 1, "exact")  # 2.7 mm
    assert pick[3e-3] == ("virtual_work", 2, "exact")  # 1.0 mm
    assert pick[1e-3] == ("virtual_work", 4, "exact")  # 0.28 mm
    assert pick[1e-5] == ("virtual_work", 8, "exact")  # the most accurate measured, and not within
    default = choose_model(case.robot, case.steps, case.environment, case.model, 1e-2)
    assert (default.options.balance, default.options.arcs_per_subsegment) == ("proximal", 1)
    with pytest.raises(ModelError, match="reference must be one of"):
        choose_model(case.robot, case.steps, case.environment, case.model, 1e-2, reference="cosserat")


def test_rod_reference_with_locks_uses_the_lockings_own_gaps():
    case = load_scenario(ROOT / "configs" / "paper_case2.yaml")
    moment = choose_model(case.robot, case.steps, case.environment, case.model, 5e-3, reference="rod")
    # internal_moment: 4.3 mm at best on paper_case2 (its formulation difference), so 5 mm is not met x2
    assert moment.options.balance == "virtual_work" and moment.options.arcs_per_subsegment == 8
    assert "NOT within" in moment.reasons[-1] and "rod_axial gets closer" in moment.reasons[-1]
    axial = replace(case.model, locking="rod_axial")
    for tolerance, arcs in ((6e-3, 1), (5e-3, 2)):  # rod_axial: 2.7 mm x2 = 5.4 mm at one arc, 1.0 mm at two
        choice = choose_model(case.robot, case.steps, case.environment, axial, tolerance, reference="rod")
        assert (choice.options.balance, choice.options.arcs_per_subsegment) == ("virtual_work", arcs)
    paper = choose_model(case.robot, case.steps, case.environment,
                         replace(case.model, locking="internal_moment_paper"), 5e-3, reference="rod")
    assert paper.options.balance == "proximal" and "no measured gap" in paper.reasons[-1]


def test_tolerance_reference_key_is_validated_and_read(tmp_path, capsys):
    from tdcr_nlp.cli import main

    text = (ROOT / "configs" / "auto_planar_s_shape.yaml").read_text()
    bad = tmp_path / "bad.yaml"
    bad.write_text(text.replace("tolerance_m: 1.0e-5,", "tolerance_m: 1.0e-5, tolerance_reference: cosserat,"))
    assert main(["validate", str(bad)]) == 2
    err = capsys.readouterr().err
    assert "model.tolerance_reference" in err and "discretisation" in err and "cosserat" in err
    good = tmp_path / "good.yaml"
    good.write_text(text.replace("tolerance_m: 1.0e-5,", "tolerance_m: 3.0e-3, tolerance_reference: rod,"))
    assert load_scenario(good).model_tolerance_reference == "rod"
    assert load_scenario(ROOT / "configs" / "auto_planar_s_shape.yaml").model_tolerance_reference == "discretisation"


@pytest.mark.slow
def test_rod_reference_choice_meets_its_tolerance_against_the_cosserat_rod():
    """The chosen model's disk gap to the speed-accuracy study's Cosserat reference is within the tolerance on a
    scene of the measurement (bend_tip_load: virtual_work at 2 arcs, measured 0.34 mm there, 1.0 mm at most)."""
    from tdcr_nlp.model.cosserat import CosseratOptions
    from tdcr_nlp.solve.cosserat import cosserat_sequence

    case = load_scenario(ROOT / "configs" / "bend_tip_load.yaml")
    choice = choose_model(case.robot, case.steps, case.environment, case.model, 3e-3, reference="rod")
    assert (choice.options.balance, choice.options.arcs_per_subsegment) == ("virtual_work", 2)
    finest = CosseratOptions(scheme="collocation", collocation_degree=3, intervals_per_subsegment=4)
    reference = cosserat_sequence(case.robot, case.steps, case.environment, finest)
    chosen = run_sequence(case.robot, case.steps, case.environment, choice.options)
    modelmd = run_sequence(case.robot, case.steps, case.environment, case.model)
    assert reference[-1].success and chosen.success and modelmd.success
    gap = float(np.max(np.linalg.norm(chosen.final.disk_positions - reference[-1].disk_positions, axis=1)))
    modelmd_gap = float(np.max(np.linalg.norm(modelmd.final.disk_positions - reference[-1].disk_positions, axis=1)))
    assert gap <= 3e-3 and gap < 0.5e-3  # measured 0.34 mm
    assert gap < 0.25 * modelmd_gap  # MODEL.md PCC: 2.9 mm here, and up to 24 mm on the measured scenes
