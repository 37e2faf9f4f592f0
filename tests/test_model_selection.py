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
