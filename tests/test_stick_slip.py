"""Stick-slip friction at the tendon holes (docs/model.md section 3.4): equality with the direction rule where
every hole slides one way, memory (a small drop releases only the proximal holes), hysteresis, the robustness
scenes without an equilibrium under the direction rule, and bad input."""

from __future__ import annotations

from dataclasses import replace
from functools import cache

import numpy as np
import pytest
import yaml

from helpers import scenario_problems

from tdcr_nlp.analysis import stick_slip
from tdcr_nlp.analysis.robustness import solve_scene, sweep_tasks
from tdcr_nlp.analysis.sequence import SequenceRunner, run_sequence, step_parameters, step_problem
from tdcr_nlp.analysis.stick_slip import hole_values, hysteresis_loop
from tdcr_nlp.errors import ModelError
from tdcr_nlp.loading import RELEASE, Environment, Step
from tdcr_nlp.model.problem import ModelOptions, build_statics_problem
from tdcr_nlp.robot import seed_robot
from tdcr_nlp.scenario import parse_scenario
from tdcr_nlp.solve.backends import SolverOptions

STICK_SLIP = ModelOptions(friction_model="stick_slip")
GRAVITY = Environment((0.0, 0.0, -9.81))


def robot(mu: float = 0.2, n_disks: int = 8):
    return seed_robot(n_disks=n_disks, lock_disks=(0, 4, 8), friction_coefficient=mu)


@cache
def dropped(drop: float, model: ModelOptions):
    """Tendon 0 pulled from rest in two rising steps, then dropped to ``drop`` times the 90-degree tension, under
    the friction model of ``model`` (gravity on)."""
    r = robot()
    tau = r.ninety_degree_tension()
    steps = [Step((), (tau, 0.0, 0.0)), Step((), (1.5 * tau, 0.0, 0.0)), Step((), (drop * tau, 0.0, 0.0))]
    return run_sequence(r, steps, GRAVITY, model)


def pulled_then_dropped(drop: float):
    """:func:`dropped` under both friction models: (direction rule, stick-slip)."""
    return dropped(drop, ModelOptions()), dropped(drop, STICK_SLIP)


def test_monotone_pull_from_rest_equals_the_direction_rule():
    rule, stick = pulled_then_dropped(0.3)
    for a, b in zip(rule.steps[:2], stick.steps[:2], strict=True):
        assert a.success and b.success and b.stability.stable
        # every hole of the pulled tendon slides in pull: the equations of the direction rule with s = +1
        holes = b.hole_state
        pulled = slice(0, 8)
        assert np.all(holes.stuck[pulled] == 0.0) and np.all(holes.direction[pulled] == 1.0)
        assert np.max(np.abs(a.disk_positions - b.disk_positions)) < 1e-9
        np.testing.assert_allclose(b.tendon_tensions, a.tendon_tensions, rtol=1e-9, atol=1e-12)


def test_a_large_drop_slides_every_hole_in_release_and_equals_the_direction_rule():
    rule, stick = pulled_then_dropped(0.3)
    a, b = rule.steps[2], stick.steps[2]
    assert a.success and b.success and np.all(a.friction_direction[0] == RELEASE)
    holes = b.hole_state
    assert np.all(holes.stuck[:8] == 0.0) and np.all(holes.direction[:8] == -1.0)
    assert np.max(np.abs(a.disk_positions - b.disk_positions)) < 1e-9


def test_a_small_drop_sticks_where_the_direction_rule_releases_the_whole_tendon():
    stick = dropped(1.47, STICK_SLIP)  # 2 % below the 1.5 tau of step 2: inside every hole's cone
    before, after = stick.steps[1], stick.steps[2]
    assert after.success and after.stability.stable
    assert np.all(after.hole_state.stuck[:8] == 1.0)
    values = hole_values(step_problem(after), after.x, step_parameters(step_problem(after), after))
    assert np.all(np.abs(values.log_ratio[:8]) <= robot().friction_coefficient * values.beta[:8] * (1 + 1e-9))
    np.testing.assert_allclose(values.sigma[:8], before.hole_state.material[:8], atol=1e-12)
    assert np.max(np.abs(after.disk_positions - before.disk_positions)) < 1e-9  # static friction holds
    # the direction rule cannot hold that shape: its step 2 (the same two pulls) is far from an equilibrium at the
    # dropped tension with tendon 0 released (where the rule's own step 3 ends: the slow test below)
    held = dropped(0.3, ModelOptions()).steps[1]
    problem = step_problem(held)
    np.testing.assert_allclose(held.disk_positions, before.disk_positions, rtol=0, atol=1e-9)
    rule_step_3 = replace(held, tensions=after.tensions, friction_direction=np.array([RELEASE, 1.0, 1.0]))
    assert np.max(np.abs(problem.residual(held.x, step_parameters(problem, rule_step_3)).full())) > 0.5  # ~2


@pytest.mark.slow
def test_after_a_small_drop_the_direction_rule_moves_the_robot():
    """The direction rule's own step 3 after the small drop: every hole of tendon 0 released, the robot moves by
    more than a centimetre (slow: the released path meets a fold and ends in the pseudo-transient fallback)."""
    rule, stick = pulled_then_dropped(1.47)
    assert np.all(rule.steps[2].friction_direction[0] == RELEASE)
    assert np.max(np.abs(rule.steps[2].disk_positions - stick.steps[2].disk_positions)) > 0.01


def test_a_moderate_drop_releases_the_base_hole_and_the_next_one_sticks():
    stick = dropped(1.35, STICK_SLIP)
    after = stick.steps[2]
    assert after.success and after.stability.stable
    holes = after.hole_state
    assert holes.stuck[0] == 0.0 and holes.direction[0] == -1.0 and holes.stuck[1] == 1.0
    values = hole_values(step_problem(after), after.x, step_parameters(step_problem(after), after))
    cone = robot().friction_coefficient * values.beta[:8] * (1 + 1e-9) + 1e-12
    assert np.all(np.abs(values.log_ratio[:8]) <= cone)


def test_hysteresis_loop_widens_with_friction_and_closes_without():
    widths = {}
    for mu in (0.0, 0.1, 0.2):
        r = robot(mu)
        loop = hysteresis_loop(r, 0, np.linspace(0.25, 1.5, 4) * r.ninety_degree_tension())
        assert loop.success
        widths[mu] = loop.width
        # at the top of the loop both branches meet
        np.testing.assert_allclose(loop.loading[-1], loop.unloading[-1], atol=1e-12)
    assert widths[0.0] < 1e-9
    assert 1e-3 < widths[0.1] < widths[0.2]


def test_mu_zero_builds_no_hole_unknowns():
    problem = build_statics_problem(robot(0.0), STICK_SLIP, ())
    assert problem.n_holes == 0
    assert build_statics_problem(robot(0.2), STICK_SLIP, ()).n_holes == 3 * 8


def test_stiffness_eliminates_the_hole_rows():
    stick = dropped(1.47, STICK_SLIP)
    step = stick.steps[2]
    problem = step_problem(step)
    stiffness = problem.stiffness(step.x, step_parameters(problem, step))
    assert stiffness.shape == (problem.n_q, problem.n_q) and np.all(np.isfinite(stiffness))
    assert step.stability.stable


def _scene(index: int):
    tasks = sweep_tasks(index + 1, 2026, direct_subset=0, model=STICK_SLIP)
    return solve_scene(tasks[index])


def test_robustness_scene_without_equilibrium_under_the_direction_rule_converges():
    # scene 910 has no equilibrium at its failed step under the direction rule (README "Results")
    rows = _scene(910).rows
    assert all(r["continuation_success"] and r["stable"] for r in rows)
    assert len(rows) == len(sweep_tasks(911, 2026, direct_subset=0)[910].scene.steps)


@pytest.mark.slow
@pytest.mark.parametrize("index", [233, 660, 864, 882])
def test_robustness_scenes_without_equilibrium_under_the_direction_rule_converge(index):
    rows = _scene(index).rows
    assert all(r["continuation_success"] and r["stable"] for r in rows)


@pytest.mark.slow
@pytest.mark.parametrize("index", [71, 371])
def test_the_longest_robustness_scenes_without_equilibrium_under_the_direction_rule_converge(index):
    """The same check on the two longest scenes (about 54 s and 14 s of CPU, 2026-12-18, branch sweep; 210 s and
    85 s before a stall where the hole modes change stopped trying snaps): the active set needs tens of passes per
    increment there (docs/benchmarks.md, "Stick-slip robustness sweep"). Slow, in `.ci/run` again since that cut
    (they had a ``stress`` mark outside it while they took minutes)."""
    rows = _scene(index).rows
    assert all(r["continuation_success"] and r["stable"] for r in rows)


def _rescued_scene(index: int, monkeypatch, solver=None):
    """Scene ``index`` of the stick-slip sweep solved by the runner (``solver``: its SolverOptions), with every
    answer of the complementarity rescue (docs/model.md section 3.4, "Rescue") recorded as ``(problem, state, x,
    modes, p, slack)``."""
    found = []
    original = stick_slip.settle_complementarity

    def recorded(problem, chain, x0, p, *, state, slack):
        answer = original(problem, chain, x0, p, state=state, slack=slack)
        if answer is not None:
            found.append((problem, state, answer[0], answer[1], p, slack))
        return answer

    monkeypatch.setattr(stick_slip, "settle_complementarity", recorded)
    scene = sweep_tasks(index + 1, 2026, direct_subset=0, model=STICK_SLIP)[index].scene
    return SequenceRunner(scene.robot, STICK_SLIP, solver).run(scene.steps, scene.environment), found


def _assert_physical(result, found):
    """Every step converged to a stable equilibrium whose residual, re-evaluated at the returned point with its
    hole modes, is within the tolerance, every hole inside its friction cone and every sliding hole on its cone's
    edge in its direction; at every rescued point the slips from the increment's start agree with the modes
    (except on slack tendons, whose holes take up slack in pull)."""
    assert result.success and found
    for step in result.steps:
        assert step.success and step.stability.stable
        problem = step_problem(step)
        p = step_parameters(problem, step)
        assert np.max(np.abs(problem.residual(step.x, p).full())) <= 1e-10
        mu = step.robot.friction_coefficient
        values = hole_values(problem, step.x, p)
        assert np.all(np.abs(values.log_ratio) <= mu * values.beta * (1 + 1e-9) + 1e-12)
        sliding = step.hole_state.stuck < 0.5
        edge = values.log_ratio + step.hole_state.direction * mu * values.beta
        assert np.all(np.abs(edge[sliding]) <= 1e-9)
    for problem, state, x, modes, p, slack in found:
        mu = problem.robot.friction_coefficient
        values = hole_values(problem, x, modes.apply(problem, p))
        slip = values.sigma - state.material
        stuck, sliding = modes.stuck > 0.5, (modes.stuck < 0.5) & ~slack
        assert np.all(np.abs(slip[stuck]) <= 1e-12 * problem.robot.length)  # a stuck hole does not move
        assert np.all(modes.direction[sliding] * slip[sliding] <= 1e-12 * problem.robot.length)  # slips its way
        assert np.all(np.abs(values.log_ratio) <= mu * values.beta * (1 + 1e-9) + 1e-12)


@pytest.mark.slow
@pytest.mark.filterwarnings("ignore:overflow encountered in dot:RuntimeWarning")  # the settling tried before
def test_a_lock_release_whose_active_set_cycles_is_rescued_as_a_complementarity_problem(monkeypatch):
    """Scene 885 (mu 0.23): step 2 releases locks 0 and 16; the one-at-a-time active set of the fade's first
    increment cycles, and the overdamped motion with the modes fixed diverges (the step failed until 2026-12-18,
    docs/benchmarks.md). The release, solved as one complementarity problem, converges (about 6 s of CPU)."""
    result, found = _rescued_scene(885, monkeypatch)
    _assert_physical(result, found)
    assert result.steps[1].snap_through_at == 0.0  # the release, as one move


@pytest.mark.slow
@pytest.mark.skipif(__import__("tdcr_nlp.solve.compiled", fromlist=["x"]).find_compiler() is None,
                    reason="no C compiler on this machine")
def test_a_fold_without_snap_target_is_rescued_as_a_complementarity_problem(monkeypatch):
    """Scene 670 (mu 0.25): step 2's loading meets a fold in increment 5/8 with consistent modes, and the
    overdamped motion with the modes fixed does not settle (the step failed until 2026-12-18). The motion with
    every hole's mode following it settles in a stable equilibrium. Compiled, as the sweep runs it (about 45 s of
    CPU once the unlocked stick-slip core is compiled, about 70 s of compiler CPU once per build cache; through
    the virtual machine it takes minutes)."""
    result, found = _rescued_scene(670, monkeypatch, SolverOptions(compiled=True))
    _assert_physical(result, found)
    assert result.steps[1].snap_through_at is not None


SCENARIO = """
robot:
  length_m: 0.24
  n_disks: 8
  backbone: {diameter_m: 0.7e-3, youngs_modulus_Pa: 5.3e+10, poisson_ratio: 0.3}
  tendons:
    - {angle_deg: 0, radius_m: 4.25e-3, end_disk: 8}
  friction_coefficient: 0.2
model: {friction_model: stick_slip}
sequence:
  - {locked: [], tensions_N: [1.0]}
"""


def _problems(edit) -> str:
    return scenario_problems(SCENARIO, edit)


def test_scenario_keys_reach_the_model():
    data = yaml.safe_load(SCENARIO)
    data["robot"].update(tendon_diameter_m=0.5e-3, tendon_modulus_Pa=100e9)
    scenario = parse_scenario(data)
    assert scenario.model.friction_model == "stick_slip"
    assert scenario.robot.tendon_diameter == 0.5e-3 and scenario.robot.tendon_modulus == 100e9
    assert parse_scenario(yaml.safe_load(SCENARIO.replace("model: {friction_model: stick_slip}", ""))).model \
        .friction_model == "direction_rule"


def test_bad_friction_input_is_named_with_its_key_path():
    message = _problems(lambda d: d["model"].update(friction_model="coulomb"))
    assert "model.friction_model" in message and "coulomb" in message and "stick_slip" in message
    message = _problems(lambda d: d["robot"].pop("friction_coefficient"))
    assert "robot.friction_coefficient" in message and "stick_slip" in message
    message = _problems(lambda d: d["robot"].update(friction_coefficient=-0.1))
    assert "robot.friction_coefficient" in message
    message = _problems(lambda d: d["robot"].update(tendon_modulus_Pa=-1.0, tendon_diameter_m=0.0))
    assert "robot.tendon_modulus_Pa" in message and "robot.tendon_diameter_m" in message
    with pytest.raises(ModelError, match="friction_model"):
        ModelOptions(friction_model="coulomb")
    with pytest.raises(ModelError, match="tendon_modulus"):
        seed_robot().__class__(**{**seed_robot().__dict__, "tendon_modulus": -1.0})
