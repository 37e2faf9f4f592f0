"""Tests of the robustness sweep's tools (tdcr_nlp.analysis.robustness): the equilibrium census that tells a
model without a stable equilibrium from a failing method, and the sweep's summary."""

from __future__ import annotations

import numpy as np

from helpers import problem, robot
from tdcr_nlp.analysis.robustness import equilibrium_census, robustness_sweep, summarise, total_bend_deg

SMALL_GRID = {"bends_deg": (30, 150, 270, 510, 750), "directions_deg": (0, 90, 180, 270)}


def test_census_finds_the_single_stable_ninety_degree_bend():
    prob = problem("internal_moment", ())
    p = prob.parameters(tensions=np.array([robot().ninety_degree_tension(), 0.0, 0.0]))
    census = equilibrium_census(prob, p, **SMALL_GRID)
    assert census.starts == 20
    assert census.stable == 1
    assert abs(census.stable_bends_deg[0] - 90.0) < 1.0  # the seed's 90-degree tension (89.88 degrees at the tip)


def test_census_finds_no_stable_equilibrium_where_release_friction_cannot_hold_the_bend():
    rough = robot(friction_coefficient=0.4)
    prob = problem("internal_moment", (), rough)
    p = prob.parameters(
        tensions=np.array([2.0 * rough.ninety_degree_tension(), 0.0, 0.0]),
        friction_direction=np.array([-1.0, 1.0, 1.0])
    )
    census = equilibrium_census(prob, p, **SMALL_GRID)
    assert census.stable == 0


def test_total_bend_of_a_constant_curvature_shape():
    prob = problem("internal_moment", ())
    x = np.zeros(prob.n_x)
    x[: prob.n_q] = np.tile([0.6, 0.8, 0.0], prob.n_q // 3) * (np.pi / 2) / robot().length
    assert abs(total_bend_deg(prob, x) - 90.0) < 1e-12


def test_small_sweep_summary_is_consistent():
    rows = robustness_sweep(n_scenes=4, seed=7, methods=("newton",), direct_subset=2)
    summary = summarise(rows)
    assert summary["scenes"] == 4
    assert summary["steps"] == len(rows)
    failed = {r["scene"] for r in rows if not r["continuation_success"]}
    assert summary["scenes_converged_share"] == 1.0 - len(failed) / 4
    assert {f["scene"] for f in summary["failed_scenes"]} == failed
    assert all("census" in f and f["reason"] for f in summary["failed_scenes"])
    assert all(r["residual_norm"] < 1e-9 for r in rows if r["continuation_success"])
    # the direct solves ran for the first two scenes only
    assert all("newton_warm_success" in r for r in rows if r["scene"] < 2 and r["step"] > 1)
    assert not any("newton_warm_success" in r for r in rows if r["scene"] >= 2)
