"""Inverse problems on locking sequences (layer 4): same shape with other stiffness, actuation planning,
compliance-optimal lock placement and calibration. Every driver returns a frozen result;
:func:`tdcr_nlp.results_io.to_record` makes its JSON record.

One module each: :mod:`.driver` (the NLP driver the others share), :mod:`.same_shape`, :mod:`.planning`,
:mod:`.placement`, :mod:`.calibration`; this package re-exports their public names.

All NLPs are the full-space form of :mod:`tdcr_nlp.model.inverse_nlp` (equilibria of every step as equality
constraints, tensions bounded, exact derivatives, exact Hessian where cheap) solved by IPOPT, warm-started from
forward solves, and every answer is **verified** by re-running the forward sequence (:class:`SequenceRunner`,
continuous loading picks the physical branch): both the NLP's and the forward run's errors are reported, and a
disagreement beyond ``InverseOptions.branch_tolerance`` is a failure (``success=False`` with the reason).

* :func:`find_same_shape` - seed VI-B as an NLP: the tensions of a given lock sequence that reproduce a target
  shape (phase 1: least squares on the disk positions); optionally (phase 2) the lowest or highest final CMI with
  every disk within a tolerance of the target (IFT compliance in the graph, limited-memory Hessian).
* :func:`plan_actuation` - a small discrete search over lock-engagement orders; per order an NLP for the
  tensions (reach the target, then minimise ``+-log CMI + w sum (tau/tau_s)^2`` within the tolerance); ranked.
* :func:`place_locks` - exhaustive search over intermediate lock disks for the seed study's C/S recipes
  (the same runs as :func:`~tdcr_nlp.analysis.studies.lock_position_study`), with a local search for large counts.
* :func:`calibrate` - Young's modulus and the measurement rotation from measured disk positions of several
  configurations, by least squares with exact derivatives: Levenberg-Marquardt with implicit-function
  sensitivities through every step (default; one small symbolic build per sequence signature), or one
  full-space IPOPT NLP over all training configurations (its build grows with the number of steps); then
  forward predictions of held-out configurations and seed Table I-style error statistics.

SI units throughout; angles in radians; positions of disks ``0..n`` in rows. Lock disks that a sequence uses but
``robot.lock_disks`` lacks are added (each with ``robot.lock_mass``), the same way in the NLP and in the forward
runs, so that both see the same disk masses.
"""

from tdcr_nlp.analysis.inverse.calibration import (
    CALIBRATION_METHODS,
    MEASUREMENT_COLUMNS,
    CalibrationResult,
    ErrorStatistics,
    calibrate,
    measurement_records,
    measurements_from_records,
    synthetic_measurements,
)
from tdcr_nlp.analysis.inverse.driver import InverseOptions, NlpRun, friction_directions, target_from_sequence
from tdcr_nlp.analysis.inverse.placement import PlacementCandidate, PlacementResult, place_locks, placement_steps
from tdcr_nlp.analysis.inverse.planning import (
    PlanAlternative,
    PlanResult,
    PlanTarget,
    constant_curvature_tensions,
    engagement_layouts,
    engagement_orders,
    plan_actuation,
)
from tdcr_nlp.analysis.inverse.same_shape import SameShapeResult, find_same_shape

__all__ = [
    "CALIBRATION_METHODS", "MEASUREMENT_COLUMNS", "CalibrationResult", "ErrorStatistics", "InverseOptions", "NlpRun",
    "PlacementCandidate", "PlacementResult", "PlanAlternative", "PlanResult", "PlanTarget", "SameShapeResult",
    "calibrate", "constant_curvature_tensions", "engagement_layouts", "engagement_orders", "find_same_shape",
    "friction_directions",
    "measurement_records", "measurements_from_records", "place_locks", "placement_steps", "plan_actuation",
    "synthetic_measurements", "target_from_sequence",
]
