"""The rod-friction hole state across the steps of a sequence (docs/model.md section 3.5).

Rod friction's entries (one per rod and subsegment, the last ``n_rod_holes`` of a problem's holes) are held
by the stick-slip active set of :mod:`tdcr_nlp.analysis.stick_slip` like the tendon holes. What is new is
that their meaning depends on the lock layout: ``sigma*`` of a rod hole is the rod material between the hole
and its portion's distal lock. So when a step changes the layout, every rod hole is re-based at the carried
state (nothing moves at the instant a lock engages or releases): it sticks, with ``sigma*`` the material
it has there under the new layout; the active set then slides the holes that must slide. Without a layout
change the rod holes keep their modes and ``sigma*`` (memory), as the tendon holes always do.

A new lock inside a locked portion (rule 2 of docs/model.md section 7) splits the rod material the portion
holds: with friction the stretch differs from piece to piece, so each new portion's ``ell*`` is the material
of its own pieces (``m_j = l_j / (1 + f_j / (E A_b))``), not the old ``ell*`` in proportion to the lengths.
"""

from __future__ import annotations

from dataclasses import replace
from typing import TYPE_CHECKING

import numpy as np

from tdcr_nlp.analysis.stick_slip import HoleState, hole_values, initial_hole_state
from tdcr_nlp.model.layout import locked_length_rules, span_lengths
from tdcr_nlp.model.loads import material_length
from tdcr_nlp.model.problem import StaticsProblem

if TYPE_CHECKING:  # the sequence runner imports this module
    from tdcr_nlp.analysis.sequence import StepResult


def carried_hole_state(problem: StaticsProblem, state: HoleState | None, x: np.ndarray, p: np.ndarray, *,
                       relayout: bool) -> HoleState | None:
    """The hole state ``problem`` starts a step with, from the previous step's ``state`` (None: none yet), at the
    carried unknowns ``x`` and the step's start parameters ``p`` (without hole blocks); ``relayout``: the step
    changes the lock layout. Without rod friction this is ``state``, or the initial state when there is none."""
    if not problem.n_holes:
        return None
    n_rod = problem.n_rod_holes
    if not n_rod:
        if state is not None and len(state.stuck) > problem.n_holes:  # a release dropped the rod entries
            keep = slice(0, problem.n_holes)
            state = HoleState(state.stuck[keep], state.direction[keep], state.material[keep])
        return state if state is not None else initial_hole_state(problem, x, p)
    n_tendon = problem.n_holes - n_rod
    if state is not None and len(state.stuck) == problem.n_holes and not relayout:
        return state
    fresh = initial_hole_state(problem, x, p)  # rod holes stuck at the material they have at x
    if state is None or n_tendon == 0:
        return fresh
    keep = slice(0, n_tendon)
    merged = HoleState(np.concatenate([state.stuck[keep], fresh.stuck[n_tendon:]]),
                       np.concatenate([state.direction[keep], fresh.direction[n_tendon:]]),
                       np.concatenate([state.material[keep], fresh.material[n_tendon:]]))
    # the rod entries' sigma with the tendon holes' own state applied (sigma of a rod hole does not depend on it)
    values = hole_values(problem, x, merged.apply(problem, p))
    return replace(merged, material=np.concatenate([state.material[keep], values.sigma[n_tendon:]]))


def carried_rod_forces(old: StaticsProblem, x_old: np.ndarray, new: StaticsProblem) -> np.ndarray:
    """The rod piece forces (``new.n_rod_holes``,) [N] a step starts from: the old ones where the old problem has
    them (same order: rod by rod, subsegment by subsegment), else zero (rods that were free carry no force)."""
    if not new.n_rod_holes:
        return np.zeros(0)
    if old.n_rod_holes:
        return np.asarray(x_old[old.n_x - old.n_rod_holes :], dtype=float)
    return np.zeros(new.n_rod_holes)


def split_by_material(previous: StepResult, locked_lengths: dict, portions) -> dict:
    """``locked_lengths`` (portion -> (n_b,) ``ell*`` [m], by section 7's rules) with every portion that splits
    an old one (rule 2) given the rod material of its pieces in ``previous``'s solved state; unchanged without
    rod friction."""
    forces = previous.rod_piece_forces
    if forces is None or not portions:
        return locked_lengths
    robot = previous.robot
    assert robot.rods is not None  # rod forces come with rods
    materials = material_length(previous.subsegment_rod_lengths, forces.T, robot.youngs_modulus * robot.rods.area)
    rules = locked_length_rules(tuple(previous.locked), tuple(previous.portions), tuple(portions))
    out = dict(locked_lengths)
    for portion, rule in zip(portions, rules, strict=True):
        if rule[0] == "split":
            out[portion] = span_lengths(materials, portion)
    return out
