"""Lock placement for a task of the user's (tdcr_nlp.analysis.inverse.placement.place_locks_for_task and
``tdcr-nlp place-locks`` with a ``task``): the ranking agrees with a brute-force loop over forward runs,
infeasible layouts carry their reason, bad candidate lists are input errors."""

from __future__ import annotations

import csv
from dataclasses import replace
from functools import cache
from pathlib import Path

import numpy as np
import pytest

from tdcr_nlp.analysis.compliance import compliance
from tdcr_nlp.analysis.executor import ExecutorOptions
from tdcr_nlp.analysis.inverse import PlanTarget, target_from_sequence
from tdcr_nlp.analysis.inverse.placement import place_locks_for_task, task_orders
from tdcr_nlp.analysis.sequence import SequenceRunner
from tdcr_nlp.cli import main
from tdcr_nlp.loading import Step
from tdcr_nlp.robot import seed_robot

CANDIDATES = (1, 2, 3, 4, 5)


@cache
def small_robot():
    """The seed robot with six disks, weightless (fast builds)."""
    return seed_robot(n_disks=6, lock_disks=(0, 3, 6), disk_mass=0.0)


def _c_shape(robot, d: int) -> list[Step]:
    tau = (robot.ninety_degree_tension(), 0.0, 0.0)
    return [Step((0,), tau), Step((0, d), tau)]


@cache
def brute_force_cmi() -> dict[int, float]:
    """CMI of the C-shape after locking {0, d}, from one forward run per candidate d: locking at the same
    tension does not move the robot, so every layout reproduces the same shape with the same tensions."""
    robot = small_robot()
    cmi = {}
    for d in CANDIDATES:
        result = SequenceRunner(replace(robot, lock_disks=(0, d, 6))).run(_c_shape(robot, d))
        assert result.success
        cmi[d] = compliance(result.final).cmi
    return cmi


@cache
def c_shape_target() -> np.ndarray:
    return target_from_sequence(small_robot(), _c_shape(small_robot(), 3))


def test_task_orders_put_fixed_locks_first():
    assert task_orders((2, 4, 3), 2, (0,)) == [(0, 2, 3), (0, 2, 4), (0, 3, 4)]
    assert task_orders((2, 4, 3), 2, (0,), "distal_first") == [(0, 3, 2), (0, 4, 2), (0, 4, 3)]
    assert len(task_orders(range(1, 16), 2)) == 105 and len(task_orders(range(1, 16), 3)) == 455
    assert task_orders((0, 2, 3), 1, (0,), "every") == [(0, 2), (0, 3)]


def test_least_effort_ranking_is_the_brute_force_ranking():
    target = PlanTarget(disk_positions=c_shape_target(), position_tolerance=1e-5)
    result = place_locks_for_task(small_robot(), target, CANDIDATES, n_locks=1, tensions="least_effort")
    assert result.success
    assert all(c.feasible and c.reason == "ok" for c in result.layouts)
    brute = brute_force_cmi()
    assert [c.placed[0] for c in result.layouts] == sorted(CANDIDATES, key=brute.get)
    for c in result.layouts:
        assert c.measure == pytest.approx(brute[c.placed[0]], rel=1e-2)
        assert c.shape_error_m <= 1e-5 * 1.001 + 1e-6
        np.testing.assert_allclose(c.tensions[:, 0], small_robot().ninety_degree_tension(), rtol=1e-2)


@pytest.mark.parametrize("workers", [1, pytest.param(2, marks=pytest.mark.slow)])
def test_stiffest_tensions_are_never_more_compliant_than_the_forward_recipe(workers):
    """In this process, and (slow: two worker processes that import and build everything again) on two local
    workers."""
    target = PlanTarget(disk_positions=c_shape_target(), position_tolerance=1e-4)
    result = place_locks_for_task(small_robot(), target, CANDIDATES, n_locks=1,
                                  execution=ExecutorOptions(workers=workers))
    brute = brute_force_cmi()
    assert result.success and all(c.feasible for c in result.layouts)
    for c in result.layouts:  # the recipe's tensions are feasible for the NLP, so its optimum is as stiff or stiffer
        assert c.cmi <= brute[c.placed[0]] * (1 + 1e-6)
        assert c.measure == c.cmi
    assert [c.rank for c in result.layouts] == [1, 2, 3, 4, 5]
    assert all(a.measure <= b.measure for a, b in zip(result.layouts, result.layouts[1:], strict=False))


def test_an_unreachable_target_reports_every_layout_with_its_reason():
    target = PlanTarget(tip_position=(0.0, 0.0, 0.3))
    result = place_locks_for_task(small_robot(), target, (2, 4), n_locks=1, tensions="least_effort")
    assert not result.success and result.best is None
    assert len(result.layouts) == 2
    assert all(not c.feasible and "out of reach" in c.reason for c in result.layouts)


SCENARIO = """name: small
robot:
  length_m: 0.24
  n_disks: 6
  backbone: {diameter_m: 0.7e-3, youngs_modulus_Pa: 53.0e9, poisson_ratio: 0.3}
  rods: {radius_m: 4.25e-3, angles_deg: [60, 180, 300], diameter_m: 0.5e-3}
  tendons:
    - {angle_deg: 0,   radius_m: 4.25e-3, end_disk: 6}
    - {angle_deg: 120, radius_m: 4.25e-3, end_disk: 6}
    - {angle_deg: 240, radius_m: 4.25e-3, end_disk: 6}
  lock_disks: [0, 6]
gravity_m_s2: [0.0, 0.0, 0.0]
sequence:
  - locked: [0]
    tensions_N: [1.0, 0.0, 0.0]
"""


def _task_file(folder: Path, body: str) -> Path:
    (folder / "small.yaml").write_text(SCENARIO)
    path = folder / "task.yaml"
    path.write_text("kind: place_locks\nscenario: small.yaml\n" + body)
    return path


def test_cli_task_placement_writes_the_ranked_layouts(tmp_path):
    config = _task_file(tmp_path, """n_locks: 1
task:
  target_sequence:
    - {locked: [0], tensions_tau: [1.0, 0.0, 0.0]}
    - {locked: [0, 3], tensions_tau: [1.0, 0.0, 0.0]}
  candidate_disks: [2, 3, 4]
  tensions: least_effort
  shape_tolerance_m: 1.0e-5
""")
    out = tmp_path / "out"
    assert main(["place-locks", str(config), "--out", str(out), "--workers", "1", "--quiet"]) == 0
    with (out / "layouts.csv").open() as handle:
        rows = list(csv.DictReader(handle))
    assert [r["rank"] for r in rows] == ["1", "2", "3"]
    assert [r["placed"] for r in rows] == ["4", "3", "2"]  # the further out the lock, the stiffer (brute force above)
    assert all(r["feasible"] == "True" for r in rows)
    assert (out / "landscape.png").stat().st_size > 0 and (out / "best_layouts.png").stat().st_size > 0
    assert "plotly" in (out / "result.html").read_text().lower()  # the best layout's sequence, interactive


def test_cli_impossible_candidate_lists_are_input_errors(tmp_path, capsys):
    config = _task_file(tmp_path, """n_locks: 4
task:
  target: {tip_position_m: [0.05, 0.0, 0.2]}
  target_sequence: [{locked: [0], tensions_N: [1.0, 0.0, 0.0]}]
  candidate_disks: [2, 9, 2, 0]
  measure: compliance_along
""")
    out = tmp_path / "out"
    assert main(["place-locks", str(config), "--out", str(out), "--workers", "0"]) == 2
    err = capsys.readouterr().err
    for expected in ("n_locks: expected 1, 2 or 3", "task.target: expected exactly one of",
                     "task.candidate_disks[1]: expected a disk in 0..6; found 9",
                     "task.candidate_disks[2]: expected distinct disks; found 2 again",
                     "task.candidate_disks[3]: expected a disk that is not a fixed lock; found 0",
                     "task.direction: expected a non-zero direction", "--workers: expected"):
        assert expected in err, expected
    assert not out.exists()


def test_a_layout_whose_stiffness_phase_stalls_stays_feasible_with_its_reach_tensions():
    from tdcr_nlp.analysis.inverse import InverseOptions, PlanAlternative
    from tdcr_nlp.analysis.inverse.placement import layout_feasibility
    from tdcr_nlp.analysis.inverse.planning import PlanTask

    target = PlanTarget(tip_position=(0.05, 0.0, 0.2), position_tolerance=1e-4)
    plan = PlanTask(small_robot(), (0, 3), target, "max", 0.01, None, None, None, InverseOptions(), np.zeros(3))

    def alternative(message: str, tip_error: float) -> PlanAlternative:
        return PlanAlternative(0, (0, 3), ((0,), (0, 3)), np.zeros((2, 3)), False, tip_error, 0.0, float("nan"),
                               0.05, 0.0, 0.0, message)

    stalled = "stiffness phase did not converge (Maximum_Iterations_Exceeded); reach-phase tensions kept"
    feasible, reason = layout_feasibility(alternative(stalled, 5e-5), plan)
    assert feasible and "reach phase" in reason
    assert layout_feasibility(alternative(stalled, 3e-4), plan)[0] is False  # the reach tensions miss the target
    assert layout_feasibility(alternative("reach phase did not converge (Infeasible_Problem_Detected)", 5e-5),
                              plan) == (
        False, "reach phase did not converge (Infeasible_Problem_Detected)")
    feasible, reason = layout_feasibility(alternative("ok", 3e-4), plan)
    assert not feasible and "exceeds the tolerance" in reason
