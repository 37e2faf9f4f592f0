"""CLI tests: exit codes 0/1/2, the result.json contract, every shipped scenario in both formulations."""

from __future__ import annotations

import json
import subprocess
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from tdcr_nlp.analysis.sequence import run_sequence
from tdcr_nlp.cli import main
from tdcr_nlp.scenario import load_scenario

ROOT = Path(__file__).resolve().parents[1]
SCENARIOS = sorted((ROOT / "configs").glob("*.yaml"))
STEP_KEYS = {"success", "locked", "disk_frames", "tip_position_m", "residual_norm", "iterations", "solve_time_s"}


def test_configs_are_shipped():
    names = {p.stem for p in SCENARIOS}
    for required in ("paper_case1", "paper_case2", "paper_case3", "paper_case1_friction", "paper_case2_friction",
                     "paper_case3_friction", "paper_case1_tip_weight", "paper_case2_tip_weight",
                     "unlocked_3d_bend", "two_segment"):
        assert required in names


@pytest.mark.slow
@pytest.mark.parametrize("path", SCENARIOS, ids=lambda p: p.stem)
@pytest.mark.parametrize("locking", ["internal_moment", "rod_axial"])
def test_every_shipped_scenario_converges_in_both_formulations(path, locking):
    """Slow (26 sequences, most of them building their own 16-disk models): the default run solves every shipped
    scenario in its own formulation through the command line (test_solve_writes_contract_result, below), and
    the paper's cases in both formulations (test_sequence.py)."""
    scenario = load_scenario(path)
    model = replace(scenario.model, locking=locking)
    result = run_sequence(scenario.robot, scenario.steps, scenario.environment, model, scenario.solver)
    assert result.success, [s.message for s in result.steps]
    assert len(result.steps) == len(scenario.steps)
    for step in result.steps:
        assert step.residual_norm < scenario.solver.tolerance
        assert step.iterations >= 1 and step.solve_time_s > 0.0
        assert np.all(np.isfinite(step.disk_frames))


@pytest.mark.parametrize("path", SCENARIOS, ids=lambda p: p.stem)
def test_solve_writes_contract_result(path, tmp_path, capsys):
    code = main(["solve", str(path), "--out", str(tmp_path), "--no-plots", "--no-cache"])
    assert code == 0
    doc = json.loads((tmp_path / "result.json").read_text())
    scenario = load_scenario(path)
    assert doc["name"] == scenario.name
    assert len(doc["steps"]) == len(scenario.steps)
    n = scenario.robot.n_disks
    for record, step in zip(doc["steps"], scenario.steps, strict=True):
        assert STEP_KEYS <= set(record)
        assert record["success"] is True
        assert record["locked"] == list(step.locked)
        frames = np.array(record["disk_frames"])
        assert frames.shape == (n + 1, 4, 4)
        np.testing.assert_allclose(frames[0], np.eye(4), atol=0)
        np.testing.assert_allclose(frames[-1][:3, 3], record["tip_position_m"], atol=0)
        for frame in frames:  # rigid transforms
            np.testing.assert_allclose(frame[:3, :3] @ frame[:3, :3].T, np.eye(3), atol=1e-12)
            np.testing.assert_allclose(frame[3], [0, 0, 0, 1], atol=0)
        assert record["residual_norm"] < 1e-10
        assert isinstance(record["iterations"], int) and record["iterations"] >= 1
        assert record["solve_time_s"] > 0
    if scenario.compliance:
        matrix = np.array(doc["compliance"]["matrix"])
        assert matrix.shape == (6, 6)
        assert doc["compliance"]["cmi"] > 0
    else:
        assert "compliance" not in doc
    out = capsys.readouterr().out
    assert out.count("step ") >= len(scenario.steps)  # one summary line per step


def test_plots_are_written(tmp_path):
    assert main(["solve", str(ROOT / "configs" / "paper_case1.yaml"), "--out", str(tmp_path), "--quiet",
                 "--no-cache"]) == 0
    for index in (1, 2):
        figure = tmp_path / f"shape_step{index}.png"
        assert figure.stat().st_size > 10_000


BAD = """
name: broken
robot:
  length_m: -0.24
  n_disks: 16
  backbone: {diameter_m: 0.7e-3, youngs_modulus_Pa: 53.0e9, poisson_ratio: 0.3}
  rods: {radius_m: 4.25e-3, angles_deg: [60, 180, 300], diameter_m: 0.5e-3}
  tendons:
    - {angle_deg: 0,   radius_m: 4.25e-3, end_disk: 16}
    - {angle_deg: 120, radius_m: 4.25e-3, end_disk: 17}
    - {angle_deg: 240, radius_m: 4.25e-3, end_disk: 16}
  disk_mas_kg: 0.2e-3
  lock_disks: [0, 8, 16]
sequence:
  - locked: [0, 5]
    tensions_N: [2.94, -0.49, 0.49]
"""


def test_invalid_scenario_exits_2_naming_every_problem(tmp_path):
    scenario = tmp_path / "broken.yaml"
    scenario.write_text(BAD)
    out = tmp_path / "out"
    proc = subprocess.run(
        [sys.executable, "-m", "tdcr_nlp.cli", "solve", str(scenario), "--out", str(out), "--no-cache"],
        capture_output=True, text=True, cwd=tmp_path,
    )
    assert proc.returncode == 2
    assert "Traceback" not in proc.stderr
    for path in ("robot.length_m", "robot.tendons[1].end_disk", "robot.disk_mas_kg", "sequence[0].locked[1]",
                 "sequence[0].tensions_N[1]"):
        assert path in proc.stderr, path
    assert "did you mean 'disk_mass_kg'" in proc.stderr
    assert not out.exists()  # nothing solved or written


NOT_CONVERGING = """
name: paper_form_3d
robot:
  length_m: 0.24
  n_disks: 8
  backbone: {diameter_m: 0.7e-3, youngs_modulus_Pa: 53.0e9, poisson_ratio: 0.3}
  rods: {radius_m: 4.25e-3, angles_deg: [60, 180, 300], diameter_m: 0.5e-3}
  tendons:
    - {angle_deg: 0,   radius_m: 4.25e-3, end_disk: 8}
    - {angle_deg: 120, radius_m: 4.25e-3, end_disk: 8}
    - {angle_deg: 240, radius_m: 4.25e-3, end_disk: 8}
  disk_mass_kg: 0.2e-3
  lock_disks: [0, 4, 8]
gravity_m_s2: [0.0, 0.0, -9.81]
model: {locking: internal_moment_paper}
solver: {method: newton, max_iterations: 15, fallback: []}
sequence:
  - locked: [0]
    tensions_N: [2.94, 0.49, 0.49]
  - locked: [0, 4]
    tensions_N: [0.49, 2.45, 0.49]
  - locked: [0, 4, 8]
    tensions_N: [0.49, 0.49, 2.45]
"""


def test_step_that_cannot_converge_exits_1_and_writes_the_file(tmp_path):
    # The paper's literal three-constraint form has no exact solution in a 3D locked step (docs/model.md section 6).
    scenario = tmp_path / "paper_form.yaml"
    scenario.write_text(NOT_CONVERGING)
    code = main(["solve", str(scenario), "--out", str(tmp_path / "out"), "--no-plots", "--quiet", "--no-cache"])
    assert code == 1
    doc = json.loads((tmp_path / "out" / "result.json").read_text())
    assert doc["success"] is False
    steps = doc["steps"]
    assert len(steps) == 3
    assert steps[0]["success"] is True
    assert steps[1]["success"] is False and steps[1]["residual_norm"] > 1e-10
    assert "not converged" in steps[1]["message"] or "continuation stopped" in steps[1]["message"]
    assert steps[2]["solved"] is False and steps[2]["disk_frames"] is None
    from helpers import page_figure

    figure = page_figure(tmp_path / "out" / "result.html")  # the page too: the failed step drawn and marked
    assert [s["args"][0][0] for s in figure["layout"]["sliders"][0]["steps"]] == ["0", "1", "2"]
    status = dict(zip(*figure["frames"][-1]["data"][-1]["cells"]["values"], strict=True))["status"]
    assert status.startswith("NOT CONVERGED: ") and steps[1]["message"] in status


def test_validate_command(tmp_path, capsys):
    assert main(["validate", *map(str, SCENARIOS)]) == 0
    bad = tmp_path / "bad.yaml"
    bad.write_text(BAD)
    assert main(["validate", str(bad)]) == 2


def test_validate_checks_every_kind_of_file_by_its_kind(tmp_path, capsys):
    """``tdcr-nlp validate`` takes study and inverse-problem files too, each checked by its own loader (a
    ``same_shape`` file as the study or the inverse problem it is), and names every problem of a bad one."""
    shipped = sorted((ROOT / "configs" / "studies").glob("*.yaml")) + INVERSE_CONFIGS
    assert main(["validate", *map(str, shipped)]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert len(lines) == len(shipped) and all(": ok (" in line for line in lines)
    assert any("a same_shape study" in line for line in lines)
    assert any("a same_shape problem on" in line for line in lines)
    study = tmp_path / "study.yaml"
    study.write_text("kind: robustness\nscenes: -3\nseeed: 1\n")
    typo = tmp_path / "same_shape.yaml"
    typo.write_text((ROOT / "configs" / "inverse" / "same_shape_vi_b.yaml").read_text()
                    .replace("shape_tolerance_m", "shape_tolerence_m").replace("../paper_case1.yaml",
                                                                           str(ROOT / "configs" / "paper_case1.yaml")))
    unknown = tmp_path / "unknown.yaml"
    unknown.write_text("kind: robustnes\n")
    assert main(["validate", str(study), str(typo), str(unknown)]) == 2
    err = capsys.readouterr().err
    assert "scenes: expected an integer >= 1; found -3" in err and "seeed: unknown key; did you mean 'seed'?" in err
    assert "1 problem\n  shape_tolerence_m: unknown key; did you mean 'shape_tolerance_m'?" in err
    assert "kind: expected a study kind (" in err and "found 'robustnes'" in err


@pytest.mark.parametrize(("command", "path", "expected", "found"), [
    ("solve", "configs/studies/robustness.yaml", "a scenario file",
     "a robustness study file, which `tdcr-nlp study FILE --out DIR` reads"),
    ("study", "configs/paper_case1.yaml", "a study file",
     "a scenario file (no kind), which `tdcr-nlp solve FILE --out DIR` reads"),
    ("study", "configs/inverse/plan_tip.yaml", "a study file",
     "a plan inverse problem file, which `tdcr-nlp plan FILE --out DIR` reads"),
    ("plan", "configs/studies/fig7_lock_position.yaml", "an inverse-problem file",
     "a lock_position_compliance study file, which `tdcr-nlp study FILE --out DIR` reads"),
    ("plan", "configs/inverse/same_shape_vi_b.yaml", "'plan' for this command",
     "'same_shape', which `tdcr-nlp same-shape FILE --out DIR` reads"),
])
def test_a_file_given_to_another_command_names_the_command_that_reads_it(tmp_path, capsys, command, path, expected,
                                                                         found):
    """One problem instead of the other schema's unknown keys: what the command expected, what the file is and
    which command reads it; exit 2 and nothing written."""
    out = tmp_path / "out"
    assert main([command, str(ROOT / path), "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert "1 problem\n" in err and f"kind: expected {expected}" in err and f"; found {found}" in err
    assert not out.exists()


def test_study_configs_validate():
    from tdcr_nlp.study_config import load_study

    for path in sorted((ROOT / "configs" / "studies").glob("*.yaml")):
        study = load_study(path)
        if study.kind == "robustness":
            assert study.config.scenes >= 1000  # the study's contract: at least 1000 random scenes
            continue
        scenarios = study.scenes if study.kind == "speed_accuracy" else (study.scenario,)
        assert scenarios and all(s.robot.n_disks == 16 for s in scenarios)


def test_console_script_help():
    proc = subprocess.run([sys.executable, "-m", "tdcr_nlp.cli", "--help"], capture_output=True, text=True)
    assert proc.returncode == 0 and "solve" in proc.stdout and "study" in proc.stdout


INVERSE_CONFIGS = sorted((ROOT / "configs" / "inverse").glob("*.yaml"))


def test_every_inverse_config_validates():
    """Each shipped inverse file loads (a problem raises ScenarioError), every kind has one, and its robot is
    the scenario's."""
    from tdcr_nlp.inverse_config import SCHEMAS, load_inverse

    loaded = [load_inverse(path) for path in INVERSE_CONFIGS]
    assert {config.kind for config in loaded} == set(SCHEMAS)
    for path, config in zip(INVERSE_CONFIGS, loaded, strict=True):
        assert isinstance(config.config, SCHEMAS[config.kind]) and config.source == str(path)
        assert config.scenario.robot.n_disks >= 1 and config.scenario.steps


@pytest.mark.slow
def test_place_locks_cli(tmp_path):
    """The shipped seed study (60 forward runs of the 16-disk robot on the available cores; slow). The command on
    a small robot, with its result.json and result.html: test_inverse_report."""
    path = ROOT / "configs" / "inverse" / "place_locks.yaml"
    assert main(["place-locks", str(path), "--out", str(tmp_path), "--quiet"]) == 0
    doc = json.loads((tmp_path / "result.json").read_text())
    assert doc["success"] is True
    assert (tmp_path / "cmi_landscape.png").stat().st_size > 10_000


def test_inverse_cli_wrong_kind_is_exit_2(tmp_path):
    path = ROOT / "configs" / "inverse" / "place_locks.yaml"
    assert main(["plan", str(path), "--out", str(tmp_path), "--quiet"]) == 2
    assert not (tmp_path / "result.json").exists()


@pytest.mark.parametrize("unbuffered", ["1", ""], ids=["written_at_once", "written_at_the_end"])
def test_a_reader_that_goes_away_ends_the_command_quietly(unbuffered):
    """``tdcr-nlp validate ... | head -1`` with the reader gone before the lines are written (at each print, or by
    the flush at the end): exit 0 and nothing on stderr, not an internal error per file."""
    import os

    env = {key: value for key, value in os.environ.items() if key != "PYTHONUNBUFFERED"}
    env.update(PYTHONPATH=str(ROOT), OPENBLAS_NUM_THREADS="1")
    if unbuffered:
        env["PYTHONUNBUFFERED"] = unbuffered
    process = subprocess.Popen([sys.executable, "-m", "tdcr_nlp", "validate", *map(str, SCENARIOS[:4])], cwd=ROOT,
                               env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    assert process.stdout is not None and process.stderr is not None
    process.stdout.close()  # the reader is gone before anything is written
    with process.stderr:
        err = process.stderr.read().decode()
    assert process.wait(timeout=120) == 0, err
    assert err == ""


def test_solve_with_its_reader_gone_still_writes_its_results(tmp_path):
    """``tdcr-nlp solve ... | head -1`` where the reader leaves before the step lines (written at each print): the
    solve goes on, writes result.json and exits 0, quietly."""
    import os

    env = dict(os.environ, PYTHONPATH=str(ROOT), OPENBLAS_NUM_THREADS="1", PYTHONUNBUFFERED="1",
               TDCR_NLP_CACHE=str(tmp_path / "cache"), TDCR_NLP_BACKGROUND_COMPILE="0")
    out = tmp_path / "out"
    process = subprocess.Popen([sys.executable, "-m", "tdcr_nlp", "solve", str(ROOT / "configs/paper_case1.yaml"),
                                "--out", str(out), "--no-plots"], cwd=ROOT, env=env, stdout=subprocess.PIPE,
                               stderr=subprocess.PIPE)
    assert process.stdout is not None and process.stderr is not None
    process.stdout.close()
    with process.stderr:
        err = process.stderr.read().decode()
    assert process.wait(timeout=300) == 0, err
    assert err == ""
    steps = json.loads((out / "result.json").read_text())["steps"]
    assert len(steps) == 2 and all(step["success"] for step in steps)
