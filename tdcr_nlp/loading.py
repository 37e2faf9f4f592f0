"""Load and sequence description: what acts on the robot in each step (layer 1, SI units).

A sequence ``Z = (z_1 .. z_T)`` with ``z_e = (D_e, tau_e)`` plus optional point wrenches and friction
directions (docs/model.md section 8; seed section II). Friction directions are ``+1`` (pull) and ``-1``
(release); ``None`` means "from the tension change" (docs/model.md section 3).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from tdcr_nlp.errors import ModelError
from tdcr_nlp.robot import as_tuple, check_number, check_vector, is_integer

PULL = 1.0
RELEASE = -1.0


@dataclass(frozen=True)
class PointWrench:
    """A force [N] and moment [N m] in the base frame acting at the centre of disk ``disk`` (1..n)."""

    disk: int
    force: tuple[float, ...] = (0.0, 0.0, 0.0)  # (3,), checked
    moment: tuple[float, ...] = (0.0, 0.0, 0.0)  # (3,), checked

    def __post_init__(self) -> None:
        as_tuple(self, "force")
        as_tuple(self, "moment")
        problems: list[str] = []
        if not is_integer(self.disk) or self.disk < 1:
            problems.append(f"PointWrench.disk must be a disk index >= 1 (disk 0 is the fixed base); got {self.disk!r}")
        check_vector(problems, "PointWrench.force", self.force, 3, "N")
        check_vector(problems, "PointWrench.moment", self.moment, 3, "N m")
        if problems:
            raise ModelError("invalid point wrench: " + "; ".join(problems))


@dataclass(frozen=True)
class Step:
    """One step of a locking/tension sequence.

    Attributes
    ----------
    locked : tuple of int
        Engaged locks ``D_e`` (disk indices, a subset of the robot's lock disks).
    tensions : tuple of float
        Actuator tensions ``tau_e`` [N], one per tendon, >= 0.
    loads : tuple of PointWrench
        Point wrenches at disk centres (base frame).
    friction_direction : tuple of float or None
        Per tendon ``+1`` (pull) or ``-1`` (release); ``None`` derives it from the tension change.
    label : str
        Free text for reports.
    """

    locked: tuple[int, ...]
    tensions: tuple[float, ...]
    loads: tuple[PointWrench, ...] = ()
    friction_direction: tuple[float, ...] | None = None
    label: str = ""

    def __post_init__(self) -> None:
        for name in ("locked", "tensions", "loads", "friction_direction"):
            as_tuple(self, name)
        problems: list[str] = []
        if not isinstance(self.locked, tuple) or not all(is_integer(d) and d >= 0 for d in self.locked):
            problems.append(f"Step.locked must be a tuple of disk indices >= 0; got {self.locked!r}")
        elif len(set(self.locked)) != len(self.locked):
            problems.append(f"Step.locked must not repeat a disk; got {self.locked!r}")
        if not isinstance(self.tensions, tuple) or not self.tensions:
            problems.append(f"Step.tensions must be a non-empty tuple of tensions [N]; got {self.tensions!r}")
        else:
            for k, tension in enumerate(self.tensions):
                check_number(problems, f"Step.tensions[{k}] (a tendon pulls, it cannot push)", tension, low=0.0,
                             unit="N")
        if not isinstance(self.loads, tuple) or not all(isinstance(w, PointWrench) for w in self.loads):
            problems.append(f"Step.loads must be a tuple of PointWrench; got {self.loads!r}")
        if self.friction_direction is not None:
            count = len(self.tensions) if isinstance(self.tensions, tuple) else None
            if not isinstance(self.friction_direction, tuple) or len(self.friction_direction) != count:
                problems.append(f"Step.friction_direction must have one entry per tendon ({count}); "
                                f"got {self.friction_direction!r}")
            else:
                for k, d in enumerate(self.friction_direction):
                    check_number(problems, f"Step.friction_direction[{k}]", d, low=-1.0, high=1.0)
        if problems:
            raise ModelError("invalid step: " + "; ".join(problems))

    def check_for(self, n_disks: int, n_tendons: int) -> None:
        """Raise ModelError unless the step fits a robot with ``n_disks`` disks and ``n_tendons`` tendons."""
        problems = []
        if len(self.tensions) != n_tendons:
            problems.append(f"Step.tensions must have one tension per tendon ({n_tendons}); got {len(self.tensions)}")
        problems += [f"Step.loads: disk {w.disk} is beyond the robot's last disk {n_disks}"
                     for w in self.loads if w.disk > n_disks]
        problems += [f"Step.locked: disk {d} is beyond the robot's last disk {n_disks}" for d in self.locked
                     if d > n_disks]
        if problems:
            raise ModelError("step does not fit the robot: " + "; ".join(problems))


@dataclass(frozen=True)
class Environment:
    """What acts in every step: gravity [m/s^2] in the base frame (zeros for none)."""

    gravity: tuple[float, ...] = (0.0, 0.0, 0.0)  # (3,), checked

    def __post_init__(self) -> None:
        as_tuple(self, "gravity")
        problems: list[str] = []
        check_vector(problems, "Environment.gravity", self.gravity, 3, "m/s^2")
        if problems:
            raise ModelError("invalid environment: " + "; ".join(problems))


def wrench_array(loads: tuple[PointWrench, ...], n_disks: int) -> np.ndarray:
    """Sum point wrenches into an ``(n, 6)`` array [N, N m], row ``j-1`` for disk ``j``."""
    wrenches = np.zeros((n_disks, 6))
    for load in loads:
        if not 1 <= load.disk <= n_disks:
            raise ModelError(f"PointWrench.disk must lie in 1..{n_disks}; got {load.disk}")
        wrenches[load.disk - 1, :3] += load.force
        wrenches[load.disk - 1, 3:] += load.moment
    return wrenches


def step_friction_direction(
    step: Step, previous_tensions: np.ndarray | None, previous_direction: np.ndarray | None, first: bool
) -> np.ndarray:
    """Friction direction (n_tendons,) of ``step`` (docs/model.md section 3): the step's own when it gives one; else
    every tendon pulled in the first step; else a tendon whose tension rises is pulled (+1), one whose tension
    falls is released (-1), one whose tension is unchanged keeps the previous direction."""
    if step.friction_direction is not None:
        return np.asarray(step.friction_direction, dtype=float)
    tensions = np.asarray(step.tensions, dtype=float)
    if first:
        return np.full(len(tensions), PULL)
    direction = np.array(previous_direction, dtype=float)
    direction[tensions > previous_tensions] = PULL
    direction[tensions < previous_tensions] = RELEASE
    return direction
