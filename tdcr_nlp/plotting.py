"""Figures drawn from results (layer 5): robot shapes in 3D.

Backbone and rod curves come from the problem's ``backbone_curves`` CasADi Function (the model's own arc
kinematics); disks and tendon holes are placed by applying the solved disk frames. Nothing is re-solved.
"""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from tdcr_nlp.analysis.sequence import StepResult  # noqa: E402

MM = 1e3


def _set_equal_3d(ax, points: np.ndarray) -> None:
    centre = 0.5 * (points.max(axis=0) + points.min(axis=0))
    half = 0.5 * np.max(points.max(axis=0) - points.min(axis=0)) + 5.0
    ax.set_xlim(centre[0] - half, centre[0] + half)
    ax.set_ylim(centre[1] - half, centre[1] + half)
    ax.set_zlim(max(centre[2] - half, points[:, 2].min() - 5.0), centre[2] + half)


def draw_step(ax, step: StepResult, colour: str = "C0", label: str | None = None) -> np.ndarray:
    """Draw backbone, disks, rods and tendons of ``step`` into a 3D axis (mm); return the points drawn."""
    problem = step.problem
    robot = problem.robot
    backbone, rods = problem.backbone_curves(step.x[: problem.n_q])
    backbone, rods = backbone.full().T * MM, rods.full().T * MM
    drawn = [backbone]
    ax.plot(*backbone.T, color=colour, lw=2.0, label=label)
    frames = step.disk_frames
    disk_radius = 1.25 * max([t.radius for t in robot.tendons] + ([robot.rods.radius] if robot.rods else []))
    circle = np.array([[disk_radius * np.cos(a), disk_radius * np.sin(a), 0.0, 1.0] for a in np.linspace(0, 2 * np.pi, 40)])
    locked_disks = set(step.locked)
    for j, frame in enumerate(frames):
        ring = (frame @ circle.T).T[:, :3] * MM
        drawn.append(ring)
        ax.plot(*ring.T, color="crimson" if j in locked_disks else "0.45", lw=1.6 if j in locked_disks else 0.8)
    for k in range(robot.n_rods):
        ax.plot(*rods[:, 3 * k : 3 * k + 3].T, color="seagreen", lw=0.8)
    for tendon in robot.tendons:
        local = np.array([tendon.radius * np.cos(tendon.angle), tendon.radius * np.sin(tendon.angle), 0.0, 1.0])
        holes = np.array([(frames[j] @ local)[:3] for j in range(tendon.end_disk + 1)]) * MM
        ax.plot(*holes.T, color="0.1", lw=0.6, ls="--")
    return np.vstack(drawn)


def plot_step(step: StepResult, path: str | Path, title: str = "") -> Path:
    """Write a 3D figure (PNG) of one solved step: backbone, disks (locks in red), rods, tendons."""
    fig = plt.figure(figsize=(6.0, 6.0))
    ax = fig.add_subplot(111, projection="3d")
    points = draw_step(ax, step)
    _set_equal_3d(ax, points)
    ax.set_xlabel("x [mm]")
    ax.set_ylabel("y [mm]")
    ax.set_zlabel("z [mm]")
    tip = step.tip_position * MM
    status = "converged" if step.success else "NOT CONVERGED"
    ax.set_title(
        f"{title}\nstep {step.index}: locked {list(step.locked)}, {status}\n"
        f"tip ({tip[0]:.1f}, {tip[1]:.1f}, {tip[2]:.1f}) mm",
        fontsize=9,
    )
    fig.tight_layout()
    path = Path(path)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
