"""Tests of the runner's hot path (tdcr_nlp.solve.engine and its use in tdcr_nlp.analysis.sequence): buffered
evaluation equals the Functions, the reused Jacobian never accepts what the Newton test would reject, one
Jacobian per warm step, and the cheap stability test agrees with the eigenvalues wherever it decides."""

from __future__ import annotations

import numpy as np
import pytest

from helpers import GRAVITY, TAU1, TAU2, case1, case3, problem, robot
from tdcr_nlp.analysis import continuation as continuation_module
from tdcr_nlp.analysis.robustness import random_scene
from tdcr_nlp.analysis.sequence import SequenceRunner, Stability, run_sequence, step_parameters, step_problem
from tdcr_nlp.loading import Environment, Step
from tdcr_nlp.model.problem import ModelOptions
from tdcr_nlp.solve.engine import FunctionBuffers, ProblemEvaluator, chord_correct, evaluator


def _bent_locked_state(locking="rod_axial"):
    prob = problem(locking, (0, 8), robot(friction_coefficient=0.2))
    rng = np.random.default_rng(3)
    x = np.concatenate([rng.normal(0.0, 3.0, prob.n_q), rng.normal(0.0, 1e-3, prob.n_x - prob.n_q)])
    p = prob.parameters(tensions=np.array([1.5, 0.4, 2.0]), gravity=np.array(GRAVITY),
                        locked_lengths=np.full(len(prob.portions) * 3, 0.12),
                        friction_direction=np.array([1.0, -1.0, 1.0]))
    return prob, x, p


@pytest.mark.parametrize("locking", ["internal_moment", "rod_axial"])
def test_buffered_evaluation_equals_the_functions(locking):
    prob, x, p = _bent_locked_state(locking)
    ev = evaluator(prob)
    np.testing.assert_array_equal(ev.residual(x, p), prob.residual(x, p).full().ravel())
    lin = ev.linearize(x, p)
    np.testing.assert_array_equal(lin.jacobian, prob.residual_jacobian(x, p)[0].full())
    np.testing.assert_array_equal(lin.residual, prob.residual_jacobian(x, p)[1].full().ravel())
    np.testing.assert_allclose(lin.inverse @ lin.jacobian, np.eye(prob.n_x), atol=1e-8)
    outputs = ev.outputs(x, p)
    np.testing.assert_array_equal(outputs["T_base_disk"], prob.disk_frames(x).full())
    np.testing.assert_array_equal(outputs["t"], prob.tendon_piece_tensions(x, p).full())
    np.testing.assert_array_equal(outputs["ell"], prob.rod_lengths(x[: prob.n_q]).full())
    np.testing.assert_array_equal(outputs["f"], prob.rod_forces(x, p).full())
    dp = np.random.default_rng(4).normal(size=prob.n_p)
    np.testing.assert_array_equal(ev.direction(x, p, dp), prob.residual_parameter_direction(x, p, dp).full().ravel())
    terms = ev.compliance_terms(x, p)
    np.testing.assert_array_equal(terms["Jw"], prob.residual_tip_wrench_jacobian(x, p).full())
    pose, pose_jacobian = prob.tip_pose_jacobian(x)
    np.testing.assert_array_equal(terms["pose"].ravel(), pose.full().ravel())
    np.testing.assert_array_equal(terms["J_pose"], pose_jacobian.full())


def test_function_buffers_keep_inputs_left_out():
    prob, x, p = _bent_locked_state()
    buffers = FunctionBuffers(prob.residual)
    first = buffers(x, p)[0].copy()
    again = buffers(x)[0]  # p kept from the last call
    np.testing.assert_array_equal(first, again)


@pytest.mark.parametrize("distance", [0.0, 0.05, 0.5, 3.0])
def test_chord_success_means_the_residual_at_the_returned_point_meets_the_tolerance(distance):
    """A stale Jacobian (from a point ``distance`` away) may fail, but it never reports success at a point
    whose residual, re-evaluated independently, is above the tolerance."""
    prob = problem("internal_moment", (0, 8))
    result = case1("internal_moment")
    step = result.steps[1]
    x_star, p = step.x, step_parameters(prob, step)
    rng = np.random.default_rng(int(distance * 100))
    ev = evaluator(prob)
    stale = ev.linearize(x_star + distance * rng.normal(size=prob.n_x) * prob.x_scale, p)
    tolerance = 1e-10
    for _ in range(5):
        start = x_star + 0.3 * rng.normal(size=prob.n_x) * prob.x_scale
        chord = chord_correct(ev, stale, start, p, tolerance)
        independent = float(np.max(np.abs(prob.residual(chord.x, p).full())))
        assert chord.residual_norm == independent
        if chord.success:
            assert independent <= tolerance
        else:
            assert chord.iterations >= 1 or stale.inverse is None


def test_chord_reports_failure_for_a_singular_jacobian():
    prob, x, p = _bent_locked_state()
    ev = evaluator(prob)
    lin = ev.linearize(x, p)
    singular = type(lin)(x=lin.x, p=lin.p, residual=lin.residual, jacobian=lin.jacobian, inverse=None)
    assert not chord_correct(ev, singular, x, p, 1e-10).success


@pytest.mark.parametrize("locking", ["internal_moment", "rod_axial"])
def test_every_reported_residual_is_the_residual_at_the_returned_point(locking):
    for result in (case1(locking), case3(locking)):
        for step in (result.rest,) + result.steps:
            step_prob = step_problem(step)
            independent = float(np.max(np.abs(step_prob.residual(step.x, step_parameters(step_prob, step)).full())))
            assert step.residual_norm == independent
            assert step.success and independent <= 1e-10


def _counting_jacobians(monkeypatch) -> list:
    """From now on (until ``monkeypatch.undo()``), one entry per Jacobian the runner evaluates
    (``ProblemEvaluator.linearize``)."""
    counted: list = []
    original = ProblemEvaluator.linearize

    def counting(self, x, p):
        counted.append(1)
        return original(self, x, p)

    monkeypatch.setattr(ProblemEvaluator, "linearize", counting)
    return counted


def test_a_warm_small_change_step_evaluates_one_jacobian(monkeypatch):
    environment = Environment(GRAVITY)
    runner = SequenceRunner(robot(), ModelOptions(locking="rod_axial"))
    previous = runner.run([Step((0,), TAU1), Step((0, 8), TAU2)], environment).final
    counted = _counting_jacobians(monkeypatch)
    nudged = Step((0, 8), tuple(np.array(TAU2) * 1.002))
    step = runner.step(previous, nudged, 3, environment, first=False)
    assert step.success and step.substeps == 1
    assert len(counted) == 1  # the new point's; the previous step's Jacobian gave the tangent and the corrector
    # and the result equals a full Newton corrector's (the chord is only a faster way to the same root)
    monkeypatch.undo()
    monkeypatch.setattr(continuation_module, "CHORD_PRIMARIES", ())
    newton = runner.step(previous, nudged, 3, environment, first=False)
    np.testing.assert_allclose(step.disk_frames, newton.disk_frames, atol=1e-11)


def test_a_path_of_one_load_evaluates_no_jacobian_beyond_its_first(monkeypatch):
    """A rest state without gravity, and a step that loads nothing after it: each path starts at an exact
    equilibrium of its one load, which its corrector accepts unmoved, so the point keeps its linearisation (the
    Jacobian there, bit for bit) instead of evaluating it again."""
    runner = SequenceRunner(robot(), ModelOptions(locking="rod_axial"))
    counted = _counting_jacobians(monkeypatch)
    weightless = Environment((0.0, 0.0, 0.0))
    rest = runner.rest_state(weightless)
    assert rest.success and len(counted) == 1  # the straight state's (it was two, both at that point)
    counted.clear()
    unloaded = runner.step(rest, Step((), (0.0, 0.0, 0.0)), 1, weightless, first=True)
    assert unloaded.success and len(counted) == 0  # the rest state's is at this point and load
    assert np.array_equal(unloaded.x, rest.x)
    monkeypatch.undo()
    for state in (rest, unloaded):
        prob = step_problem(state)
        fresh = evaluator(prob, False).linearize(state.x, step_parameters(prob, state))
        assert state.linearization is not None and state.linearization.at(fresh.x, fresh.p)
        assert np.array_equal(state.linearization.jacobian, fresh.jacobian)


@pytest.mark.slow  # 12 random scenes; the default run keeps the engine's unit checks of the stability test
def test_the_symmetric_part_test_never_contradicts_the_eigenvalues():
    """Over seeded random scenes of the robustness sweep (locks, friction, point loads, gravity) and the
    paper's cases: wherever the cheap test decides, the full eigenvalue test agrees; both are also checked on
    an unstable rest state."""
    rng = np.random.default_rng(20261215)
    decided = 0
    checked = 0
    for index in range(12):
        scene = random_scene(rng, index)
        result = run_sequence(scene.robot, scene.steps, scene.environment)
        for step in (result.rest,) + result.steps:
            if not step.success:
                continue
            checked += 1
            assert step.stability.stable == step.stability.eigenvalue_test()
            decided += step.stability.decided_by != "eigenvalues"
    assert checked >= 20 and decided >= checked // 2
    heavy = run_sequence(robot(disk_mass=8e-3), [], Environment(GRAVITY)).rest
    assert not heavy.stability.stable and heavy.stability.decided_by == "eigenvalues"
    assert not heavy.stability.eigenvalue_test()


def test_stability_falls_back_to_the_eigenvalues_for_a_non_normal_stable_stiffness():
    stiffness = np.array([[1.0, 10.0], [0.1, 1.0]])  # eigenvalues 0, 2; symmetric part indefinite
    stiffness[0, 0] = 1.5  # eigenvalues 1.25 +- 1.03: stable, symmetric part still indefinite
    stability = Stability.of(stiffness)
    assert stability.stable and stability.decided_by == "eigenvalues"
    assert stability.min_real_eigenvalue == pytest.approx(np.linalg.eigvals(stiffness).real.min())
    # its Lyapunov matrix decides a nearby stiffness without eigenvalues, and is a valid one
    lyapunov = stability.lyapunov
    assert np.all(np.linalg.eigvalsh(lyapunov) > 0)
    assert np.all(np.linalg.eigvalsh(stiffness.T @ lyapunov + lyapunov @ stiffness) > 0)
    nearby = Stability.of(stiffness * 1.01 + 0.001, lyapunov)
    assert nearby.stable and nearby.decided_by == "Lyapunov matrix" and nearby.eigenvalue_test()
    # a Lyapunov matrix never makes an unstable stiffness look stable
    flipped = Stability.of(stiffness - 3.0 * np.eye(2), lyapunov)
    assert not flipped.stable and flipped.decided_by == "eigenvalues"
    unstable = Stability.of(np.array([[1.0, 0.0], [0.0, -0.5]]))
    assert not unstable.stable and unstable.min_real_eigenvalue == pytest.approx(-0.5)
    assert not Stability.of(np.full((2, 2), np.nan)).stable


def test_rod_euler_load_and_a_locked_rod_compressed_past_it():
    """The Euler load of one rod over one disk spacing, pinned at both disks, is pi^2 E I_b / l^2; pulling two
    tendons after locking compresses the rod between them past it on a robot with a long disk spacing."""
    from dataclasses import replace

    from tdcr_nlp.analysis.sequence import rod_euler_load
    from tdcr_nlp.robot import seed_robot

    coarse = seed_robot(n_disks=8, lock_disks=(0, 4, 8))
    spacing = coarse.length / 8
    second_moment = np.pi * coarse.rods.diameter**4 / 64
    euler = np.pi**2 * coarse.youngs_modulus * second_moment / spacing**2
    assert rod_euler_load(coarse, coarse.youngs_modulus) == pytest.approx(euler)
    model = ModelOptions(locking="rod_axial")
    gentle = run_sequence(coarse, [Step((0, 4), (0.0, 0.3, 0.3)), Step((0, 4), (0.0, 0.6, 0.6))], Environment(), model)
    hard = run_sequence(coarse, [Step((0, 4), (0.0, 0.3, 0.3)), Step((0, 4), (0.0, 4.0, 4.0))], Environment(), model)
    assert gentle.success and hard.success
    assert not gentle.final.rod_buckling
    step = hard.final
    assert step.rod_buckling
    # the rod at 180 degrees lies between the pulled tendons (120 and 240 degrees): it is the compressed one
    compressed = int(np.argmax(step.rod_compression_ratio[0]))
    assert np.isclose(coarse.rods.angles[compressed], np.pi)
    ratio = -step.rod_forces[0, compressed] / step.rod_euler_load
    assert step.rod_compression_ratio[0, compressed] == pytest.approx(ratio)
    # internal-moment locking has no rod forces to compare
    moment = run_sequence(coarse, [Step((0, 4), (0.0, 0.3, 0.3)), Step((0, 4), (0.0, 4.0, 4.0))], Environment())
    assert not moment.final.rod_buckling and np.all(moment.final.rod_compression_ratio == 0.0)
    rodless = replace(coarse, rods=None, lock_disks=())
    assert rodless.n_rods == 0 and rod_euler_load(rodless, 1e9) == 0.0


def test_the_cli_flags_and_warns_about_a_rod_past_its_euler_load(tmp_path):
    """A coarse robot whose locked rod is compressed past its Euler load: result.json flags the step, the CLI warns."""
    import json

    import yaml

    from tdcr_nlp.cli import main

    from pathlib import Path

    scenario = yaml.safe_load((Path(__file__).resolve().parents[1] / "configs" / "paper_case1.yaml").read_text())
    scenario["name"] = "buckle"
    scenario["robot"].update(n_disks=8, lock_disks=[0, 4, 8])
    for tendon in scenario["robot"]["tendons"]:
        tendon["end_disk"] = 8
    scenario["gravity_m_s2"] = [0.0, 0.0, 0.0]
    scenario["model"]["locking"] = "rod_axial"
    scenario["sequence"] = [{"locked": [0, 4], "tensions_N": [0.0, 0.3, 0.3]},
                            {"locked": [0, 4], "tensions_N": [0.0, 4.0, 4.0]}]
    path = tmp_path / "buckle.yaml"
    path.write_text(yaml.safe_dump(scenario))
    code = main(["solve", str(path), "--out", str(tmp_path / "out"), "--no-cache", "--no-plots", "--quiet"])
    assert code == 0
    steps = json.loads((tmp_path / "out" / "result.json").read_text())["steps"]
    assert [s["rod_buckling"] for s in steps] == [False, True]
    assert max(max(row) for row in steps[1]["rod_compression_ratio"]) > 1.0


def test_importing_the_package_limits_blas_to_one_thread_unless_set():
    """Results must not depend on where they ran: a different BLAS thread count changes the last bits."""
    import os
    import subprocess
    import sys

    env = {k: v for k, v in os.environ.items() if k != "OPENBLAS_NUM_THREADS"}
    code = "import tdcr_nlp, os; print(os.environ['OPENBLAS_NUM_THREADS'])"
    assert subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True).stdout.strip() == "1"
    env["OPENBLAS_NUM_THREADS"] = "2"
    assert subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True).stdout.strip() == "2"


def test_compiled_hot_path_equals_the_virtual_machine_and_falls_back_without_a_compiler(tmp_path, monkeypatch):
    """``solver.compiled: true`` gives the VM's results (the same Functions, generated as C); with no C compiler
    on the path it runs the VM and says so."""
    from tdcr_nlp.robot import seed_robot
    from tdcr_nlp.solve import compiled
    from tdcr_nlp.solve.backends import SolverOptions

    monkeypatch.setenv("TDCR_NLP_CACHE", str(tmp_path / "cache"))
    robot = seed_robot(n_disks=1, lock_disks=(0, 1))  # one disk: each layout's library compiles in about a second
    steps = [Step((0,), (0.3, 0.05, 0.05)), Step((0, 1), (0.05, 0.3, 0.05))]
    model = ModelOptions(rod_points=2, locking="rod_axial")
    vm = run_sequence(robot, steps, Environment(GRAVITY), model, SolverOptions(compiled=False))
    if compiled.find_compiler() is not None:
        fast = run_sequence(robot, steps, Environment(GRAVITY), model, SolverOptions(compiled=True))
        assert evaluator(step_problem(fast.final), True).compiled
        for a, b in zip(vm.steps, fast.steps, strict=True):
            np.testing.assert_allclose(a.disk_frames, b.disk_frames, atol=1e-12)
            assert a.stability.stable == b.stability.stable
        from tdcr_nlp.analysis.compliance import compliance

        np.testing.assert_array_equal(compliance(vm.final).matrix, compliance(vm.final, True).matrix)  # bit for bit
    monkeypatch.setattr(compiled, "find_compiler", lambda: None)
    compiled._LOADED.clear()
    problem = step_problem(vm.final)
    fallback = compiled.compiled_functions(problem)
    assert not fallback.compiled and "virtual machine" in fallback.note
    assert not compiled.resolve_compiled("auto")
    np.testing.assert_array_equal(fallback.functions["residual"](vm.final.x, step_parameters(problem, vm.final)).full(),
                                  problem.residual(vm.final.x, step_parameters(problem, vm.final)).full())
    compiled._LOADED.clear()
