"""``model: auto``: the cheapest model that meets a tip tolerance for the scene at hand (layer 4).

Rules, each exact or backed by a measurement:

* **Planar reduction** when every step is symmetric about the base x-z plane: each tensioned tendon at angle
  ``psi`` has a mirror tendon at ``-psi`` (same radius and end disk) with equal tension and friction direction
  in every step, the rods' angles are closed under ``psi -> -psi``, gravity and point forces have no ``y``
  component and point moments only a ``y`` component. Then ``ky = eps = 0`` and the out-of-plane equations
  vanish identically, so the reduced solution equals the full one (not an approximation).
* **Constant curvature** (3 unknowns) when no step locks a portion, there is no friction, gravity or point load
  and every tendon ends at the tip: every subsegment then carries the same moment, so the PCC solution is
  exactly one arc (measured: equal to 4e-15 m; tests/test_model_selection.py).
* **No gravity terms** when gravity is zero; **no point-wrench terms** when no step has a load.
* **Rod points** ``w``: the smallest value whose measured disk-position deviation from ``w = 20`` stays
  within half the tolerance (``ROD_POINTS_TIP_DEVIATION_M``, measured by ``scripts/measure_rod_points.py`` over
  every shipped locked scenario in both formulations; it falls like ``1/w^2``).
* **Balance** (``reference = "discretisation"``, the default): kept from the base options. The planar reduction,
  the dropped terms and ``w`` are exact (or measured) for ``virtual_work`` too; constant curvature is used only
  with the proximal balance.
* **Balance and arcs per spacing** (``reference = "rod"``: the tolerance is against the physical rod, the Cosserat
  reference, not against the finest PCC model): the cheapest ``(balance, arcs_per_subsegment)`` of
  ``ROD_GAP_M`` whose measured largest disk gap to the Cosserat reference, times ``SAFETY_FACTOR``, is within
  the tolerance (measured by ``scripts/balance_gaps.py --arcs 1,2,4,8`` on the speed-accuracy study's six scenes,
  16 disks; docs/benchmarks.md "Second-order PCC: the cost per step"); ``virtual_work`` then with its exact rod
  lengths. Where none meets it, the most accurate measured model, and the reason says so.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

from tdcr_nlp.errors import ModelError
from tdcr_nlp.loading import Environment, Step, wrench_array
from tdcr_nlp.model.options import TOLERANCE_REFERENCES, ModelOptions, constant_curvature_fits
from tdcr_nlp.robot import Robot

# Largest disk-position deviation [m] from rod_points = 20 over every shipped locked scenario, both
# formulations: output of scripts/measure_rod_points.py (2026-12-13), recorded in docs/benchmarks.md.
ROD_POINTS_TIP_DEVIATION_M = {1: 1.49e-4, 2: 3.70e-5, 3: 1.63e-5, 4: 8.98e-6, 6: 3.78e-6, 8: 1.96e-6, 10: 1.12e-6,
                              15: 2.91e-7, 20: 0.0}
SAFETY_FACTOR = 2.0

# Largest disk gap [m] of the final step to the Cosserat reference (collocation degree 3, 4 intervals per spacing,
# locked rods as rod_axial) per (scene kind, balance, arcs per spacing): "unlocked" over the speed-accuracy study's
# three unlocked scenes, "internal_moment" / "rod_axial" over all six with that locking (the locked ones carry the
# formulation's own difference from the rod-axial reference, docs/model.md section 6). proximal with chords
# (w = 10), virtual_work with exact rod lengths. Output of scripts/balance_gaps.py --arcs 1,2,4,8 (2026-12-18),
# recorded in docs/benchmarks.md "Second-order PCC: the cost per step". Seed robot, 16 disks.
ROD_GAP_M = {
    "unlocked": {("proximal", 1): 24.291e-3, ("proximal", 2): 26.049e-3, ("proximal", 4): 14.269e-3,
                 ("proximal", 8): 6.986e-3, ("virtual_work", 1): 2.695e-3, ("virtual_work", 2): 1.021e-3,
                 ("virtual_work", 4): 0.278e-3, ("virtual_work", 8): 0.071e-3},
    "internal_moment": {("proximal", 1): 24.291e-3, ("proximal", 2): 26.049e-3, ("proximal", 4): 14.269e-3,
                        ("proximal", 8): 7.251e-3, ("virtual_work", 1): 4.303e-3, ("virtual_work", 2): 4.110e-3,
                        ("virtual_work", 4): 3.959e-3, ("virtual_work", 8): 3.916e-3},
    "rod_axial": {("proximal", 1): 24.291e-3, ("proximal", 2): 26.049e-3, ("proximal", 4): 14.269e-3,
                  ("proximal", 8): 6.986e-3, ("virtual_work", 1): 2.695e-3, ("virtual_work", 2): 1.021e-3,
                  ("virtual_work", 4): 0.278e-3, ("virtual_work", 8): 0.071e-3},
}
# CPU time of a warm step relative to docs/model.md's PCC's (proximal, one arc, chords w = 10), unlocked seed robot
# (scripts/bench_balance.py --arcs 1,2,4,8 --repeats 20, 2026-12-18 19:15 UTC, load 3.8-4.9; docs/benchmarks.md
# "Second-order PCC: the cost per step"): the order in which the candidates are tried.
ROD_CANDIDATE_COST = {("proximal", 1): 1.0, ("virtual_work", 1): 1.09, ("proximal", 2): 1.58,
                      ("virtual_work", 2): 1.83, ("proximal", 4): 3.71, ("virtual_work", 4): 4.06,
                      ("proximal", 8): 10.5, ("virtual_work", 8): 12.4}


@dataclass(frozen=True)
class ModelChoice:
    """The chosen model options and why."""

    options: ModelOptions
    reasons: tuple[str, ...]


def _mirror(angle: float) -> float:
    return (-angle) % (2.0 * math.pi)


def _same_angle(a: float, b: float, tol: float = 1e-9) -> bool:
    d = (a - b) % (2.0 * math.pi)
    return d < tol or 2.0 * math.pi - d < tol


def tendon_mirrors(robot: Robot) -> dict[int, int]:
    """``{k: m}``: tendon ``m`` is tendon ``k``'s mirror image about the base x-z plane (angle ``-psi``, same radius
    and end disk); a tendon without a mirror is absent, one at ``psi = 0`` or ``pi`` is its own mirror."""
    mirror_of: dict[int, int] = {}
    for k, tendon in enumerate(robot.tendons):
        for m, other in enumerate(robot.tendons):
            if (_same_angle(_mirror(tendon.angle), other.angle) and other.radius == tendon.radius
                    and other.end_disk == tendon.end_disk):
                mirror_of[k] = m
    return mirror_of


def planar_symmetry_problems(robot: Robot, steps: tuple[Step, ...], environment: Environment) -> list[str]:
    """Why the scene is not symmetric about the base x-z plane (empty: it is)."""
    problems = []
    if robot.rods is not None:
        for angle in robot.rods.angles:
            if not any(_same_angle(_mirror(angle), other) for other in robot.rods.angles):
                problems.append(f"rod at {math.degrees(angle):.1f} deg has no mirror rod")
    mirror_of = tendon_mirrors(robot)
    if abs(environment.gravity[1]) > 0.0:
        problems.append("gravity has a y component")
    for index, step in enumerate(steps, start=1):
        tensions = np.asarray(step.tensions, dtype=float)
        directions = None if step.friction_direction is None else np.asarray(step.friction_direction)
        for k, tension in enumerate(tensions):
            if tension == 0.0:
                continue
            mirror = mirror_of.get(k)
            if (mirror is None or tensions[mirror] != tension
                    or (directions is not None and directions[mirror] != directions[k])):
                problems.append(f"step {index}: tendon {k} is not mirrored by an equal tension")
        wrenches = wrench_array(step.loads, robot.n_disks)
        if np.any(wrenches[:, 1] != 0.0) or np.any(wrenches[:, 3] != 0.0) or np.any(wrenches[:, 5] != 0.0):
            problems.append(f"step {index}: a load leaves the x-z plane")
    return problems


def constant_curvature_applies(robot: Robot, steps: tuple[Step, ...] | list[Step], environment: Environment) -> bool:
    """Whether the constant-curvature model is exact for the scene (the module docstring's rule): no step locks
    a portion, no friction, gravity or point load, every tendon ending at the tip."""
    locks = any(len(set(step.locked)) >= 2 for step in steps)
    return (constant_curvature_fits(robot, 1 if locks else 0) and robot.friction_coefficient == 0.0
            and not any(g != 0.0 for g in environment.gravity) and not any(step.loads for step in steps))


def choose_model(
    robot: Robot,
    steps: tuple[Step, ...],
    environment: Environment,
    base: ModelOptions = ModelOptions(),
    tolerance_m: float = 1e-6,
    *,
    reference: str = "discretisation",
) -> ModelChoice:
    """The cheapest model options (from ``base``) that meet ``tolerance_m`` at the tip for this scene.

    ``reference`` (``TOLERANCE_REFERENCES``): ``discretisation`` (default), the tolerance is against the finest
    model of the base's own discretisation (balance, arcs per spacing) and the reductions are exact or measured
    against it; ``rod``, the tolerance is against the physical rod (the Cosserat reference), and the balance
    and arcs per spacing are chosen from the measured ``ROD_GAP_M`` (module docstring)."""
    if reference not in TOLERANCE_REFERENCES:
        raise ModelError(f"reference must be one of {TOLERANCE_REFERENCES}; got {reference!r}")
    rod_reasons: list[str] = []
    if reference == "rod":
        base, rod_reasons = _rod_discretisation(robot, steps, base, tolerance_m)
    reasons = []
    asymmetry = planar_symmetry_problems(robot, steps, environment)
    planar = not asymmetry and base.locking != "internal_moment_paper"
    if planar:
        reasons.append("planar reduction: every step is symmetric about the x-z plane (exact)")
    else:
        reasons.append("full 3D model: " + (asymmetry[0] if asymmetry else "internal_moment_paper has no planar form"))
    gravity = any(g != 0.0 for g in environment.gravity)
    reasons.append("gravity terms built" if gravity else "no gravity terms: gravity is zero")
    loads = any(step.loads for step in steps)
    reasons.append("point-wrench terms built" if loads else "no point-wrench terms: no step has a load")
    locks = any(len(set(step.locked)) >= 2 for step in steps)
    rod_points = base.rod_points
    if locks:
        adequate = [w for w, dev in sorted(ROD_POINTS_TIP_DEVIATION_M.items()) if SAFETY_FACTOR * dev <= tolerance_m]
        rod_points = adequate[0] if adequate else max(ROD_POINTS_TIP_DEVIATION_M)
        reasons.append(
            f"rod_points = {rod_points}: measured tip deviation {ROD_POINTS_TIP_DEVIATION_M[rod_points]:.1e} m "
            f"(x{SAFETY_FACTOR:g}) within {tolerance_m:.1e} m"
        )
    else:
        rod_points = 1
        reasons.append("rod_points = 1: no locked portion, rod lengths only enter the bookkeeping")
    constant = constant_curvature_applies(robot, steps, environment)
    if base.balance != "proximal" or base.arcs_per_subsegment != 1:
        # the reductions above are exact for either balance; the balance itself (like arcs_per_subsegment) is a
        # discretisation whose answer differs by millimetres, so it is kept as given (or chosen against the rod,
        # below). Constant curvature is exact only for the proximal balance's rows at one arc per spacing.
        if base.balance != "proximal" and reference == "discretisation":
            reasons.append(f"balance {base.balance} kept (a discretisation choice; constant curvature not used)")
        constant = False
    if base.friction_model == "stick_slip" and (planar or constant):
        reasons[0] = "full 3D model: stick-slip friction is built for the full model"
        planar = constant = False
    if robot.rod_friction_coefficient > 0.0 and planar and any(len(set(s.locked)) >= 2 for s in steps):
        reasons[0] = "full 3D model: rod friction is built for the full model"
        planar = False
    if constant:
        planar = False
        reasons[0] = ("constant curvature: unlocked, frictionless, no gravity or loads, every tendon ending at the "
                      "tip, so every subsegment carries the same moment (exact)")
    options = replace(base, planar=planar, gravity_terms=gravity, wrench_terms=loads, rod_points=rod_points,
                      constant_curvature=constant)
    return ModelChoice(options=options, reasons=tuple(reasons + rod_reasons))


def _rod_discretisation(robot: Robot, steps: tuple[Step, ...], base: ModelOptions,
                        tolerance_m: float) -> tuple[ModelOptions, list[str]]:
    """``base`` with the cheapest measured ``(balance, arcs_per_subsegment)`` whose gap to the rod, times
    ``SAFETY_FACTOR``, is within ``tolerance_m`` (``ROD_GAP_M``; ``virtual_work`` with exact rod lengths), and the
    reason; ``base`` unchanged where nothing was measured (``internal_moment_paper``, stick-slip friction)."""
    locks = any(len(set(step.locked)) >= 2 for step in steps)
    kind = base.locking if locks else "unlocked"
    if kind not in ROD_GAP_M or not ROD_GAP_M[kind] or base.friction_model != "direction_rule":
        what = f"locking {base.locking}" if kind not in ROD_GAP_M else f"friction_model {base.friction_model}"
        return base, [f"balance {base.balance} and {base.arcs_per_subsegment} arc(s) per spacing kept: no measured gap "
                      f"to the rod for {what}"]
    gaps = ROD_GAP_M[kind]
    ordered = sorted(gaps, key=lambda candidate: ROD_CANDIDATE_COST[candidate])
    adequate = [c for c in ordered if SAFETY_FACTOR * gaps[c] <= tolerance_m]
    met = bool(adequate)
    balance, arcs = adequate[0] if met else min(ordered, key=lambda candidate: gaps[candidate])
    chosen = replace(base, balance=balance, arcs_per_subsegment=arcs,
                     rod_length="exact" if balance == "virtual_work" else base.rod_length)
    where = ("the speed-accuracy study's unlocked scenes" if kind == "unlocked"
             else f"the speed-accuracy study's scenes with {kind}")
    lengths = ", exact rod lengths" if balance == "virtual_work" else ""
    reason = (f"balance {balance}, {arcs} arc(s) per spacing{lengths}: measured largest disk gap to the rod "
              f"{gaps[balance, arcs]:.1e} m on {where} (16 disks)")
    if met:
        reason += f", x{SAFETY_FACTOR:g} within {tolerance_m:.1e} m; the cheapest that is"
    else:
        reason += (f", the smallest measured; x{SAFETY_FACTOR:g} it is NOT within {tolerance_m:.1e} m"
                   + (" (internal_moment's locked portions differ from the rod-axial reference by up to "
                      f"{min(gaps.values()):.1e} m at any discretisation; rod_axial gets closer)"
                      if kind == "internal_moment" else ""))
    if robot.n_disks != 16:
        reason += f"; this robot has {robot.n_disks} disks, the gaps were measured with 16"
    return chosen, [reason]
