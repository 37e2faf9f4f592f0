"""Tests of tdcr_nlp.scenario: YAML scenario files -> SI domain objects, every problem reported at once."""

from __future__ import annotations

import math

import pytest
import yaml

from tdcr_nlp.errors import ScenarioError
from tdcr_nlp.loading import PULL, RELEASE, PointWrench
from tdcr_nlp.model.problem import ModelOptions
from tdcr_nlp.scenario import Scenario, load_scenario, parse_scenario, scenario_from_yaml_text
from tdcr_nlp.solve.backends import SolverOptions

# The example scenario of the public contract (docs/scenario.md), verbatim.
EXAMPLE = """\
name: paper_case1                  # optional, defaults to the file's stem
robot:
  length_m: 0.24
  n_disks: 16                      # disks after the base disk 0
  backbone: {diameter_m: 0.7e-3, youngs_modulus_Pa: 53.0e9, poisson_ratio: 0.3}
  rods:                            # passive backbones; omit for a plain TDCR
    radius_m: 4.25e-3
    angles_deg: [60, 180, 300]
    diameter_m: 0.5e-3             # same material as the backbone
  tendons:
    - {angle_deg: 0,   radius_m: 4.25e-3, end_disk: 16}
    - {angle_deg: 120, radius_m: 4.25e-3, end_disk: 16}
    - {angle_deg: 240, radius_m: 4.25e-3, end_disk: 16}
  disk_mass_kg: 0.2e-3             # every disk 1..n
  lock_disks: [0, 8, 16]           # where locking mechanisms sit; may be empty
  lock_mass_kg: 1.0e-3             # added to each disk in lock_disks (disk 0 is fixed, so it does not matter there)
  friction_coefficient: 0.0        # mu at every tendon hole
gravity_m_s2: [0.0, 0.0, -9.81]    # base frame; omit for none
model:
  locking: internal_moment         # internal_moment or rod_axial (docs/model.md section 6)
  rod_points: 10                   # w, points per subsegment for rod lengths
sequence:                          # solved in order, each step from the previous one
  - locked: [0]                    # engaged locks, a subset of robot.lock_disks
    tensions_N: [2.94, 0.49, 0.49] # one per tendon, >= 0
  - locked: [0, 8]
    tensions_N: [0.49, 2.45, 0.49]
    friction_direction: [pull, pull, release]   # optional, per tendon; default from the tension change
    loads:                         # optional point wrenches at disk centres, base frame
      - {disk: 16, force_N: [0.0, 0.0, -0.0294], moment_Nm: [0.0, 0.0, 0.0]}
compliance: true                   # optional: tip compliance at the last step
solver: {method: newton, tolerance: 1.0e-10, max_iterations: 100}   # optional
"""

PLAIN = """\
robot:
  length_m: 0.2
  n_disks: 4
  backbone: {diameter_m: 1.0e-3, youngs_modulus_Pa: 5.0e10, poisson_ratio: 0.3}
  tendons:
    - {angle_deg: 90, radius_m: 0.01, end_disk: 4}
sequence:
  - {locked: [], tensions_N: [1.0]}
"""


def edited(text: str, *edits: tuple[str, str]) -> str:
    """``text`` with each ``(old, new)`` applied; ``old`` must occur exactly once (no silent no-op)."""
    for old, new in edits:
        assert text.count(old) == 1, f"edit target {old!r} occurs {text.count(old)} times"
        text = text.replace(old, new)
    return text


def problems_of(text: str) -> list[str]:
    with pytest.raises(ScenarioError) as info:
        scenario_from_yaml_text(text)
    assert info.value.source == "<string>"
    return info.value.problems


# ------------------------------------------------------------------------------------ valid files
def test_example_parses_into_si_values():
    s = scenario_from_yaml_text(EXAMPLE)
    assert isinstance(s, Scenario)
    assert s.name == "paper_case1" and s.source == "<string>"
    r = s.robot
    assert r.length == 0.24 and r.n_disks == 16
    assert r.backbone_diameter == 0.7e-3 and r.youngs_modulus == 53.0e9 and r.poisson_ratio == 0.3
    assert [t.angle for t in r.tendons] == pytest.approx([0.0, 2 * math.pi / 3, 4 * math.pi / 3], abs=1e-15)
    assert [t.radius for t in r.tendons] == [4.25e-3] * 3
    assert [t.end_disk for t in r.tendons] == [16, 16, 16]
    assert r.rods.radius == 4.25e-3 and r.rods.diameter == 0.5e-3
    assert r.rods.angles == pytest.approx((math.pi / 3, math.pi, 5 * math.pi / 3), abs=1e-15)
    assert r.disk_mass == 0.2e-3 and r.lock_mass == 1.0e-3 and r.friction_coefficient == 0.0
    assert r.lock_disks == (0, 8, 16)
    assert s.environment.gravity == (0.0, 0.0, -9.81)
    assert s.model == ModelOptions(locking="internal_moment", rod_points=10)
    assert s.compliance is True
    assert (s.solver.method, s.solver.tolerance, s.solver.max_iterations) == ("newton", 1e-10, 100)
    assert s.solver.fallback == SolverOptions().fallback
    first, second = s.steps
    assert first.locked == (0,) and first.tensions == (2.94, 0.49, 0.49)
    assert first.friction_direction is None and first.loads == () and first.label == ""
    assert second.locked == (0, 8) and second.tensions == (0.49, 2.45, 0.49)
    assert second.friction_direction == (PULL, PULL, RELEASE) == (1.0, 1.0, -1.0)
    assert second.loads == (PointWrench(16, (0.0, 0.0, -0.0294), (0.0, 0.0, 0.0)),)


def test_defaults_of_optional_keys():
    s = scenario_from_yaml_text(PLAIN, default_name="fallback_name")
    assert s.name == "fallback_name"
    assert s.robot.rods is None and s.robot.lock_disks == ()
    assert s.robot.disk_mass == 0.0 and s.robot.lock_mass == 0.0 and s.robot.friction_coefficient == 0.0
    assert s.environment.gravity == (0.0, 0.0, 0.0)
    assert s.model == ModelOptions() and s.solver == SolverOptions() and s.compliance is False
    assert s.steps[0].tensions == (1.0,) and s.steps[0].locked == ()
    assert scenario_from_yaml_text(PLAIN).name == "scenario"


def test_load_scenario_reads_a_file_and_names_it_after_the_stem(tmp_path):
    path = tmp_path / "my_case.yaml"
    path.write_text(edited(EXAMPLE, ("name: paper_case1 ", "# name: paper_case1 ")))
    s = load_scenario(path)
    assert s.name == "my_case" and s.source == str(path)
    assert s.robot.n_disks == 16


def test_parse_scenario_accepts_already_parsed_data():
    data = {
        "robot": {
            "length_m": 0.2,
            "n_disks": 4,
            "backbone": {"diameter_m": 1e-3, "youngs_modulus_Pa": 5e10, "poisson_ratio": 0.3},
            "tendons": [{"angle_deg": 180, "radius_m": 0.01, "end_disk": 4}],
        },
        "sequence": [{"locked": [], "tensions_N": [1.0]}],
    }
    s = parse_scenario(data, source="dict", default_name="d")
    assert s.name == "d" and s.source == "dict"
    assert s.robot.tendons[0].angle == pytest.approx(math.pi, abs=1e-15)


def test_gram_aliases_convert_exactly():
    s = scenario_from_yaml_text(edited(
        EXAMPLE, ("disk_mass_kg: 0.2e-3", "disk_mass_g: 0.2"), ("lock_mass_kg: 1.0e-3", "lock_mass_g: 3")
    ))
    assert s.robot.disk_mass == 0.2 / 1000 and s.robot.lock_mass == 0.003


def test_loads_and_other_optional_step_keys():
    s = scenario_from_yaml_text(edited(
        PLAIN, ("{locked: [], tensions_N: [1.0]}", "{locked: [], tensions_N: [0], label: bend, loads: [{disk: 2}, "
                                                   "{disk: 4, moment_Nm: [0, 0, 1.0e-3]}]}")
    ))
    step = s.steps[0]
    assert step.label == "bend" and step.tensions == (0.0,)
    assert step.loads == (PointWrench(2, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0)), PointWrench(4, (0, 0, 0), (0, 0, 1e-3)))


def test_exponent_forms_of_yaml_1_2_are_numbers():
    # PyYAML (YAML 1.1) reads "1e-8" and "53.0e9" as strings; scenario files read them as numbers (YAML 1.2).
    assert yaml.safe_load("[1e-8, 53.0e9]") == ["1e-8", "53.0e9"]
    s = scenario_from_yaml_text(edited(EXAMPLE, ("tolerance: 1.0e-10", "tolerance: 1e-8")))
    assert s.solver.tolerance == 1e-8 and isinstance(s.solver.tolerance, float)
    assert s.robot.youngs_modulus == 53.0e9


def test_strings_are_not_coerced_to_numbers():
    data = yaml.safe_load(EXAMPLE)  # YAML 1.1: youngs_modulus_Pa is the string '53.0e9' here
    with pytest.raises(ScenarioError) as info:
        parse_scenario(data)
    assert info.value.problems == ["robot.backbone.youngs_modulus_Pa: expected a modulus in [1000, 1e+13] Pa; found "
                                   "'53.0e9'"]


def test_plain_tdcr_without_locks_is_valid():
    s = scenario_from_yaml_text(edited(PLAIN, ("  tendons:\n", "  lock_disks: []\n  tendons:\n")))
    assert s.robot.rods is None and s.steps[0].locked == ()


# ------------------------------------------------------------------------- one mistake per snippet
CASES = [
    ("end disk past the last disk",
     [("end_disk: 16}\n    - {angle_deg: 240", "end_disk: 17}\n    - {angle_deg: 240")],
     ["robot.tendons[1].end_disk: expected an integer in 1..16 (robot.n_disks); found 17"]),
    ("end disk zero",
     [("{angle_deg: 0,   radius_m: 4.25e-3, end_disk: 16}", "{angle_deg: 0,   radius_m: 4.25e-3, end_disk: 0}")],
     ["robot.tendons[0].end_disk: expected an integer in 1..16 (robot.n_disks); found 0"]),
    ("negative tension",
     [("[2.94, 0.49, 0.49]", "[2.94, 0.49, -0.5]")],
     ["sequence[0].tensions_N[2]: expected a tension in [0, 1e+06] N; found -0.5"]),
    ("tension count",
     [("[2.94, 0.49, 0.49]", "[2.94, 0.49]")],
     ["sequence[0].tensions_N: expected 3 values (one per tendon); found 2"]),
    ("lock not among the lock disks",
     [("locked: [0, 8]", "locked: [0, 5]")],
     ["sequence[1].locked[1]: expected one of robot.lock_disks [0, 8, 16]; found 5"]),
    ("unknown key with a close match (and so a missing one)",
     [("n_disks: 16", "n_disk: 16")],
     ["robot.n_disk: unknown key; did you mean 'n_disks'?",
      "robot.n_disks: expected an integer in 1..64 (the largest robot the model is built for) (required key); found "
      "nothing"]),
    ("unknown key without a close match",
     [("max_iterations: 100}", "max_iterations: 100, colour: red}")],
     ["solver.colour: unknown key; expected one of method, tolerance, max_iterations, fallback, compiled"]),
    ("negative length",
     [("length_m: 0.24", "length_m: -0.24")],
     ["robot.length_m: expected a length in [1e-06, 1000] m; found -0.24"]),
    ("text for a number",
     [("length_m: 0.24", "length_m: long")],
     ["robot.length_m: expected a length in [1e-06, 1000] m; found 'long'"]),
    ("fractional disk count",
     [("n_disks: 16", "n_disks: 16.5")],
     ["robot.n_disks: expected an integer in 1..64 (the largest robot the model is built for); found 16.5"]),
    ("zero modulus",
     [("youngs_modulus_Pa: 53.0e9", "youngs_modulus_Pa: 0")],
     ["robot.backbone.youngs_modulus_Pa: expected a modulus in [1000, 1e+13] Pa; found 0"]),
    ("poisson ratio at the bound",
     [("poisson_ratio: 0.3", "poisson_ratio: 0.5")],
     ["robot.backbone.poisson_ratio: expected a Poisson ratio in (-1, 0.5); found 0.5"]),
    ("missing backbone key",
     [(", poisson_ratio: 0.3}", "}")],
     ["robot.backbone.poisson_ratio: expected a Poisson ratio in (-1, 0.5) (required key); found nothing"]),
    ("zero rod diameter",
     [("diameter_m: 0.5e-3", "diameter_m: 0")],
     ["robot.rods.diameter_m: expected a diameter in [1e-06, 1000] m; found 0"]),
    ("negative tendon radius",
     [("{angle_deg: 0,   radius_m: 4.25e-3", "{angle_deg: 0,   radius_m: -4.25e-3")],
     ["robot.tendons[0].radius_m: expected a length in [1e-06, 1000] m; found -0.00425"]),
    ("angle not finite",
     [("angle_deg: 240,", "angle_deg: .nan,")],
     ["robot.tendons[2].angle_deg: expected a finite number; found nan"]),
    ("negative friction",
     [("friction_coefficient: 0.0", "friction_coefficient: -0.1")],
     ["robot.friction_coefficient: expected a friction coefficient in [0, 10]; found -0.1"]),
    ("negative mass",
     [("disk_mass_kg: 0.2e-3", "disk_mass_kg: -0.2e-3")],
     ["robot.disk_mass_kg: expected a mass in [0, 1000] kg; found -0.0002"]),
    ("lock disk past the last disk",
     [("lock_disks: [0, 8, 16]", "lock_disks: [0, 8, 17]")],
     ["robot.lock_disks[2]: expected an integer in 0..16 (robot.n_disks); found 17"]),
    ("repeated lock disk",
     [("lock_disks: [0, 8, 16]", "lock_disks: [0, 8, 8, 16]")],
     ["robot.lock_disks: expected distinct disk indices; found [8] repeated"]),
    ("both spellings of the disk mass",
     [("disk_mass_kg: 0.2e-3", "disk_mass_kg: 0.2e-3\n  disk_mass_g: 0.2")],
     ["robot.disk_mass_g: expected only one of disk_mass_kg and disk_mass_g; found both"]),
    ("gravity not a 3-vector",
     [("[0.0, 0.0, -9.81]", "[0.0, -9.81]")],
     ["gravity_m_s2: expected 3 values (x, y, z), each within +-1000 m/s^2; found 2"]),
    ("unknown locking formulation",
     [("locking: internal_moment ", "locking: internal_momentum ")],
     ["model.locking: expected one of 'internal_moment', 'rod_axial', 'internal_moment_paper'; "
      "found 'internal_momentum'"]),
    ("zero rod points",
     [("rod_points: 10", "rod_points: 0")],
     ["model.rod_points: expected an integer in 1..100; found 0"]),
    ("unknown rod length rule",
     [("rod_points: 10", "rod_points: 10\n  rod_length: exakt")],
     ["model.rod_length: expected one of 'chords', 'exact'; found 'exakt'"]),
    ("paper formulation with two rods",
     [("locking: internal_moment ", "locking: internal_moment_paper "), ("[60, 180, 300]", "[60, 300]")],
     ["model.locking: expected a formulation for 2 rods ('internal_moment_paper' needs exactly 3); "
      "found 'internal_moment_paper'"]),
    ("internal moment with rods on one line",
     [("[60, 180, 300]", "[0, 180]")],
     ["model.locking: expected 'rod_axial' (the rods lie on one line through the backbone, which "
      "'internal_moment' cannot lock); found 'internal_moment'"]),
    ("unknown solver method",
     [("method: newton", "method: gauss")],
     ["solver.method: expected one of 'newton', 'chord', 'ipopt', 'least_squares', 'pseudo_transient'; found 'gauss'"]),
    ("unknown fallback method",
     [("method: newton,", "method: newton, fallback: [ipopt, simplex],")],
     ["solver.fallback[1]: expected one of 'newton', 'chord', 'ipopt', 'least_squares', 'pseudo_transient'; found "
      "'simplex'"]),
    ("zero tolerance",
     [("tolerance: 1.0e-10", "tolerance: 0.0")],
     ["solver.tolerance: expected a tolerance in [1e-14, 1] (a smaller residual norm is below double-precision "
      "rounding); found 0.0"]),
    ("zero iterations",
     [("max_iterations: 100", "max_iterations: 0")],
     ["solver.max_iterations: expected an integer in 1..100000; found 0"]),
    ("friction direction count",
     [("[pull, pull, release]", "[pull, release]")],
     ["sequence[1].friction_direction: expected 3 directions (one per tendon); found 2"]),
    ("friction direction word",
     [("[pull, pull, release]", "[pull, push, release]")],
     ["sequence[1].friction_direction[1]: expected 'pull' or 'release'; found 'push'"]),
    ("load past the last disk",
     [("{disk: 16,", "{disk: 17,")],
     ["sequence[1].loads[0].disk: expected an integer in 1..16 (robot.n_disks); found 17"]),
    ("force not a 3-vector",
     [("force_N: [0.0, 0.0, -0.0294]", "force_N: [0.0, -0.0294]")],
     ["sequence[1].loads[0].force_N: expected 3 values (x, y, z), each within +-1e+06; found 2"]),
    ("compliance not a boolean",
     [("compliance: true ", "compliance: maybe ")],
     ["compliance: expected true or false; found 'maybe'"]),
    ("step not a mapping",
     [("  - locked: [0]                    # engaged locks, a subset of robot.lock_disks\n"
       "    tensions_N: [2.94, 0.49, 0.49] # one per tendon, >= 0\n", "  - null\n")],
     ["sequence[0]: expected a mapping; found null"]),
    ("missing tensions",
     [("    tensions_N: [2.94, 0.49, 0.49] # one per tendon, >= 0\n", "")],
     ["sequence[0].tensions_N: expected a list (required key); found nothing"]),
    ("empty sequence",
     [("sequence:                          # solved in order, each step from the previous one",
       "sequence: []\nnot_sequence:")],
     ["sequence: expected at least one step; found []",
      "not_sequence: unknown key; did you mean 'sequence'?"]),
    ("duplicate key",
     [("  length_m: 0.24\n", "  length_m: 0.24\n  length_m: 0.25\n")],
     ["line 4, column 3: expected each key once per mapping; found 'length_m' again"]),
]


@pytest.mark.parametrize("edits, expected", [c[1:] for c in CASES], ids=[c[0] for c in CASES])
def test_one_mistake_gives_exactly_its_problem_lines(edits, expected):
    assert sorted(problems_of(edited(EXAMPLE, *edits))) == sorted(expected)


def test_locks_on_a_robot_without_rods():
    text = edited(EXAMPLE, ("  rods:                            # passive backbones; omit for a plain TDCR\n"
                            "    radius_m: 4.25e-3\n    angles_deg: [60, 180, 300]\n"
                            "    diameter_m: 0.5e-3             # same material as the backbone\n", ""))
    assert problems_of(text) == [
        "robot.lock_disks: expected [] (robot.rods is omitted: nothing to lock); found [0, 8, 16]",
        "sequence[0].locked: expected [] (robot.rods is omitted: nothing to lock); found [0]",
        "sequence[1].locked: expected [] (robot.rods is omitted: nothing to lock); found [0, 8]",
    ]


def test_cross_field_rules_skip_fields_that_are_themselves_invalid():
    # n_disks is invalid, so end_disk 17 cannot be judged against it; the tendon list is still countable.
    text = edited(EXAMPLE, ("n_disks: 16", "n_disks: sixteen"),
                  ("end_disk: 16}\n    - {angle_deg: 240", "end_disk: 17}\n    - {angle_deg: 240"),
                  ("{angle_deg: 0,", "{angle_deg: zero,"), ("[2.94, 0.49, 0.49]", "[2.94, 0.49]"))
    assert sorted(problems_of(text)) == sorted([
        "robot.n_disks: expected an integer in 1..64 (the largest robot the model is built for); found 'sixteen'",
        "robot.tendons[0].angle_deg: expected an angle in [-3600, 3600] degrees; found 'zero'",
        "sequence[0].tensions_N: expected 3 values (one per tendon); found 2",
    ])


def test_many_mistakes_are_all_reported_at_once():
    text = edited(
        EXAMPLE,
        ("n_disks: 16", "n_disks: 16\n  n_disk: 4"),                                          # unknown key
        ("end_disk: 16}\n    - {angle_deg: 240", "end_disk: 17}\n    - {angle_deg: 240"),  # cross-field
        ("poisson_ratio: 0.3", "poisson_ratio: 0.7"),                                       # range
        ("[2.94, 0.49, 0.49]", "[2.94, -0.5, 0.49]"),                                        # element range
        ("locked: [0, 8]", "locked: [0, 5]"),                                                # subset
        ("[pull, pull, release]", "[pull, release]"),                                        # count
        ("method: newton", "method: gauss"),                                                 # choice
        ("rod_points: 10", "rod_points: ten"),                                               # type
    )
    with pytest.raises(ScenarioError) as info:
        scenario_from_yaml_text(text)
    problems = info.value.problems
    paths = sorted(p.split(":")[0] for p in problems)
    assert paths == sorted([
        "robot.n_disk", "robot.tendons[1].end_disk", "robot.backbone.poisson_ratio", "sequence[0].tensions_N[1]",
        "sequence[1].locked[1]", "sequence[1].friction_direction", "solver.method", "model.rod_points",
    ])
    assert len(problems) == 8
    assert str(info.value).splitlines()[0] == "<string>: 8 problems"
    assert all(line.startswith("  ") for line in str(info.value).splitlines()[1:])


# ----------------------------------------------------------------------------- unreadable input
def test_yaml_syntax_error_names_line_and_column():
    text = edited(EXAMPLE, ("  n_disks: 16 ", "   n_disks: 16 "))
    problems = problems_of(text)
    assert problems == ["line 4, column 11: expected valid YAML; found a YAML error (mapping values are not "
                        "allowed here)"]


@pytest.mark.parametrize("text, found", [("- 1\n- 2\n", "[1, 2]"), ("42\n", "42"), ("", "an empty document"),
                                         ("# only a comment\n", "an empty document")])
def test_root_must_be_a_mapping(text, found):
    assert problems_of(text) == [f"(root): expected a mapping of scenario keys; found {found}"]


def test_parse_scenario_rejects_a_non_mapping():
    with pytest.raises(ScenarioError) as info:
        parse_scenario(["robot"], source="data")
    assert info.value.source == "data"
    assert info.value.problems == ["(root): expected a mapping of scenario keys; found ['robot']"]


def test_missing_file(tmp_path):
    path = tmp_path / "absent.yaml"
    with pytest.raises(ScenarioError) as info:
        load_scenario(path)
    assert info.value.source == str(path)
    assert info.value.problems == ["(file): expected a readable file; found No such file or directory"]


def test_non_text_keys_and_unsafe_tags_are_problems_not_crashes():
    assert problems_of(edited(PLAIN, ("  n_disks: 4\n", "  n_disks: 4\n  1: 2\n"))) == [
        "robot: expected text keys; found the key 1"
    ]
    problems = problems_of("robot: !!python/object/apply:os.system [echo]\n")
    assert len(problems) == 1 and problems[0].startswith("line 1, column 8: expected valid YAML")
