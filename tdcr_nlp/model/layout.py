"""Lock layouts, shared by the PCC model, the Cosserat reference and the inverse NLPs.

A lock layout (the sorted engaged lock disks, ``layout``) gives the locked portions (consecutive pairs
``(first, last)``), the portion masks and the clamp flags that enter every model as parameters
(:mod:`tdcr_nlp.model.parameters` packs them), and the rule that carries locked lengths from step to step.
"""

from __future__ import annotations

import operator
from functools import reduce

import numpy as np

from tdcr_nlp.errors import ModelError
from tdcr_nlp.robot import Robot


Layout = tuple[int, ...]  # a lock layout: the engaged lock disks
Portion = tuple[int, int]  # a locked portion (first, last): consecutive locks of a layout


def locked_portions(layout: Layout) -> tuple[Portion, ...]:
    """Consecutive pairs ``(first, last)`` of the sorted engaged locks (subsegments ``first+1..last`` locked)."""
    locks = sorted(set(layout))
    return tuple((locks[i], locks[i + 1]) for i in range(len(locks) - 1))


LockedLengthRule = tuple  # ("new",) | ("sum", (old indices...)) | ("split", old index)


def locked_length_rules(
    old_layout: Layout, old_portions: tuple[Portion, ...], new_portions: tuple[Portion, ...]
) -> tuple[LockedLengthRule, ...]:
    """How each portion of step e gets its locked lengths ``ell*`` from step e-1 (docs/model.md section 7).

    ``("sum", indices)``: both ends were engaged in step e-1, sum the old portions ``indices`` it spans;
    ``("split", i)``: inside old portion ``i``, split its ``ell*`` in proportion to the rod lengths;
    ``("new",)``: the rod lengths of step e-1's shape summed over the portion.
    The one statement of the rule: :func:`next_locked_lengths` (numeric, the sequence runners) and
    :func:`tdcr_nlp.model.inverse_nlp.apply_locked_length_rules` (symbolic, the inverse NLPs) apply it.
    """
    rules: list[LockedLengthRule] = []
    for first, last in new_portions:
        if first in old_layout and last in old_layout:
            rules.append(("sum", tuple(i for i, (a, b) in enumerate(old_portions) if first <= a and b <= last)))
            continue
        parent = next((i for i, (a, b) in enumerate(old_portions) if a <= first and last <= b), None)
        rules.append(("split", parent) if parent is not None else ("new",))
    return tuple(rules)


def span_lengths(rod_lengths_sub: np.ndarray, portion: Portion) -> np.ndarray:
    """Rod lengths [m] (n_b,) of ``portion``: the rows ``first..last-1`` of ``rod_lengths_sub`` (n, n_b) summed."""
    return rod_lengths_sub[portion[0] : portion[1]].sum(axis=0)


def next_locked_lengths(
    old_layout: Layout,
    old_locked_lengths: dict[Portion, np.ndarray],
    rod_lengths_sub: np.ndarray,
    new_portions: tuple[Portion, ...],
) -> dict[Portion, np.ndarray]:
    """``ell*`` of each new portion from the previous step (docs/model.md section 7), by :func:`locked_length_rules`.

    Parameters
    ----------
    old_layout : lock layout of step e-1
    old_locked_lengths : ``ell*`` [m] (n_b,) of each portion of step e-1, in portion order
    rod_lengths_sub : (n, n_b) rod lengths [m] per subsegment of step e-1's solved shape
    new_portions : portions of step e
    """
    old_portions = tuple(old_locked_lengths)
    rules = locked_length_rules(tuple(old_layout), old_portions, tuple(new_portions))
    result = {}
    for portion, rule in zip(new_portions, rules, strict=True):
        if rule[0] == "sum":
            result[portion] = reduce(operator.add, [old_locked_lengths[old_portions[k]] for k in rule[1]])
        elif rule[0] == "split":
            parent = old_portions[rule[1]]
            ratio = span_lengths(rod_lengths_sub, portion) / span_lengths(rod_lengths_sub, parent)
            result[portion] = old_locked_lengths[parent] * ratio
        else:
            result[portion] = span_lengths(rod_lengths_sub, portion)
    return result


def layout_masks(layout: Layout, n_disks: int) -> tuple[np.ndarray, np.ndarray]:
    """Portion masks ``(d, n)`` (``masks[i, j-1] = 1`` when subsegment ``j`` is in portion ``i``) and clamp flags
    ``(n+1,)`` (1 at every engaged lock disk) of a lock layout."""
    portions = locked_portions(layout)
    masks = np.zeros((len(portions), n_disks))
    for i, (a, b) in enumerate(portions):
        masks[i, a:b] = 1.0
    clamped = np.zeros(n_disks + 1)
    clamped[list(layout)] = 1.0
    return masks, clamped


def subsegment_portions(masks: np.ndarray) -> np.ndarray:
    """Each subsegment's portion index (n,) from the portion masks (d, n) of :func:`layout_masks` (-1: unlocked)."""
    index = np.full(masks.shape[1], -1, dtype=int)
    portions, subsegments = np.nonzero(masks)
    index[subsegments] = portions
    return index


def check_layout(robot: Robot, layout: Layout) -> tuple[Portion, ...]:
    """The locked portions of ``layout`` after checking every lock is one of the robot's and that a locked
    portion has rods to lock (ModelError otherwise)."""
    for lock in layout:
        if lock not in robot.lock_disks:
            raise ModelError(f"engaged lock {lock} is not one of the robot's lock disks {list(robot.lock_disks)}")
    portions = locked_portions(layout)
    if portions and robot.n_rods == 0:
        raise ModelError("a locked portion needs passive rods")
    return portions
