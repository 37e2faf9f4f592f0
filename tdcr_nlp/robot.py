"""Robot description: plain, frozen dataclasses in SI units (layer 1 of the pipeline).

The robot is the one of docs/model.md section 1 (Rao et al., IEEE RA-L 8(6), 2023, section III):
a central backbone of length ``L`` with ``n`` equally spaced disks after the fixed base disk 0,
any number of tendons (angle, radius, terminating disk), any number of passive rods that pass through
every disk, disk and lock-mechanism masses and a tendon friction coefficient.

Section properties of a solid round rod of diameter ``d``:

    I = pi d^4 / 64,   J = 2 I,   A = pi d^2 / 4,   G = E / (2 (1 + nu)).

Nothing here knows CasADi, YAML, degrees or millimetres.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from tdcr_nlp.errors import ModelError


def is_integer(value) -> bool:
    """An int (numpy ints included), not a bool."""
    return isinstance(value, (int, np.integer)) and not isinstance(value, (bool, np.bool_))


def is_number(value) -> bool:
    """A real number (int or float, numpy included), not a bool."""
    return isinstance(value, (int, float, np.integer, np.floating)) and not isinstance(value, (bool, np.bool_))


def as_tuple(owner, name: str) -> None:
    """Store a list or array field of a frozen dataclass as a tuple (so the dataclass stays hashable)."""
    value = getattr(owner, name)
    if isinstance(value, np.ndarray):
        object.__setattr__(owner, name, tuple(value.tolist()))
    elif isinstance(value, list):
        object.__setattr__(owner, name, tuple(value))


def check_number(problems: list[str], field: str, value, *, low: float | None = None, low_open: bool = False,
                 high: float | None = None, unit: str = "") -> None:
    """Append ``field must be ...; got ...`` to ``problems`` unless ``value`` is a finite number in range."""
    unit = f" [{unit}]" if unit else ""
    if not is_number(value) or not math.isfinite(value):
        problems.append(f"{field} must be a finite number{unit}; got {value!r}")
    elif low is not None and (value <= low if low_open else value < low):
        problems.append(f"{field} must be {'>' if low_open else '>='} {low:g}{unit}; got {value!r}")
    elif high is not None and value > high:
        problems.append(f"{field} must be <= {high:g}{unit}; got {value!r}")


def check_vector(problems: list[str], field: str, value, size: int, unit: str = "") -> None:
    """Append a problem unless ``value`` is a sequence of ``size`` finite numbers."""
    if isinstance(value, (str, bytes)) or not hasattr(value, "__len__") or len(value) != size:
        problems.append(f"{field} must be {size} finite numbers{' [' + unit + ']' if unit else ''}; got {value!r}")
        return
    for i, v in enumerate(value):
        check_number(problems, f"{field}[{i}]", v, unit=unit)


DEFAULT_TENDON_DIAMETER = 0.3e-3  # m (assumed: a 0.3 mm wire)
DEFAULT_TENDON_MODULUS = 200.0e9  # Pa (assumed: stainless steel)


def second_moment_of_area(diameter: float) -> float:
    """Second moment of area ``pi d^4 / 64`` [m^4] of a solid round section of diameter [m]."""
    return math.pi * diameter**4 / 64.0


@dataclass(frozen=True)
class Tendon:
    """One tendon, routed straight between holes (partially constrained routing).

    Attributes
    ----------
    angle : float
        Angular position ``psi_k`` of the tendon's holes in every disk frame [rad].
    radius : float
        Distance of the holes from the backbone [m].
    end_disk : int
        Terminating disk ``e_k`` (1..n); a multi-segment robot has tendons ending at different disks.
    """

    angle: float
    radius: float
    end_disk: int

    def __post_init__(self) -> None:
        problems: list[str] = []
        check_number(problems, "Tendon.angle", self.angle, unit="rad")
        check_number(problems, "Tendon.radius", self.radius, low=0.0, low_open=True, unit="m")
        if not is_integer(self.end_disk) or self.end_disk < 1:
            problems.append(f"Tendon.end_disk must be an integer >= 1; got {self.end_disk!r}")
        if problems:
            raise ModelError("invalid tendon: " + "; ".join(problems))


@dataclass(frozen=True)
class RodSet:
    """Passive rods ("secondary backbones") that pass through every disk, same material as the backbone.

    Attributes
    ----------
    radius : float
        Distance ``r_b`` of the rods from the backbone [m].
    angles : tuple of float
        Angular positions ``psi_b,k`` [rad], one per rod.
    diameter : float
        Rod diameter ``d_b`` [m].
    """

    radius: float
    angles: tuple[float, ...]
    diameter: float

    def __post_init__(self) -> None:
        as_tuple(self, "angles")
        problems: list[str] = []
        check_number(problems, "RodSet.radius", self.radius, low=0.0, low_open=True, unit="m")
        check_number(problems, "RodSet.diameter", self.diameter, low=0.0, low_open=True, unit="m")
        if not isinstance(self.angles, tuple) or not self.angles:
            problems.append(f"RodSet.angles must be a non-empty tuple of angles [rad]; got {self.angles!r}")
        else:
            for i, angle in enumerate(self.angles):
                check_number(problems, f"RodSet.angles[{i}]", angle, unit="rad")
        if problems:
            raise ModelError("invalid rod set: " + "; ".join(problems))

    @property
    def count(self) -> int:
        """Number of rods ``n_b``."""
        return len(self.angles)

    @property
    def second_moment(self) -> float:
        """``I_b`` [m^4] of one rod."""
        return second_moment_of_area(self.diameter)

    @property
    def area(self) -> float:
        """Cross-section area ``A_b`` [m^2] of one rod."""
        return math.pi * self.diameter**2 / 4.0


@dataclass(frozen=True)
class Robot:
    """A tendon-driven continuum robot with lockable passive rods (docs/model.md section 1), SI units.

    Attributes
    ----------
    length : float
        Backbone length ``L`` [m].
    n_disks : int
        Disks after the base disk 0; subsegment ``j`` joins disk ``j-1`` to disk ``j``.
    backbone_diameter : float
        Central rod diameter ``d_c`` [m].
    youngs_modulus : float
        ``E`` [Pa] of the backbone and the rods.
    poisson_ratio : float
        ``nu`` [-]; ``G = E / (2 (1 + nu))``.
    tendons : tuple of Tendon
    rods : RodSet or None
        Passive rods; ``None`` for a plain TDCR (no locking possible).
    disk_mass : float
        Mass of every disk 1..n [kg].
    lock_disks : tuple of int
        Disks (0..n) that carry a locking mechanism.
    lock_mass : float
        Mass of one locking mechanism [kg], added to its disk.
    friction_coefficient : float
        Capstan friction coefficient ``mu`` at every tendon hole [-].
    tendon_diameter : float
        Diameter of every tendon [m] (default 0.3 mm); with ``tendon_modulus`` its axial stiffness ``E_t A_t``,
        used only by the stick-slip friction model (docs/model.md section 3.4).
    tendon_modulus : float
        Young's modulus ``E_t`` of the tendons [Pa] (default 200 GPa, a stainless-steel wire; assumed).
    rod_friction_coefficient : float
        Coulomb friction coefficient ``mu_rod`` of the passive rods at the disk holes they slide through [-]
        (default 0: frictionless); used only with ``rod_axial`` locking (docs/model.md section 3.5).
    """

    length: float
    n_disks: int
    backbone_diameter: float
    youngs_modulus: float
    poisson_ratio: float
    tendons: tuple[Tendon, ...]
    rods: RodSet | None = None
    disk_mass: float = 0.0
    lock_disks: tuple[int, ...] = ()
    lock_mass: float = 0.0
    friction_coefficient: float = 0.0
    disk_masses_override: tuple[float, ...] | None = field(default=None)
    tendon_diameter: float = DEFAULT_TENDON_DIAMETER
    tendon_modulus: float = DEFAULT_TENDON_MODULUS
    rod_friction_coefficient: float = 0.0

    def __post_init__(self) -> None:
        for name in ("tendons", "lock_disks", "disk_masses_override"):
            as_tuple(self, name)
        problems: list[str] = []
        check_number(problems, "length", self.length, low=0.0, low_open=True, unit="m")
        if not is_integer(self.n_disks) or self.n_disks < 1:
            problems.append(f"n_disks must be an integer >= 1; got {self.n_disks!r}")
        check_number(problems, "backbone_diameter", self.backbone_diameter, low=0.0, low_open=True, unit="m")
        check_number(problems, "youngs_modulus", self.youngs_modulus, low=0.0, low_open=True, unit="Pa")
        check_number(problems, "poisson_ratio", self.poisson_ratio)
        if is_number(self.poisson_ratio) and not -1.0 < self.poisson_ratio < 0.5:
            problems.append(f"poisson_ratio must lie in (-1, 0.5); got {self.poisson_ratio}")
        if not isinstance(self.tendons, tuple) or not all(isinstance(t, Tendon) for t in self.tendons):
            problems.append(f"tendons must be a tuple of Tendon; got {type(self.tendons).__name__}")
        if self.rods is not None and not isinstance(self.rods, RodSet):
            problems.append(f"rods must be a RodSet or None; got {type(self.rods).__name__}")
        if not isinstance(self.lock_disks, tuple) or not all(is_integer(d) for d in self.lock_disks):
            problems.append(f"lock_disks must be a tuple of disk indices; got {self.lock_disks!r}")
        check_number(problems, "disk_mass", self.disk_mass, low=0.0, unit="kg")
        check_number(problems, "lock_mass", self.lock_mass, low=0.0, unit="kg")
        check_number(problems, "friction_coefficient", self.friction_coefficient, low=0.0)
        check_number(problems, "tendon_diameter", self.tendon_diameter, low=0.0, low_open=True, unit="m")
        check_number(problems, "tendon_modulus", self.tendon_modulus, low=0.0, low_open=True, unit="Pa")
        check_number(problems, "rod_friction_coefficient", self.rod_friction_coefficient, low=0.0)
        if self.disk_masses_override is not None:
            for i, mass in enumerate(self.disk_masses_override):
                check_number(problems, f"disk_masses_override[{i}]", mass, low=0.0, unit="kg")
        if problems:  # the rules below need the types to be right
            raise ModelError("invalid robot: " + "; ".join(problems))
        if not self.tendons:
            problems.append("at least one tendon is needed")
        for k, tendon in enumerate(self.tendons):
            if not 1 <= tendon.end_disk <= self.n_disks:
                problems.append(f"tendons[{k}].end_disk must lie in 1..{self.n_disks}; got {tendon.end_disk}")
            if not tendon.radius > 0:
                problems.append(f"tendons[{k}].radius must be > 0 m; got {tendon.radius}")
        for lock in self.lock_disks:
            if not 0 <= lock <= self.n_disks:
                problems.append(f"lock disk {lock} is outside 0..{self.n_disks}")
        if len(set(self.lock_disks)) != len(self.lock_disks):
            problems.append(f"lock_disks has duplicates: {list(self.lock_disks)}")
        if self.lock_disks and self.rods is None:
            problems.append("lock_disks given but the robot has no passive rods to lock")
        if self.disk_masses_override is not None and len(self.disk_masses_override) != self.n_disks:
            problems.append("disk_masses_override needs one mass per disk 1..n")
        if problems:
            raise ModelError("invalid robot: " + "; ".join(problems))

    # ----------------------------------------------------------------- derived quantities
    @property
    def subsegment_length(self) -> float:
        """``l = L / n`` [m]."""
        return self.length / self.n_disks

    @property
    def shear_modulus(self) -> float:
        """``G = E / (2 (1 + nu))`` [Pa]."""
        return self.youngs_modulus / (2.0 * (1.0 + self.poisson_ratio))

    @property
    def backbone_second_moment(self) -> float:
        """``I_c`` [m^4]."""
        return second_moment_of_area(self.backbone_diameter)

    @property
    def n_rods(self) -> int:
        """Number of passive rods."""
        return 0 if self.rods is None else self.rods.count

    @property
    def bending_stiffness_total(self) -> float:
        """Straight-robot bending stiffness ``E (I_c + n_b I_b)`` [N m^2]."""
        rods = 0.0 if self.rods is None else self.rods.count * self.rods.second_moment
        return self.youngs_modulus * (self.backbone_second_moment + rods)

    @property
    def disk_masses(self) -> np.ndarray:
        """Masses of disks 1..n [kg], shape (n,), lock mechanisms included."""
        if self.disk_masses_override is not None:
            return np.asarray(self.disk_masses_override, dtype=float)
        masses = np.full(self.n_disks, self.disk_mass, dtype=float)
        for lock in self.lock_disks:
            if lock >= 1:
                masses[lock - 1] += self.lock_mass
        return masses

    @property
    def tendon_axial_stiffness(self) -> float:
        """``E_t A_t = E_t pi d_t^2 / 4`` [N] of one tendon."""
        return self.tendon_modulus * math.pi * self.tendon_diameter**2 / 4.0

    def ninety_degree_tension(self) -> float:
        """Tension [N] for about a 90 degree bend, ``pi E (I_c + n_b I_b) / (2 L r_d)`` (seed VI-C).

        ``r_d`` is the radius of the first tendon.
        """
        return math.pi * self.bending_stiffness_total / (2.0 * self.length * self.tendons[0].radius)


def seed_robot(
    n_disks: int = 16,
    lock_disks: tuple[int, ...] = (0, 8, 16),
    disk_mass: float = 0.2e-3,
    lock_mass: float = 1.0e-3,
    friction_coefficient: float = 0.0,
) -> Robot:
    """The seed paper's prototype with the assumed defaults of docs/model.md section 1.

    L = 0.24 m, tendons at 0/120/240 deg and rods at 60/180/300 deg, both at 4.25 mm,
    E = 53 GPa, nu = 0.3, central rod 0.7 mm, passive rods 0.5 mm.
    """
    radius = 4.25e-3
    tendons = tuple(Tendon(math.radians(a), radius, n_disks) for a in (0.0, 120.0, 240.0))
    rods = RodSet(radius, tuple(math.radians(a) for a in (60.0, 180.0, 300.0)), 0.5e-3)
    return Robot(
        length=0.24,
        n_disks=n_disks,
        backbone_diameter=0.7e-3,
        youngs_modulus=53.0e9,
        poisson_ratio=0.3,
        tendons=tendons,
        rods=rods,
        disk_mass=disk_mass,
        lock_disks=lock_disks,
        lock_mass=lock_mass,
        friction_coefficient=friction_coefficient,
    )
