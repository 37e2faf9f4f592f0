"""Parameter blocks: the named slices of a model's parameter vector ``p``, shared by the PCC model, the Cosserat
reference and the inverse NLPs. :class:`VectorBlocks` names the slices of any flat vector (the inverse NLPs' vectors
too), :func:`pack_parameters` fills a model's for one lock layout and :func:`model_parameters` unpacks the blocks a
model's equations use.
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca
import numpy as np
import numpy.typing as npt

from tdcr_nlp.robot import Robot


@dataclass(frozen=True)
class VectorBlocks:
    """Named slices of a flat vector (the only place that knows the offsets): a model's parameter vector ``p``
    (its ``parameter_blocks``, keyed by name) and an inverse NLP's decision variables, parameters and constraints
    (keyed by name or by a tuple such as ``("x", s, e)``)."""

    slices: dict
    size: int

    def pack(self, **blocks: npt.ArrayLike) -> np.ndarray:
        """Assemble a vector from named blocks; missing blocks are zero."""
        vector = np.zeros(self.size)
        for name, value in blocks.items():
            vector[self.slices[name]] = np.ravel(value)
        return vector

    def get(self, vector: np.ndarray, key) -> np.ndarray:
        """Block ``key`` of ``vector`` (a copy)."""
        return np.array(np.asarray(vector, dtype=float).ravel()[self.slices[key]])

    def set(self, vector: np.ndarray, key, value) -> None:
        """Write ``value`` into block ``key`` of ``vector`` (in place)."""
        vector[self.slices[key]] = np.ravel(value)

    def with_block(self, vector: np.ndarray, key, value) -> np.ndarray:
        """A copy of ``vector`` with block ``key`` replaced."""
        out = np.array(vector, dtype=float)
        out[self.slices[key]] = np.ravel(value)
        return out

    def has(self, key) -> bool:
        """Whether ``key`` is one of these blocks."""
        return key in self.slices

    def keys(self, kind: str) -> list:
        """Tuple keys whose first entry is ``kind``, in vector order."""
        return [k for k in self.slices if isinstance(k, tuple) and k[0] == kind]


def pack_parameters(
    blocks: VectorBlocks,
    robot: Robot,
    *,
    portion_masks: np.ndarray,
    clamped: np.ndarray,
    tensions: np.ndarray,
    wrenches: np.ndarray | None = None,
    gravity: np.ndarray | None = None,
    friction_direction: np.ndarray | None = None,
    friction_coefficient: float | None = None,
    disk_masses: np.ndarray | None = None,
    locked_lengths: np.ndarray | None = None,
    youngs_modulus: float | None = None,
    residual_offset: np.ndarray | None = None,
) -> np.ndarray:
    """A model's parameter vector for one lock layout (SI): every block of ``blocks``, from the argument or its
    default (no wrench, no gravity, every tendon pulled, the robot's friction coefficient, masses and Young's
    modulus, zero locked lengths and residual offset). The PCC and Cosserat problems pack through this.

    ``portion_masks`` (d, n) and ``locked_lengths`` (d, n_b) are stored row by row: portion after portion.
    """

    def zeros(name: str) -> np.ndarray:
        block = blocks.slices[name]
        return np.zeros(block.stop - block.start)

    values = {
        "tensions": np.asarray(tensions, dtype=float),
        "wrenches": np.zeros((robot.n_disks, 6)) if wrenches is None else np.asarray(wrenches, dtype=float),
        "gravity": np.zeros(3) if gravity is None else np.asarray(gravity, dtype=float),
        "friction_direction": np.ones(len(robot.tendons)) if friction_direction is None else friction_direction,
        "friction_coefficient": robot.friction_coefficient if friction_coefficient is None else friction_coefficient,
        "disk_masses": robot.disk_masses if disk_masses is None else np.asarray(disk_masses, dtype=float),
        "locked_lengths": None if locked_lengths is None else np.asarray(locked_lengths, dtype=float),
        "youngs_modulus": robot.youngs_modulus if youngs_modulus is None else youngs_modulus,
        "portion_masks": portion_masks,
        "clamped": clamped,
        "residual_offset": residual_offset,
    }
    return blocks.pack(**{name: zeros(name) if value is None else value
                          for name, value in values.items() if name in blocks.slices})


def parameter_blocks(sizes: list[tuple[str, int]]) -> VectorBlocks:
    """Consecutive named blocks of the given sizes."""
    slices, offset = {}, 0
    for name, size in sizes:
        slices[name] = slice(offset, offset + size)
        offset += size
    return VectorBlocks(slices=slices, size=offset)


@dataclass(frozen=True)
class ModelParameters:
    """The SX blocks of a parameter vector ``p`` (those its blocks name; others None)."""

    tensions: ca.SX
    gravity: ca.SX
    disk_masses: ca.SX
    wrenches: ca.SX  # (6, n), column j-1 for disk j
    locked_lengths: ca.SX | None  # (n_b, d)
    masks: ca.SX | None  # (n, d): masks[j-1, i]
    clamped: ca.SX
    friction_direction: ca.SX | None = None
    friction_coefficient: ca.SX | None = None
    youngs_modulus: ca.SX | None = None
    residual_offset: ca.SX | None = None


def model_parameters(p: ca.SX, blocks: VectorBlocks, robot: Robot, n_portions: int) -> ModelParameters:
    """Unpack the named blocks of ``p`` (reshaped: wrenches (6, n), locked lengths (n_b, d), masks (n, d))."""

    def block(name: str) -> ca.SX | None:
        return p[blocks.slices[name]] if name in blocks.slices else None

    def required(name: str) -> ca.SX:  # the blocks every model has
        return p[blocks.slices[name]]

    n = robot.n_disks
    return ModelParameters(
        tensions=required("tensions"),
        gravity=required("gravity"),
        disk_masses=required("disk_masses"),
        wrenches=ca.reshape(required("wrenches"), 6, n),
        locked_lengths=ca.reshape(required("locked_lengths"), max(robot.n_rods, 1), n_portions) if n_portions else None,
        masks=ca.reshape(required("portion_masks"), n, n_portions) if n_portions else None,
        clamped=required("clamped"),
        friction_direction=block("friction_direction"),
        friction_coefficient=block("friction_coefficient"),
        youngs_modulus=block("youngs_modulus"),
        residual_offset=block("residual_offset"),
    )
