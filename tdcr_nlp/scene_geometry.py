"""What a figure of a solved step draws, as plain arrays (layer 5): backbone, rods, disks, tendon holes, the
compliance ellipsoid, in mm in the base frame. Shared by the PNG figures (:mod:`tdcr_nlp.plotting`), the HTML
report (:mod:`tdcr_nlp.report`) and the explorer; free of any plotting package, so that writing ``result.html``
does not import matplotlib.

Backbone and rod curves come from the problem's ``backbone_curves`` CasADi Function (the model's own arc
kinematics, docs/model.md); disks and tendon holes are placed by applying the solved disk frames. Nothing is
re-solved.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:  # the figure process draws from a StepGeometry without importing the model
    from tdcr_nlp.analysis.sequence import StepResult

MM = 1e3


@dataclass(frozen=True)
class StepGeometry:
    """What a figure of one solved step draws, in mm, base frame (shared by the PNGs and the HTML report).

    Attributes
    ----------
    backbone : ndarray, shape (m, 3)
        Points along the backbone (the model's ``backbone_curves``).
    rods : ndarray, shape (n_rods, m, 3)
        Points along each passive rod.
    rod_locked : ndarray of bool, shape (m - 1,)
        Whether the curve piece from point i to i+1 lies in a locked portion (its rods are locked).
    disk_rings : ndarray, shape (n+1, k, 3)
        A circle per disk (base first), radius 1.25 times the outermost hole radius.
    locked_disks : tuple of int
        Engaged lock disks.
    lock_disks : tuple of int
        Disks carrying a lock mechanism (engaged or not).
    tendon_holes : list of ndarray, shape (end_disk + 1, 3)
        Hole positions of each tendon on the disks it passes, base first.
    tip : ndarray, shape (3,)
    """

    backbone: np.ndarray
    rods: np.ndarray
    rod_locked: np.ndarray
    disk_rings: np.ndarray
    locked_disks: tuple[int, ...]
    lock_disks: tuple[int, ...]
    tendon_holes: list
    tip: np.ndarray

    @property
    def points(self) -> np.ndarray:
        """Every point drawn, shape (p, 3) (for equal axis limits)."""
        return np.vstack([self.backbone, self.disk_rings.reshape(-1, 3)])


def step_geometry(step: StepResult, ring_points: int = 40) -> StepGeometry:
    """Backbone, rod, disk and tendon points of a solved step [mm] (nothing is re-solved; the curves are the
    step's own problem's, :func:`~tdcr_nlp.analysis.sequence.step_problem`)."""
    from tdcr_nlp.analysis.sequence import step_problem

    problem = step_problem(step)
    robot = step.robot
    backbone, rods = problem.backbone_curves(step.x[: problem.n_q])
    backbone, rods = backbone.full().T * MM, rods.full().T * MM
    rods = (np.stack([rods[:, 3 * k : 3 * k + 3] for k in range(robot.n_rods)]) if robot.n_rods
            else np.zeros((0, len(backbone), 3)))
    per_arc = (len(backbone) - 1) // robot.n_disks
    piece_subsegment = np.minimum(np.arange(len(backbone) - 1) // per_arc, robot.n_disks - 1)
    rod_locked = np.asarray(problem.locked_subsegments)[piece_subsegment] >= 0
    frames = step.disk_frames
    disk_radius = 1.25 * max([t.radius for t in robot.tendons] + ([robot.rods.radius] if robot.rods else []))
    angles = np.linspace(0, 2 * np.pi, ring_points)
    circle = np.stack([disk_radius * np.cos(angles), disk_radius * np.sin(angles), 0 * angles, 1 + 0 * angles], axis=1)
    rings = np.einsum("dij,kj->dki", frames, circle)[:, :, :3] * MM
    holes = []
    for tendon in robot.tendons:
        local = np.array([tendon.radius * np.cos(tendon.angle), tendon.radius * np.sin(tendon.angle), 0.0, 1.0])
        holes.append(np.array([(frames[j] @ local)[:3] for j in range(tendon.end_disk + 1)]) * MM)
    return StepGeometry(
        backbone=backbone, rods=rods, rod_locked=rod_locked, disk_rings=rings,
        locked_disks=tuple(int(d) for d in step.locked), lock_disks=tuple(int(d) for d in robot.lock_disks),
        tendon_holes=holes, tip=step.tip_position * MM,
    )


def ellipsoid_points(centre_mm: np.ndarray, translational: np.ndarray, force_N: float) -> np.ndarray:
    """Surface grid (12, 24, 3) [mm] of the tip displacements under a force of ``force_N`` [N] in every
    direction: the image of a sphere by the translational compliance ``translational`` (3, 3) [m/N]."""
    u, s, _ = np.linalg.svd(translational)
    a, b = np.meshgrid(np.linspace(0, 2 * np.pi, 24), np.linspace(0, np.pi, 12))
    sphere = np.stack([np.cos(a) * np.sin(b), np.sin(a) * np.sin(b), np.cos(b)], axis=-1)
    return (sphere @ (u @ np.diag(s * force_N * MM)).T) + centre_mm


def shape_heading(step: StepResult, title: str = "") -> str:
    """The title of a step's shape figure: ``title``, the step and its locks, whether it converged, the tip."""
    tip = step.tip_position * MM
    status = "converged" if step.success else "NOT CONVERGED"
    return (f"{title}\nstep {step.index}: locked {list(step.locked)}, {status}\n"
            f"tip ({tip[0]:.1f}, {tip[1]:.1f}, {tip[2]:.1f}) mm")
