"""Shared factories for the tdcr_nlp tests (no fixtures here: plain cached functions).

Symbolic builds take about a second each, so everything expensive is cached for the whole test session:
``build_statics_problem`` (and the symbolic core under it) is an ``lru_cache`` keyed on (robot, options,
layout), and the robots made here are equal frozen dataclasses, so every test module shares the same built
problems. Solver chains (whose back-ends cache their CasADi solvers per problem) and sequences are cached by
their (hashable) description.
"""

from __future__ import annotations

import math
from functools import cache
from pathlib import Path

import numpy as np

from tdcr_nlp.analysis.sequence import SequenceResult, run_sequence
from tdcr_nlp.loading import Environment, Step
from tdcr_nlp.model.problem import ModelOptions, StaticsProblem, build_statics_problem
from tdcr_nlp.robot import Robot, seed_robot
from tdcr_nlp.solve.backends import SolverChain, SolverOptions
from tdcr_nlp.solve.results import EquilibriumSolution

FORMULATIONS = ("internal_moment", "rod_axial")
GRAVITY = (0.0, 0.0, -9.81)
NO_GRAVITY = (0.0, 0.0, 0.0)

# Tensions of the seed's case 1 [N]: 300 g / 50 g / 50 g and 50 g / 250 g / 50 g hanging weights (50 g pretension).
TAU1 = (2.94, 0.49, 0.49)
TAU2 = (0.49, 2.45, 0.49)
TAU3 = (0.49, 0.49, 2.45)


@cache
def robot(
    n_disks: int = 16,
    lock_disks: tuple[int, ...] = (0, 4, 8, 12, 16),
    disk_mass: float = 0.2e-3,
    friction_coefficient: float = 0.0,
) -> Robot:
    """The seed robot (the defaults of docs/model.md section 1) with every lock disk the tests need."""
    return seed_robot(
        n_disks=n_disks, lock_disks=lock_disks, disk_mass=disk_mass, friction_coefficient=friction_coefficient
    )


def problem(
    locking: str = "internal_moment", layout: tuple[int, ...] = (), robot_: Robot | None = None
) -> StaticsProblem:
    """The (session-cached) statics problem of a robot, locking formulation and engaged-lock set."""
    return build_statics_problem(robot() if robot_ is None else robot_, ModelOptions(locking=locking), layout)


@cache
def chain(method: str = "newton", fallback: tuple[str, ...] = (), max_iterations: int = 100) -> SolverChain:
    """A shared solver chain: back-ends build their CasADi solvers once per problem (IPOPT takes ~1 s)."""
    return SolverChain(SolverOptions(method=method, fallback=fallback, max_iterations=max_iterations))


def solve(
    prob: StaticsProblem,
    p: np.ndarray,
    x0: np.ndarray | None = None,
    method: str = "newton",
    fallback: tuple[str, ...] = (),
    max_iterations: int = 100,
) -> EquilibriumSolution:
    """One direct solve (no continuation) from ``x0`` (straight by default)."""
    x0 = np.zeros(prob.n_x) if x0 is None else np.asarray(x0, float)
    return chain(method, fallback, max_iterations).solve(prob, x0, p)


def straight_portion_lengths(prob: StaticsProblem) -> np.ndarray:
    """Rod lengths [m] of each locked portion of ``prob`` at the straight state, shape (d, n_b)."""
    sub = prob.rod_lengths_per_subsegment(np.zeros(prob.n_x))
    return np.array([sub[a:b].sum(axis=0) for a, b in prob.portions]).reshape(len(prob.portions), -1)


@cache
def sequence(
    steps: tuple[Step, ...],
    locking: str = "internal_moment",
    gravity: tuple[float, float, float] = NO_GRAVITY,
    robot_: Robot | None = None,
) -> SequenceResult:
    """A solved sequence (session-cached; Step, Robot and the tuples are hashable)."""
    return run_sequence(
        robot() if robot_ is None else robot_, steps, Environment(gravity), ModelOptions(locking=locking)
    )


def case1(locking: str, gravity=GRAVITY) -> SequenceResult:
    """The seed's case 1 (configs/paper_case1.yaml): locks {0, 8}: ({0}, tau1), ({0, 8}, tau2)."""
    return sequence((Step((0,), TAU1), Step((0, 8), TAU2)), locking, gravity)


def case3(locking: str, gravity=GRAVITY) -> SequenceResult:
    """The seed's case 3 (configs/paper_case3.yaml): locks {0, 4, 12}: ({0}, tau1), ({0, 4}, tau2),
    ({0, 4, 12}, tau3)."""
    return sequence((Step((0,), TAU1), Step((0, 4), TAU2), Step((0, 4, 12), TAU3)), locking, gravity)


# ------------------------------------------------------------------------------------------ geometry
def rot_z(angle: float) -> np.ndarray:
    """3x3 rotation about z by ``angle`` [rad]."""
    c, s = math.cos(angle), math.sin(angle)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def homogeneous_rot_z(angle: float) -> np.ndarray:
    """4x4 homogeneous rotation about z by ``angle`` [rad]."""
    t = np.eye(4)
    t[:3, :3] = rot_z(angle)
    return t


def tip_bending_angle(frames: np.ndarray) -> float:
    """Angle [rad] between the tip frame's z axis and the base z axis."""
    return float(np.arccos(np.clip(frames[-1, 2, 2], -1.0, 1.0)))


def rotate_frames(frames: np.ndarray, angle: float) -> np.ndarray:
    """Every disk frame of a configuration rotated rigidly by ``angle`` about the base z axis.

    A rigid rotation ``Rz`` maps the hole at local angle ``psi`` of each disk to the hole at ``psi + angle``
    of the rotated disk, so the rotated disk frames are ``Rz T_j Rz^T`` (origin ``Rz O_j``, orientation
    ``Rz Q_j Rz^T``); the base frame stays the identity.
    """
    h = homogeneous_rot_z(angle)
    return np.einsum("ab,jbc,cd->jad", h, frames, h.T)


def page_figure(path) -> dict:
    """The plotly figure a self-contained page embeds (``write_html``): ``{"data", "layout", "frames"}``, with
    plotly's binary arrays (``{"dtype", "bdata", "shape"}``) decoded to lists."""
    import base64
    import json

    def decode(value):
        if isinstance(value, dict):
            if set(value) >= {"dtype", "bdata"}:
                array = np.frombuffer(base64.b64decode(value["bdata"]), dtype=np.dtype(value["dtype"]))
                return array.reshape([int(n) for n in str(value["shape"]).split(",")] if "shape" in value
                                     else -1).tolist()
            return {k: decode(v) for k, v in value.items()}
        return [decode(v) for v in value] if isinstance(value, list) else value

    text = Path(path).read_text()
    decoder = json.JSONDecoder()
    call = text.rindex("Plotly.newPlot(")  # the page's own call, after the embedded library
    data, end = decoder.raw_decode(text, text.index("[", call))
    layout, end = decoder.raw_decode(text, text.index("{", end))
    frames = []
    if "addFrames(" in text[end:]:
        frames, _ = decoder.raw_decode(text, text.index("[", text.index("addFrames(", end)))
    return {"data": decode(data), "layout": decode(layout), "frames": decode(frames)}


def tiny_scenario(name: str = "tiny", sequence: list[dict] | None = None) -> dict:
    """The command-line tests' cheapest scene as a scenario-file mapping (a new one each call): 0.1 m, 4 disks,
    three tendons to the tip and three rods at 4.25 mm, locks at disks 0, 2 and 4, 2 rod points; by default one
    step locking disk 0 with 0.5 N on tendon 1."""
    return {
        "name": name,
        "robot": {
            "length_m": 0.1,
            "n_disks": 4,
            "backbone": {"diameter_m": 0.7e-3, "youngs_modulus_Pa": 53.0e9, "poisson_ratio": 0.3},
            "rods": {"radius_m": 4.25e-3, "angles_deg": [60, 180, 300], "diameter_m": 0.5e-3},
            "tendons": [{"angle_deg": a, "radius_m": 4.25e-3, "end_disk": 4} for a in (0, 120, 240)],
            "lock_disks": [0, 2, 4],
        },
        "model": {"rod_points": 2},
        "sequence": sequence if sequence is not None else [{"locked": [0], "tensions_N": [0.5, 0.0, 0.0]}],
    }


def long_case1(folder: Path) -> Path:
    """Seed case 1 with three more steps (locks {0, 8, 16}, then {0, 16}): with an empty build cache the run goes
    on for seconds after its first model is built (two more cores to build), so that a signal sent when the
    first one appears lands in the middle of the run, not after it. Returns the scenario file's path."""
    import yaml

    scenario = yaml.safe_load((Path(__file__).resolve().parents[1] / "configs" / "paper_case1.yaml").read_text())
    scenario["sequence"] += [{"locked": [0, 8, 16], "tensions_N": [0.49, 0.49, 2.45]},
                             {"locked": [0, 8, 16], "tensions_N": [1.47, 0.49, 2.45]},
                             {"locked": [0, 16], "tensions_N": [1.47, 1.47, 0.49]}]
    scenario["compliance"] = False
    path = folder / "long_case1.yaml"
    path.write_text(yaml.safe_dump(scenario))
    return path


def child_pids(pid: int) -> list[int]:
    """The process ids of ``pid``'s children (Linux ``/proc``; empty where it cannot be read)."""
    try:
        return [int(c) for c in Path(f"/proc/{pid}/task/{pid}/children").read_text().split()]
    except OSError:
        return []


def default_sigint() -> None:
    """``preexec_fn`` of a child that a test sends SIGINT: the default disposition, as a terminal's foreground
    process has it. (A test run started in the background inherits SIGINT ignored, as POSIX shells set it for
    background jobs, and tdcr-nlp, like any program, keeps an ignored SIGINT ignored: the signal would never
    arrive, and the test would wait for nothing.)"""
    import signal

    signal.signal(signal.SIGINT, signal.SIG_DFL)


def scenario_problems(text: str, edit) -> str:
    """The ScenarioError message of the scenario YAML ``text`` after ``edit(data)`` changed its parsed dict."""
    import pytest
    import yaml

    from tdcr_nlp.errors import ScenarioError
    from tdcr_nlp.scenario import parse_scenario

    data = yaml.safe_load(text)
    edit(data)
    with pytest.raises(ScenarioError) as error:
        parse_scenario(data)
    return str(error.value)
