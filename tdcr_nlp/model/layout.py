"""Lock layouts and parameter vectors, shared by the PCC model, the Cosserat reference and the inverse NLPs.

A lock layout (the engaged lock disks) gives the locked portions (consecutive pairs), the portion masks and
the clamp flags that enter every model as parameters; :class:`ParameterLayout` names the slices of a model's
parameter vector and :func:`model_parameters` unpacks the blocks a model's equations use.
"""

from __future__ import annotations

import operator
from dataclasses import dataclass
from functools import reduce

import casadi as ca
import numpy as np
import numpy.typing as npt

from tdcr_nlp.errors import ModelError
from tdcr_nlp.robot import Robot


def locked_portions(engaged: tuple[int, ...]) -> tuple[tuple[int, int], ...]:
    """Consecutive pairs ``(p, q)`` of the sorted engaged locks (subsegments ``p+1..q`` locked)."""
    locks = sorted(set(engaged))
    return tuple((locks[i], locks[i + 1]) for i in range(len(locks) - 1))


Portion = tuple[int, int]
LockedLengthRule = tuple  # ("new",) | ("sum", (old indices...)) | ("split", old index)


def locked_length_rules(
    old_engaged: tuple[int, ...], old_portions: tuple[Portion, ...], new_portions: tuple[Portion, ...]
) -> tuple[LockedLengthRule, ...]:
    """How each portion of step e gets its locked lengths ``ell*`` from step e-1 (docs/model.md section 7).

    ``("sum", indices)``: both ends were engaged in step e-1, sum the old portions ``indices`` it spans;
    ``("split", i)``: inside old portion ``i``, split its ``ell*`` in proportion to the rod lengths;
    ``("new",)``: the rod lengths of step e-1's shape summed over the portion.
    The one statement of the rule: :func:`next_locked_lengths` (numeric, the sequence runners) and
    :func:`tdcr_nlp.model.inverse_nlp.apply_locked_length_rules` (symbolic, the inverse NLPs) apply it.
    """
    rules: list[LockedLengthRule] = []
    for p, q in new_portions:
        if p in old_engaged and q in old_engaged:
            rules.append(("sum", tuple(i for i, (a, b) in enumerate(old_portions) if p <= a and b <= q)))
            continue
        parent = next((i for i, (a, b) in enumerate(old_portions) if a <= p and q <= b), None)
        rules.append(("split", parent) if parent is not None else ("new",))
    return tuple(rules)


def span_lengths(rod_lengths_sub: np.ndarray, portion: Portion) -> np.ndarray:
    """Rod lengths [m] (n_b,) of ``portion``: the rows ``p..q-1`` of ``rod_lengths_sub`` (n, n_b) summed."""
    return rod_lengths_sub[portion[0] : portion[1]].sum(axis=0)


def next_locked_lengths(
    old_engaged: tuple[int, ...],
    old_locked: dict[Portion, np.ndarray],
    rod_lengths_sub: np.ndarray,
    new_portions: tuple[Portion, ...],
) -> dict[Portion, np.ndarray]:
    """``ell*`` of each new portion from the previous step (docs/model.md section 7), by :func:`locked_length_rules`.

    Parameters
    ----------
    old_engaged : engaged locks of step e-1
    old_locked : ``ell*`` [m] (n_b,) of each portion of step e-1, in portion order
    rod_lengths_sub : (n, n_b) rod lengths [m] per subsegment of step e-1's solved shape
    new_portions : portions of step e
    """
    old_portions = tuple(old_locked)
    rules = locked_length_rules(tuple(old_engaged), old_portions, tuple(new_portions))
    result = {}
    for portion, rule in zip(new_portions, rules, strict=True):
        if rule[0] == "sum":
            result[portion] = reduce(operator.add, [old_locked[old_portions[k]] for k in rule[1]])
        elif rule[0] == "split":
            parent = old_portions[rule[1]]
            ratio = span_lengths(rod_lengths_sub, portion) / span_lengths(rod_lengths_sub, parent)
            result[portion] = old_locked[parent] * ratio
        else:
            result[portion] = span_lengths(rod_lengths_sub, portion)
    return result


@dataclass(frozen=True)
class ParameterLayout:
    """Named slices of the parameter vector ``p`` (the only place that knows the offsets)."""

    slices: dict[str, slice]
    size: int

    def pack(self, **blocks: npt.ArrayLike) -> np.ndarray:
        """Assemble ``p`` from named blocks; missing blocks are zero."""
        p = np.zeros(self.size)
        for name, value in blocks.items():
            p[self.slices[name]] = np.ravel(value)
        return p

    def get(self, p: np.ndarray, name: str) -> np.ndarray:
        """The block ``name`` of ``p`` (a copy)."""
        return np.array(p[self.slices[name]])

    def with_block(self, p: np.ndarray, name: str, value: np.ndarray) -> np.ndarray:
        """A copy of ``p`` with block ``name`` replaced."""
        out = np.array(p, dtype=float)
        out[self.slices[name]] = np.ravel(value)
        return out


def pack_parameters(
    layout: ParameterLayout,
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
    """A model's parameter vector for one lock layout (SI): every block ``layout`` has, from the argument or its
    default (no wrench, no gravity, every tendon pulled, the robot's friction coefficient, masses and Young's
    modulus, zero locked lengths and residual offset). The PCC and Cosserat problems pack through this.

    ``portion_masks`` (d, n) and ``locked_lengths`` (d, n_b) are stored row by row: portion after portion.
    """

    def zeros(name: str) -> np.ndarray:
        block = layout.slices[name]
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
    return layout.pack(**{name: zeros(name) if value is None else value
                          for name, value in values.items() if name in layout.slices})


def parameter_layout(sizes: list[tuple[str, int]]) -> ParameterLayout:
    """Consecutive named blocks of the given sizes."""
    slices, offset = {}, 0
    for name, size in sizes:
        slices[name] = slice(offset, offset + size)
        offset += size
    return ParameterLayout(slices=slices, size=offset)


def layout_masks(engaged: tuple[int, ...], n_disks: int) -> tuple[np.ndarray, np.ndarray]:
    """Portion masks ``(d, n)`` (``masks[i, j-1] = 1`` when subsegment ``j`` is in portion ``i``) and clamp flags
    ``(n+1,)`` (1 at every engaged lock disk) of a lock layout."""
    portions = locked_portions(engaged)
    masks = np.zeros((len(portions), n_disks))
    for i, (a, b) in enumerate(portions):
        masks[i, a:b] = 1.0
    clamped = np.zeros(n_disks + 1)
    clamped[list(engaged)] = 1.0
    return masks, clamped


def subsegment_portions(masks: np.ndarray) -> np.ndarray:
    """Each subsegment's portion index (n,) from the portion masks (d, n) of :func:`layout_masks` (-1: unlocked)."""
    index = np.full(masks.shape[1], -1, dtype=int)
    portions, subsegments = np.nonzero(masks)
    index[subsegments] = portions
    return index


def check_engaged(robot: Robot, engaged: tuple[int, ...]) -> tuple[tuple[int, int], ...]:
    """The locked portions of ``engaged`` after checking every lock is one of the robot's and that a locked
    portion has rods to lock (ModelError otherwise)."""
    for lock in engaged:
        if lock not in robot.lock_disks:
            raise ModelError(f"engaged lock {lock} is not one of the robot's lock disks {list(robot.lock_disks)}")
    portions = locked_portions(engaged)
    if portions and robot.n_rods == 0:
        raise ModelError("a locked portion needs passive rods")
    return portions


@dataclass(frozen=True)
class ModelParameters:
    """The SX blocks of a parameter vector ``p`` (those its layout has; others None)."""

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


def model_parameters(p: ca.SX, layout: ParameterLayout, robot: Robot, n_portions: int) -> ModelParameters:
    """Unpack the named blocks of ``p`` (reshaped: wrenches (6, n), locked lengths (n_b, d), masks (n, d))."""

    def block(name: str) -> ca.SX | None:
        return p[layout.slices[name]] if name in layout.slices else None

    def required(name: str) -> ca.SX:  # the blocks of every model's layout
        return p[layout.slices[name]]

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
