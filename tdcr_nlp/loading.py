"""Load and sequence description: what acts on the robot in each step (layer 1, SI units).

A sequence ``Z = (z_1 .. z_T)`` with ``z_e = (D_e, tau_e)`` plus optional point wrenches and friction
directions (MODEL.md section 6; seed section II). Friction directions are ``+1`` (pull) and ``-1``
(release); ``None`` means "from the tension change" (MODEL.md section 3).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

PULL = 1.0
RELEASE = -1.0


@dataclass(frozen=True)
class PointWrench:
    """A force [N] and moment [N m] in the base frame acting at the centre of disk ``disk`` (1..n)."""

    disk: int
    force: tuple[float, float, float] = (0.0, 0.0, 0.0)
    moment: tuple[float, float, float] = (0.0, 0.0, 0.0)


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


@dataclass(frozen=True)
class Environment:
    """What acts in every step: gravity [m/s^2] in the base frame (zeros for none)."""

    gravity: tuple[float, float, float] = (0.0, 0.0, 0.0)


@dataclass(frozen=True)
class LoadCase:
    """Numeric loads of one equilibrium solve, all SI (built by the sequence runner).

    Attributes
    ----------
    tensions : ndarray, shape (n_tendons,)
        Actuator tensions [N].
    wrenches : ndarray, shape (n, 6)
        Force [N] and moment [N m] at disk centres 1..n, base frame.
    gravity : ndarray, shape (3,)
        Gravity [m/s^2], base frame.
    friction_direction : ndarray, shape (n_tendons,)
        +1 pull, -1 release (values in between during continuation).
    """

    tensions: np.ndarray
    wrenches: np.ndarray
    gravity: np.ndarray
    friction_direction: np.ndarray = field(default_factory=lambda: np.zeros(0))

    @staticmethod
    def zero(n_disks: int, n_tendons: int) -> "LoadCase":
        """No tension, no wrench, no gravity, every tendon pulled."""
        return LoadCase(
            tensions=np.zeros(n_tendons),
            wrenches=np.zeros((n_disks, 6)),
            gravity=np.zeros(3),
            friction_direction=np.full(n_tendons, PULL),
        )


def wrench_array(loads: tuple[PointWrench, ...], n_disks: int) -> np.ndarray:
    """Sum point wrenches into an ``(n, 6)`` array [N, N m], row ``j-1`` for disk ``j``."""
    wrenches = np.zeros((n_disks, 6))
    for load in loads:
        wrenches[load.disk - 1, :3] += load.force
        wrenches[load.disk - 1, 3:] += load.moment
    return wrenches
