"""``rod_length: exact`` (docs/model.md section 6.1): the arc length of each rod's curve, against the chord sums
that converge to it like ``1/w^2``, and a solved scenario against many chords."""

from __future__ import annotations

import math
from dataclasses import replace
from pathlib import Path

import casadi as ca
import numpy as np
import pytest

from tdcr_nlp.analysis.sequence import run_sequence
from tdcr_nlp.errors import ModelError
from tdcr_nlp.model.loads import subsegment_rod_lengths
from tdcr_nlp.model.jacobian import total_instructions
from tdcr_nlp.model.problem import ModelOptions, build_core, geometry_key
from tdcr_nlp.robot import seed_robot
from tdcr_nlp.scenario import load_scenario

CONFIGS = Path(__file__).resolve().parents[1] / "configs"
ROBOT = seed_robot(n_disks=16, lock_disks=(0, 8, 16))
ARC = ROBOT.length / ROBOT.n_disks  # one disk spacing [m]
# (kx, ky, eps) [1/m] of two arcs: bent both ways and twisted (0.2 and 0.1 rad per arc), and untwisted
STATES = {
    "twisted": np.array([[5.0, -3.0, 13.0], [-8.0, 2.0, -7.0]]).T,
    "untwisted": np.array([[12.0, 4.0, 0.0], [-3.0, -9.0, 0.0]]).T,
}


def lengths(state: np.ndarray, chords: int | None, arc: float = ARC / 2) -> np.ndarray:
    """The (n_b,) rod lengths [m] of a subsegment made of the two arcs of ``state`` (``chords`` None: exact)."""
    q = ca.SX.sym("q", 3, state.shape[1])
    value = subsegment_rod_lengths(ROBOT, [q[:, i] for i in range(state.shape[1])], arc, chords)
    return ca.Function("lengths", [q], [value])(state).full().ravel()


@pytest.mark.parametrize("name", sorted(STATES))
def test_chord_sums_converge_to_the_exact_length_like_one_over_w_squared(name):
    state = STATES[name]
    exact = lengths(state, None)
    chords = {w: lengths(state, w) for w in (10, 20, 40, 80, 160)}
    errors = {w: value - exact for w, value in chords.items()}
    assert np.all(np.abs(errors[10]) > 1e-9)  # chords are measurably short of the arc
    assert np.all(errors[10] < 0)  # a chord is never longer than its arc
    for w in (10, 20, 40, 80):
        np.testing.assert_allclose(errors[2 * w] / errors[w], 0.25, rtol=1e-3)
    # Richardson extrapolation of the chord sums (error O(1/w^4)) is the exact length to rounding
    extrapolated = (4.0 * chords[160] - chords[80]) / 3.0
    np.testing.assert_allclose(exact, extrapolated, rtol=1e-12, atol=0)


def test_without_twist_the_length_is_the_closed_form():
    """``l |1 - r_b (kx cos psi + ky sin psi)|`` per arc: the integrand is constant."""
    state = STATES["untwisted"]
    rods = ROBOT.rods
    assert rods is not None
    expected = [sum(ARC / 2 * (1.0 - rods.radius * (kx * math.cos(psi) + ky * math.sin(psi)))
                    for kx, ky, _ in state.T) for psi in rods.angles]
    np.testing.assert_allclose(lengths(state, None), expected, rtol=1e-15, atol=0)


def test_exact_rod_lengths_are_cheaper_than_ten_chords():
    rob = seed_robot(n_disks=8, lock_disks=(0, 4, 8))
    counts = {rule: total_instructions(build_core(geometry_key(rob), ModelOptions(rod_length=rule), 1)
                                       .functions["rod_lengths"]) for rule in ("chords", "exact")}
    assert counts["exact"] < counts["chords"] / 3, counts


def test_a_scenario_file_selects_exact_rod_lengths(tmp_path):
    text = (CONFIGS / "paper_case1.yaml").read_text()
    assert "  rod_points: 10\n" in text
    path = tmp_path / "exact.yaml"
    path.write_text(text.replace("  rod_points: 10\n", "  rod_points: 10\n  rod_length: exact\n"))
    assert load_scenario(path).model.rod_length == "exact"
    assert load_scenario(CONFIGS / "paper_case1.yaml").model.rod_length == "chords"  # the default


def test_unknown_rule_is_refused():
    with pytest.raises(ModelError, match="rod_length must be one of"):
        ModelOptions(rod_length="exakt")


def _disk_gap(a, b) -> float:
    return max(float(np.max(np.linalg.norm(x.disk_positions - y.disk_positions, axis=1)))
               for x, y in zip(a.steps, b.steps, strict=True))


def _solved(points: int, rule: str):
    scenario = load_scenario(CONFIGS / "paper_case2.yaml")  # 3D, a locked portion in step 2
    options = replace(scenario.model, locking="rod_axial", rod_points=points, rod_length=rule)
    result = run_sequence(scenario.robot, scenario.steps, scenario.environment, options, scenario.solver)
    assert result.success
    return result


@pytest.mark.slow
def test_a_locked_scene_with_exact_lengths_is_the_limit_of_many_chords():
    """Slow (three 16-disk sequences, one with 40 rod points): the default run checks that the chord sums
    converge to the exact length like 1/w^2 (above) and the exact lengths' Jacobian against central differences
    and the dense one (test_jacobian.py)."""
    exact, w10, w40 = _solved(10, "exact"), _solved(10, "chords"), _solved(40, "chords")
    gap10, gap40 = _disk_gap(w10, exact), _disk_gap(w40, exact)
    assert 1e-7 < gap10 < 1e-5  # w = 10 (the default) is visibly off (1.5e-6 m)
    assert 12.0 < gap10 / gap40 < 20.0  # ~ (40 / 10)^2: the disks converge like the lengths, 1/w^2


@pytest.mark.slow
def test_a_locked_scene_with_exact_lengths_agrees_with_two_hundred_chords():
    assert _disk_gap(_solved(200, "chords"), _solved(10, "exact")) < 1e-8  # measured 3.7e-9 m
