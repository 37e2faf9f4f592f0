"""Same shape, other stiffness (seed VI-B as an NLP; layer 4): :func:`find_same_shape`.

A problem symmetric about the base x-z plane (:func:`mirror_permutation`) has every answer's mirror image as an
equally good answer; where the optimum is not itself symmetric (a CMI objective can push the shape out of the
plane) IPOPT's pick between the two is decided by rounding noise. :func:`find_same_shape` returns the canonical one
of the pair (:func:`is_canonical`; docs/scenario.md, "Inverse problem ``kind: same_shape``").
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from collections.abc import Sequence

import numpy as np

from tdcr_nlp.analysis.compliance import compliance
from tdcr_nlp.analysis.model_selection import planar_symmetry_problems, tendon_mirrors
from tdcr_nlp.analysis.sequence import SequenceResult
from tdcr_nlp.errors import ModelError
from tdcr_nlp.loading import Environment, Step
from tdcr_nlp.model.inverse_nlp import nlp_spec
from tdcr_nlp.model.problem import ModelOptions
from tdcr_nlp.robot import Robot
from tdcr_nlp.solve.backends import SolverOptions
from tdcr_nlp.analysis.inverse.driver import (
    InverseOptions, as_disk_array, build_nlp, check_model_terms, cmi_phase_ipopt_settings, copy_friction_directions,
    disk_errors,
    ipopt_solver, is_complete, nlp_disk_positions, nlp_tensions, replace_tensions, run_first_phase, run_ipopt,
    shape_parameters, step_layouts, transfer_solution, verify_forward, with_lock_disks,
)

# A target is mirror symmetric when every weighted disk lies this close to the base x-z plane [m]
MIRROR_TARGET_TOLERANCE_M = 1e-12
# Tensions [N] closer than this to their mirror's count as equal in the canonical order (the NLP's answers agree to
# a few 1e-9 N across rounding; a genuinely mirror-asymmetric pair differs by far more)
MIRROR_TENSION_TOLERANCE_N = 1e-6
# A mirror-symmetric CMI-phase answer of a mirror-symmetric problem may be the saddle between a mirror pair of optima
# (IPOPT stops at any KKT point, and from a symmetric start only rounding leaves the symmetric plane): the phase is
# run again from the answer with every mirror pair's scaled tensions moved apart by this much, and the run that
# ends lower is kept (docs/scenario.md, "Inverse problem kind: same_shape")
MIRROR_ESCAPE_STEP = 1e-3


# ====================================================================================== 1. same shape
@dataclass(frozen=True)
class SameShapeResult:
    """Tensions of a lock sequence that reproduce a target shape, verified by the forward sequence.

    Attributes
    ----------
    success : bool
        Both NLP phases converged, the forward verification converged and agrees with the NLP, and (phase 2)
        the verified shape lies within ``shape_tolerance``.
    message : str
    layouts : tuple of tuple of int
        Engaged locks of each step.
    tensions : ndarray, shape (T, n_tendons)
        Found actuator tensions [N]; of a mirror-symmetric problem the canonical one of the answer and its mirror
        (:func:`is_canonical`).
    initial_max_disk_error_m : float
        Largest disk distance to the target of the warm start (the initial tensions, forward-solved).
    nlp_max_disk_error_m, nlp_rms_disk_error_m : float
        Of the NLP solution (over disks with a positive weight).
    verified_max_disk_error_m, verified_rms_disk_error_m : float
        Of the forward re-run with the found tensions.
    branch_gap_m : float
        Largest distance between NLP and forward disk positions.
    cmi : float
        Final CMI of the verified sequence (``compliance()``); nan when it did not converge.
    nlp_cmi : float
        CMI at the phase-2 optimum (nan without phase 2).
    cmi_objective : str or None
        ``min``, ``max`` or None.
    disk_positions : ndarray, shape (n+1, 3)
        Verified final disk positions [m].
    phases : tuple of NlpRun
        As solved (``w`` is the NLP's own optimum, before any mirroring).
    verification : SequenceResult
    mirrored : bool
        The NLP's optimum was not canonical: ``tensions``, the NLP disk positions (``y -> -y``) and everything
        derived from them are its mirror image, verified by the forward run like every answer.
    """

    success: bool
    message: str
    layouts: tuple
    tensions: np.ndarray
    initial_max_disk_error_m: float
    nlp_max_disk_error_m: float
    nlp_rms_disk_error_m: float
    verified_max_disk_error_m: float
    verified_rms_disk_error_m: float
    branch_gap_m: float
    cmi: float
    nlp_cmi: float
    cmi_objective: str | None
    shape_tolerance: float | None
    disk_positions: np.ndarray = field(repr=False)
    phases: tuple = field(repr=False)
    verification: SequenceResult | None = field(repr=False)
    build_time_s: float = 0.0
    solve_time_s: float = 0.0
    mirrored: bool = False


def mirror_permutation(robot: Robot, steps: Sequence[Step], environment: Environment, target: np.ndarray,
                       weights: np.ndarray) -> np.ndarray | None:
    """The tendon permutation (n_tendons,) of the mirror about the base x-z plane when the same-shape problem is
    mirror symmetric, else None.

    Symmetric: the robot, the environment and the steps' loads and given friction directions pass
    :func:`tdcr_nlp.analysis.model_selection.planar_symmetry_problems` with every tendon tensioned alike (the
    tensions are the unknowns: every tendon needs a mirror), and every disk of positive weight of ``target``
    (n+1, 3) [m] lies within ``MIRROR_TARGET_TOLERANCE_M`` of the x-z plane. Then tensions ``T`` and
    ``T[:, perm]`` reach mirror-image shapes (``y -> -y``) equally close to the target, of equal CMI.
    """
    if np.any(np.abs(target[weights > 0, 1]) > MIRROR_TARGET_TOLERANCE_M):
        return None
    alike = replace_tensions(steps, np.ones((len(steps), len(robot.tendons))))
    if planar_symmetry_problems(robot, tuple(alike), environment):
        return None
    mirrors = tendon_mirrors(robot)
    return np.array([mirrors[k] for k in range(len(robot.tendons))])


def is_canonical(tensions: np.ndarray, permutation: np.ndarray) -> bool:
    """Whether ``tensions`` (T, n_tendons) [N] is the canonical one of itself and its mirror ``tensions[:,
    permutation]``: at the first step and tendon (step by step, tendons in order) where the two differ by more than
    ``MIRROR_TENSION_TOLERANCE_N``, its own tension is the larger (the lower-numbered tendon of the first unequal
    mirror pair pulls harder). A mirror-symmetric answer is canonical."""
    for difference in (tensions - tensions[:, permutation]).ravel():
        if abs(difference) > MIRROR_TENSION_TOLERANCE_N:
            return bool(difference > 0.0)
    return True


def _is_mirror_symmetric(tensions: np.ndarray, permutation: np.ndarray) -> bool:
    """Whether ``tensions`` (T, n_tendons) [N] equal their mirror image to ``MIRROR_TENSION_TOLERANCE_N``."""
    return bool(np.all(np.abs(tensions - tensions[:, permutation]) <= MIRROR_TENSION_TOLERANCE_N))


def _mirror_asymmetric(nlp, w: np.ndarray, permutation: np.ndarray) -> np.ndarray:
    """``w`` with the scaled tensions of every mirror pair ``(k, permutation[k])``, ``k < permutation[k]``, of every
    step moved apart by ``MIRROR_ESCAPE_STEP`` (``k`` up, its mirror down)."""
    moved = np.array(w, dtype=float)
    pairs = [(k, int(m)) for k, m in enumerate(permutation) if k < m]
    for e in nlp.steps[0]:
        if e == 0:
            continue
        block = nlp.variables.slices[("tau", 0, e)]
        for k, m in pairs:
            moved[block.start + k] += MIRROR_ESCAPE_STEP
            moved[block.start + m] -= MIRROR_ESCAPE_STEP
    return moved


def _weighted_stats(errors: np.ndarray, weights: np.ndarray) -> tuple[float, float]:
    active = weights > 0
    if not np.any(active):
        return 0.0, 0.0
    return float(np.max(errors[active])), float(np.sqrt(np.mean(errors[active] ** 2)))


def find_same_shape(
    robot: Robot,
    target_positions: np.ndarray,
    initial_steps: Sequence[Step],
    *,
    environment: Environment = Environment(),
    cmi_objective: str | None = None,
    shape_tolerance: float | None = None,
    disk_weights: np.ndarray | None = None,
    model: ModelOptions = ModelOptions(),
    solver: SolverOptions | None = None,
    options: InverseOptions = InverseOptions(),
) -> SameShapeResult:
    """Tensions of the lock sequence ``initial_steps`` that reproduce ``target_positions`` (seed VI-B as an NLP).

    Of a mirror-symmetric problem (:func:`mirror_permutation`) the canonical one of the optimum and its mirror is
    returned (:func:`is_canonical`), so the answer does not depend on which of the two rounding led IPOPT to.

    Parameters
    ----------
    robot : Robot
    target_positions : ndarray, shape (n+1, 3) or (n, 3)
        Target disk centres [m], base frame (e.g. :func:`target_from_sequence`).
    initial_steps : sequence of Step
        The sequence whose tensions are sought: its lock layouts and loads are kept, its tensions are the warm
        start (forward-solved first).
    environment : Environment
        Gravity [m/s^2] (base frame).
    cmi_objective : {None, "min", "max"}
        Phase 2: the lowest / highest final CMI with every weighted disk within ``shape_tolerance`` of the target.
    shape_tolerance : float, optional
        [m]; required with ``cmi_objective``. Without it, success does not depend on how close the shape gets
        (the errors are reported); with it, a verified worst-disk error above it is an infeasibility.
    disk_weights : ndarray, shape (n+1,), optional
        Weights of the squared disk errors (default 1 for every disk).
    """
    n = robot.n_disks
    target = as_disk_array(target_positions, n, "target_positions")
    weights = np.ones(n + 1) if disk_weights is None else np.asarray(disk_weights, dtype=float)
    if weights.shape != (n + 1,) or np.any(weights < 0):
        raise ModelError(f"disk_weights must be {n + 1} values >= 0")
    if cmi_objective not in (None, "min", "max"):
        raise ModelError(f"cmi_objective must be None, 'min' or 'max'; got {cmi_objective!r}")
    if cmi_objective is not None and not (shape_tolerance is not None and shape_tolerance > 0):
        raise ModelError("cmi_objective needs a shape_tolerance > 0 [m]")
    steps = list(initial_steps)
    if not steps:
        raise ModelError("initial_steps needs at least one step")
    check_model_terms(model, environment, [steps])
    layouts = step_layouts(steps)
    robot = with_lock_disks(robot, layouts)
    start = time.perf_counter()
    build = 0.0

    warm = verify_forward(robot, steps, environment, model, solver)
    initial_error = (float(np.max(disk_errors(warm.final.disk_positions, target))) if is_complete(warm, steps)
                     else float("nan"))

    first = run_first_phase(robot, model, layouts, steps, warm, options=options,
                            parameters=lambda nlp: shape_parameters(nlp, robot, environment, steps, target=target,
                                                                    weights=weights))
    nlp, phase1, p = first.nlp, first.run, first.p
    build += first.build_time_s
    phases = [phase1]
    best, messages = phase1, []
    if not phase1.success:
        messages.append(f"shape fit did not converge ({phase1.status})")

    nlp_cmi = float("nan")
    active_nlp = nlp
    # a symmetric problem's answer and its mirror are both optima (the canonical one is returned, verified below),
    # and a symmetric answer may be the saddle between them (the CMI phase's escape)
    permutation = mirror_permutation(robot, steps, environment, target, weights)
    if cmi_objective is not None and phase1.success:
        assert shape_tolerance is not None  # checked above: the CMI objective needs it
        cnlp, c_nlp = build_nlp(nlp_spec(robot, model, (layouts,), compliance=True,
                                      compliance_form=options.compliance_form))
        c_ipopt, c_build = ipopt_solver(cnlp, options, options.compliance_hessian,
                                        ipopt_settings=cmi_phase_ipopt_settings(options),
                                        compiled=solver.compiled if solver is not None else False)
        build += c_nlp + c_build
        cp = shape_parameters(cnlp, robot, environment, steps, target=target, weights=weights)
        copy_friction_directions(nlp, p, cnlp, cp)
        cnlp.parameters.set(cp, "w_shape", 0.0)
        cnlp.parameters.set(cp, "w_cmi", 1.0 if cmi_objective == "min" else -1.0)
        cnlp.parameters.set(cp, "w_effort", options.cmi_effort_weight)
        cw0 = transfer_solution(nlp, phase1.w, cnlp, cp)
        fit_error = _weighted_stats(disk_errors(nlp_disk_positions(nlp, phase1.w, p), target), weights)[0]
        if fit_error > shape_tolerance:
            messages.append(
                f"infeasible: the closest shape found is {fit_error * 1e3:.4g} mm off at its worst disk, more than the "
                f"shape tolerance {shape_tolerance * 1e3:.4g} mm"
            )
        else:
            c_lbx, c_ubx = cnlp.variable_bounds(options.max_tension)
            c_lbg, c_ubg = cnlp.constraint_bounds(distance_tolerance=shape_tolerance, weights=weights)
            phase2 = run_ipopt(cnlp, c_ipopt, c_build, cw0, cp, lbx=c_lbx, ubx=c_ubx, lbg=c_lbg, ubg=c_ubg)
            phases.append(phase2)
            if phase2.success and permutation is not None and _is_mirror_symmetric(
                    nlp_tensions(cnlp, phase2.w), permutation):
                escape = run_ipopt(cnlp, c_ipopt, 0.0, _mirror_asymmetric(cnlp, phase2.w, permutation), cp,
                                   lbx=c_lbx, ubx=c_ubx, lbg=c_lbg, ubg=c_ubg)
                phases.append(escape)
                if escape.success and escape.objective < phase2.objective:
                    phase2 = escape
            if phase2.success:
                best, active_nlp, p = phase2, cnlp, cp
                assert cnlp.cmi is not None  # built with compliance=True
                nlp_cmi = float(cnlp.cmi(phase2.w, cp))
            else:
                messages.append(f"CMI phase did not converge ({phase2.status}); the shape-fit tensions are reported")

    tensions = nlp_tensions(active_nlp, best.w)
    nlp_positions = nlp_disk_positions(active_nlp, best.w, p)
    mirrored = permutation is not None and not is_canonical(tensions, permutation)
    if mirrored:
        assert permutation is not None  # mirrored only with a permutation
        tensions, nlp_positions = tensions[:, permutation], nlp_positions * np.array([1.0, -1.0, 1.0])
    nlp_max, nlp_rms = _weighted_stats(disk_errors(nlp_positions, target), weights)
    verification = verify_forward(robot, replace_tensions(steps, tensions), environment, model, solver)
    ok_forward = is_complete(verification, steps)
    if ok_forward:
        verified = verification.final.disk_positions
        ver_max, ver_rms = _weighted_stats(disk_errors(verified, target), weights)
        gap = float(np.max(disk_errors(verified, nlp_positions)))
        cmi = compliance(verification.final).cmi
    else:
        verified = np.full((n + 1, 3), np.nan)
        ver_max = ver_rms = gap = cmi = float("nan")
        messages.append(f"forward verification failed: {verification.final.message}")
    if ok_forward and not gap <= options.branch_tolerance:
        messages.append(
            f"the forward sequence lands {gap * 1e3:.3g} mm away from the NLP solution (another equilibrium branch)"
        )
    if (ok_forward and shape_tolerance is not None
            and not ver_max <= shape_tolerance * (1 + 1e-6) + options.branch_tolerance):
        messages.append(
            f"infeasible: the closest shape found is {ver_max * 1e3:.4g} mm off at its worst disk, more than the "
            f"shape tolerance {shape_tolerance * 1e3:.4g} mm"
        )
    success = not messages
    return SameShapeResult(
        success=success,
        message="ok" if success else "; ".join(messages),
        layouts=layouts,
        tensions=tensions,
        initial_max_disk_error_m=initial_error,
        nlp_max_disk_error_m=nlp_max,
        nlp_rms_disk_error_m=nlp_rms,
        verified_max_disk_error_m=ver_max,
        verified_rms_disk_error_m=ver_rms,
        branch_gap_m=gap,
        cmi=cmi,
        nlp_cmi=nlp_cmi,
        cmi_objective=cmi_objective,
        shape_tolerance=shape_tolerance,
        disk_positions=verified,
        phases=tuple(phases),
        verification=verification,
        build_time_s=build,
        solve_time_s=time.perf_counter() - start - build,
        mirrored=mirrored,
    )


