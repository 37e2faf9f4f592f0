"""Tests of the robustness sweep's tools (tdcr_nlp.analysis.robustness): the equilibrium census that tells a
model without a stable equilibrium from a failing method, and the sweep's summary."""

from __future__ import annotations

from functools import partial

import numpy as np
import pytest

from helpers import problem, robot
from tdcr_nlp.analysis import robustness
from tdcr_nlp.analysis.robustness import (
    RandomScene,
    SceneTask,
    equilibrium_census,
    robustness_sweep,
    solve_scene,
    summarise,
    total_bend_deg,
)
from tdcr_nlp.loading import Environment, Step
from tdcr_nlp.model.problem import ModelOptions
from tdcr_nlp.robot import seed_robot

SMALL_GRID = {"bends_deg": (30, 150, 270, 510, 750), "directions_deg": (0, 90, 180, 270)}


def test_census_finds_the_single_stable_ninety_degree_bend():
    prob = problem("internal_moment", ())
    p = prob.parameters(tensions=np.array([robot().ninety_degree_tension(), 0.0, 0.0]))
    census = equilibrium_census(prob, p, **SMALL_GRID)
    assert census.starts == 20
    assert census.stable == 1
    assert abs(census.stable_bends_deg[0] - 90.0) < 1.0  # the seed's 90-degree tension (89.88 degrees at the tip)


@pytest.mark.slow
def test_census_finds_no_stable_equilibrium_where_release_friction_cannot_hold_the_bend():
    """The 16-disk robot (slow: twenty starts on its problem; the default suite checks the same finding on a
    six-disk robot, the failed scene's census in test_sweep_summary_names_the_failed_scene_with_its_census)."""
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


@pytest.mark.slow  # a scene without equilibrium and its census; the default run keeps the census of the 90-degree bend
def test_sweep_summary_names_the_failed_scene_with_its_census(monkeypatch):
    """Two seeded random scenes (seed 7: both converge) and a scene that cannot converge: capstan friction in
    the release direction (mu = 0.4) leaves no equilibrium at step 2. The summary counts it, names it with its
    step, reason and census, and keeps it out of the converged share."""
    monkeypatch.setattr(robustness, "equilibrium_census", partial(equilibrium_census, **SMALL_GRID))
    rows = robustness_sweep(n_scenes=2, seed=7, methods=("newton",), direct_subset=1)
    assert all(r["continuation_success"] for r in rows)
    assert all(r["residual_norm"] < 1e-9 for r in rows)
    # the direct solves ran for the first scene only
    assert all("newton_warm_success" in r for r in rows if r["scene"] == 0 and r["step"] > 1)
    assert not any("newton_warm_success" in r for r in rows if r["scene"] == 1)
    rough = seed_robot(n_disks=6, lock_disks=(0, 6), friction_coefficient=0.4)
    tau = rough.ninety_degree_tension()
    steps = (Step((), (3.0 * tau, 0.0, 0.0)), Step((), (2.0 * tau, 0.0, 0.0)), Step((), (tau, 0.0, 0.0)))
    failing = solve_scene(SceneTask(RandomScene(2, rough, steps, Environment(), 3.0), (), ModelOptions()))
    assert [r["continuation_success"] for r in failing.rows] == [True, False]  # it stops at the failed step
    assert "FAILED" in failing.message
    summary = summarise(rows + list(failing.rows))
    assert summary["scenes"] == 3 and summary["steps"] == len(rows) + 2
    assert summary["scenes_converged_share"] == pytest.approx(2 / 3, rel=1e-15)
    (failed,) = summary["failed_scenes"]
    assert failed["scene"] == 2 and failed["step"] == 2 and "capstan" in failed["reason"]
    assert failed["census"] == {"starts": 20, "equilibria": 0, "stable": 0}
    assert summary["failed_scenes_without_any_stable_equilibrium"] == [2]
    assert summary["converged_share_of_scenes_with_a_stable_equilibrium"] == 1.0
    assert summary["largest_residual_of_converged_steps"] == max(r["residual_norm"] for r in rows + [failing.rows[0]])


def test_stick_slip_study_draws_the_scenes_of_the_direction_rule_study_and_runs_them_compiled():
    """configs/studies/robustness_stick_slip.yaml: the scenes of robustness.yaml (seed and ranges unchanged),
    under stick-slip; both studies run compiled."""
    from tdcr_nlp.study_config import load_study, study_pieces

    plans = [study_pieces(load_study(f"configs/studies/{name}.yaml"))
             for name in ("robustness", "robustness_stick_slip")]
    assert all(plan is not None for plan in plans)
    (_, rule, _), (_, stick_slip, _) = plans  # type: ignore[misc]
    assert len(stick_slip) == 1000 and [t.scene for t in stick_slip] == [t.scene for t in rule]
    assert all(t.model.friction_model == "stick_slip" and t.solver.compiled is True for t in stick_slip)
    assert all(t.model.friction_model == "direction_rule" and t.solver.compiled is True for t in rule)


@pytest.mark.slow
@pytest.mark.skipif(__import__("tdcr_nlp.solve.compiled", fromlist=["x"]).find_compiler() is None,
                    reason="no C compiler on this machine")
def test_a_compiled_stick_slip_scene_gives_the_rows_of_the_virtual_machine_bit_for_bit():
    """A small stick-slip scene (a 4-disk robot, two cores to compile) solved through the CasADi virtual machine
    and through compiled C: the same rows, every float equal (slow: the compiles)."""
    from tdcr_nlp.solve.backends import SolverOptions

    rough = seed_robot(n_disks=4, lock_disks=(0, 2, 4), friction_coefficient=0.2)
    tau = rough.ninety_degree_tension()
    steps = (Step((), (1.5 * tau, 0.0, 0.0)), Step((0, 2), (1.4 * tau, 0.5 * tau, 0.0)),
             Step((), (0.8 * tau, 0.5 * tau, 0.0)))
    scene = RandomScene(0, rough, steps, Environment((0.0, 0.0, -9.81)), 1.5)
    model = ModelOptions(friction_model="stick_slip")
    virtual_machine = solve_scene(SceneTask(scene, (), model)).rows
    compiled = solve_scene(SceneTask(scene, (), model, SolverOptions(compiled=True))).rows
    assert all(r["continuation_success"] and r["stable"] for r in virtual_machine)
    assert compiled == virtual_machine


@pytest.mark.slow
@pytest.mark.skipif(__import__("tdcr_nlp.solve.compiled", fromlist=["x"]).find_compiler() is None,
                    reason="no C compiler on this machine")
def test_a_compiled_scene_solves_its_direct_solves_and_census_compiled_with_the_rows_of_the_virtual_machine(
        monkeypatch):
    """A scene whose second step has no equilibrium (the 6-disk robot of the test above), with every method's
    direct solves, solved through the CasADi virtual machine and with ``compiled`` on: the same rows bit for bit,
    census included, and in the compiled run every back-end gets compiled Functions (IPOPT for its constraint
    Jacobian; its residual is the SX graph), the direct solves' and the census's too (slow: one compile)."""
    from tdcr_nlp.solve import backends
    from tdcr_nlp.solve.backends import METHODS, SolverOptions
    from tdcr_nlp.solve.compiled import resolve_compiled

    monkeypatch.setattr(robustness, "equilibrium_census", partial(equilibrium_census, **SMALL_GRID))
    evaluated: set[tuple[str, bool]] = set()
    functions = backends._Backend.functions

    def spy(self, problem):
        evaluated.add((self.name, resolve_compiled(self.compiled)))
        return functions(self, problem)

    monkeypatch.setattr(backends._Backend, "functions", spy)
    rough = seed_robot(n_disks=6, lock_disks=(0, 6), friction_coefficient=0.4)
    tau = rough.ninety_degree_tension()
    steps = (Step((), (3.0 * tau, 0.0, 0.0)), Step((), (2.0 * tau, 0.0, 0.0)))
    scene = RandomScene(0, rough, steps, Environment(), 3.0)
    virtual_machine = solve_scene(SceneTask(scene, METHODS, ModelOptions())).rows
    assert virtual_machine[-1]["census_starts"] == 20 and not virtual_machine[-1]["continuation_success"]
    assert {compiled for _, compiled in evaluated} == {False}
    evaluated.clear()
    compiled = solve_scene(SceneTask(scene, METHODS, ModelOptions(), SolverOptions(compiled=True))).rows
    assert compiled == virtual_machine
    assert {name for name, _ in evaluated} == set(METHODS)
    assert {compiled for _, compiled in evaluated} == {True}
