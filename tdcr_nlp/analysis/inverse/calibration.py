"""Calibration of Young's modulus and the measurement rotation (layer 4): :func:`calibrate`."""

from __future__ import annotations

import time
from dataclasses import dataclass, field, replace
from collections.abc import Iterable, Mapping, Sequence

import casadi as ca
import numpy as np

from tdcr_nlp.errors import ModelError
from tdcr_nlp.loading import Environment, Step
from tdcr_nlp.model.inverse_nlp import SequenceNlp, build_sequence_nlp, nlp_spec
from tdcr_nlp.model.rotations import rotation_angles, rotation_matrix
from tdcr_nlp.model.problem import ModelOptions
from tdcr_nlp.robot import Robot
from tdcr_nlp.solve.backends import SolverOptions
from tdcr_nlp.solve.least_squares import LevenbergMarquardtOptions, levenberg_marquardt
from tdcr_nlp.analysis.inverse.driver import (
    InverseOptions, NlpRun, build_nlp, check_model_terms, gauss_newton_function, ipopt_solver, is_complete, run_ipopt,
    set_step_parameters, step_layouts, verify_forward, warm_start, with_lock_disks,
)




# ====================================================================================== 4. calibration
MEASUREMENT_COLUMNS = ("config_id", "disk", "x_m", "y_m", "z_m")
CALIBRATION_METHODS = ("gauss_newton", "ipopt")


def measurements_from_records(records: Iterable[Mapping]) -> dict[str, np.ndarray]:
    """Measured disk positions per configuration from CSV-like records.

    Each record has ``config_id`` (str), ``disk`` (int, 0..n) and ``x_m``, ``y_m``, ``z_m`` [m] in the measurement
    frame (strings are converted: ``csv.DictReader`` rows work as they are). Returns
    ``config_id -> array (k, 4)`` of ``(disk, x, y, z)`` rows sorted by disk.

    Raises ``ModelError`` naming the record for a missing column or a bad number.
    """
    grouped: dict[str, list] = {}
    for index, record in enumerate(records):
        missing = [c for c in MEASUREMENT_COLUMNS if c not in record]
        if missing:
            raise ModelError(f"measurement record {index}: missing column(s) {missing}; expected "
                             f"{list(MEASUREMENT_COLUMNS)}")
        try:
            row = [int(record["disk"]), float(record["x_m"]), float(record["y_m"]), float(record["z_m"])]
        except (TypeError, ValueError) as error:
            raise ModelError(f"measurement record {index}: {error}") from error
        grouped.setdefault(str(record["config_id"]), []).append(row)
    return {key: np.array(sorted(rows, key=lambda r: r[0])) for key, rows in grouped.items()}


def measurement_records(measurements: Mapping[str, np.ndarray]) -> list[dict]:
    """The inverse of :func:`measurements_from_records` (rows for a CSV with ``MEASUREMENT_COLUMNS``)."""
    rows = []
    for key, array in measurements.items():
        for disk, x, y, z in np.asarray(array):
            rows.append({"config_id": key, "disk": int(disk), "x_m": float(x), "y_m": float(y), "z_m": float(z)})
    return rows


def synthetic_measurements(
    robot: Robot,
    configurations: Mapping[str, Sequence[Step]],
    youngs_modulus: float,
    angles: Sequence[float] | np.ndarray,
    *,
    noise_std: float = 0.0,
    disks: Sequence[int] | None = None,
    environment: Environment = Environment(),
    gravity_in_measurement_frame: bool = False,
    seed: int = 0,
    model: ModelOptions = ModelOptions(),
    solver: SolverOptions | None = None,
) -> dict[str, np.ndarray]:
    """Measurements made by the model: ``m = R(angles) O + N(0, noise_std^2)`` [m] at ``disks`` (default 1..n).

    ``youngs_modulus`` [Pa] replaces the robot's; with ``gravity_in_measurement_frame`` the environment's gravity is
    in the measurement frame (the model sees ``R^T g``). Raises ``ModelError`` if a configuration does not converge.
    """
    rng = np.random.default_rng(seed)
    robot = with_lock_disks(robot, [layout for steps in configurations.values() for layout in step_layouts(steps)])
    n = robot.n_disks
    disks = list(range(1, n + 1)) if disks is None else list(disks)
    rotation = rotation_matrix(angles)
    gravity = np.asarray(environment.gravity, dtype=float)
    env = Environment(tuple(rotation.T @ gravity)) if gravity_in_measurement_frame else environment
    true_robot = replace(robot, youngs_modulus=float(youngs_modulus))
    out = {}
    for key, steps in configurations.items():
        result = verify_forward(true_robot, list(steps), env, model, solver)
        if not is_complete(result, steps):
            raise ModelError(f"configuration {key!r} did not converge: {result.final.message}")
        points = (rotation @ result.final.disk_positions[disks].T).T + noise_std * rng.standard_normal((len(disks), 3))
        out[key] = np.column_stack([np.array(disks, dtype=float), points])
    return out


@dataclass(frozen=True)
class ErrorStatistics:
    """Position-error statistics of one disk over a group of configurations (seed Table I layout)."""

    group: str
    disk: int
    count: int
    mean_pct: float
    median_pct: float
    min_pct: float
    max_pct: float
    mean_m: float
    max_m: float


@dataclass(frozen=True)
class CalibrationResult:
    """Fitted Young's modulus and measurement rotation, with held-out error statistics.

    Attributes
    ----------
    success : bool
        The fit converged and every prediction converged.
    youngs_modulus : float
        [Pa].
    angles : ndarray, shape (3,)
        ``(a, b, c)`` [rad] of ``R_meas_base = Rz(c) Ry(b) Rx(a)``.
    rotation : ndarray, shape (3, 3)
    train_ids, test_ids : tuple of str
    train_rms_m, test_rms_m : float
        RMS disk-position error [m] over all measured disks (forward predictions with the fitted values).
    statistics : tuple of ErrorStatistics
        Held-out (or training, when nothing is held out) errors at ``report_disks``, per group, % of ``L``.
    per_configuration : dict
        ``config_id -> {"rms_m", "max_m", "held_out"}``.
    fit : NlpRun
    predictions : dict
        ``config_id -> SequenceResult``: the forward runs with the fitted values (base frame), as checked.
    """

    success: bool
    message: str
    youngs_modulus: float
    angles: np.ndarray
    rotation: np.ndarray = field(repr=False)
    initial_youngs_modulus: float = 0.0
    initial_angles: np.ndarray | None = field(repr=False, default=None)
    train_ids: tuple = ()
    test_ids: tuple = ()
    train_rms_m: float = float("nan")
    test_rms_m: float = float("nan")
    statistics: tuple = field(repr=False, default=())
    per_configuration: dict = field(repr=False, default_factory=dict)
    fit: NlpRun | None = field(repr=False, default=None)
    build_time_s: float = 0.0
    solve_time_s: float = 0.0
    predictions: dict = field(repr=False, default_factory=dict)

    def table_markdown(self) -> str:
        """The statistics in seed Table I's layout: one column per (group, disk), rows mean/median/min/max (%)."""
        columns = [(s.group, s.disk) for s in self.statistics]
        by_key = {(s.group, s.disk): s for s in self.statistics}
        head = "| | " + " | ".join(f"{g} disk {d} ({by_key[(g, d)].count})" for g, d in columns) + " |"
        rule = "|---|" + "---|" * len(columns)
        lines = [head, rule]
        for label, attribute in (("Average", "mean_pct"), ("Median", "median_pct"), ("Minimum", "min_pct"),
                                 ("Maximum", "max_pct")):
            lines.append(f"| {label} | " + " | ".join(f"{getattr(by_key[c], attribute):.3f}" for c in columns) + " |")
        return "\n".join(lines)


def _kabsch(model_points: np.ndarray, measured: np.ndarray) -> np.ndarray:
    """Rotation ``R`` minimising ``sum |R a - b|^2`` (no translation)."""
    h = model_points.T @ measured
    u, _, vt = np.linalg.svd(h)
    d = np.sign(np.linalg.det(vt.T @ u.T))
    return vt.T @ np.diag([1.0, 1.0, d]) @ u.T


def calibrate(
    robot: Robot,
    configurations: Mapping[str, Sequence[Step]],
    measurements: Mapping[str, np.ndarray],
    *,
    holdout: Sequence[str] = (),
    environment: Environment = Environment(),
    gravity_in_measurement_frame: bool = False,
    fit_youngs_modulus: bool = True,
    fit_rotation: bool = True,
    report_disks: Sequence[int] | None = None,
    groups: Mapping[str, str] | None = None,
    model: ModelOptions = ModelOptions(),
    method: str = "gauss_newton",
    solver: SolverOptions | None = None,
    options: InverseOptions = InverseOptions(),
) -> CalibrationResult:
    """Fit Young's modulus and the measurement rotation to measured disk positions (least squares, exact derivatives).

    Objective ``sum |R^T m - O(x)|^2 / L^2`` over the measured disks of the training configurations (all but
    ``holdout``), subject to the equilibrium of every step (tensions, loads and lock layouts known; the locked
    lengths follow the previous steps' shapes). Unknowns ``theta = (E / E_ref, a, b, c)`` with
    ``m = Rz(c) Ry(b) Rx(a) O``. ``method="gauss_newton"`` (default): Levenberg-Marquardt on ``theta`` with
    the exact reduced Jacobian ``e_theta - e_x g_x^{-1} g_theta`` (implicit-function theorem through the whole
    sequence), states restored by Newton each iteration; ``method="ipopt"``: the same problem in full space
    (one NLP, exact Hessian). Start: ``E_ref`` = the robot's and the rotation that best aligns the nominal
    model's disks with the measurements (Kabsch). The fitted values are then checked by forward runs
    (:class:`SequenceRunner`) of every configuration; errors at ``report_disks`` (default ``n/2`` and ``n``) are
    summarised per ``groups`` label (default one group ``all``) on the held-out configurations (on the training
    ones if none is held out).

    Parameters
    ----------
    configurations : mapping config_id -> sequence of Step
        Tension sequences (the actuator inputs of each measured configuration).
    measurements : mapping config_id -> array (k, 4)
        ``(disk, x, y, z)`` rows [m] in the measurement frame (:func:`measurements_from_records`).
    holdout : sequence of str
        Configurations kept out of the fit (the statistics are about them).
    environment : Environment
        Gravity [m/s^2]: in the base frame, or in the measurement frame with ``gravity_in_measurement_frame``
        (then the model sees ``R^T g``, so a tilted base also tilts gravity).
    report_disks : sequence of int, optional
    groups : mapping config_id -> str, optional
        Column groups of the statistics (the seed's Table I has one per case).
    """
    n = robot.n_disks
    start = time.perf_counter()
    if method not in CALIBRATION_METHODS:
        raise ModelError(f"method must be one of {CALIBRATION_METHODS}; got {method!r}")
    missing = [key for key in configurations if key not in measurements]
    if missing:
        raise ModelError(f"configurations without measurements: {missing}")
    unknown = [key for key in holdout if key not in configurations]
    if unknown:
        raise ModelError(f"holdout ids not among the configurations: {unknown}")
    for key, array in measurements.items():
        array = np.asarray(array)
        if array.ndim != 2 or array.shape[1] != 4 or np.any(array[:, 0] < 0) or np.any(array[:, 0] > n):
            raise ModelError(f"measurements[{key!r}] must be rows (disk 0..{n}, x, y, z); got shape {array.shape}")
    check_model_terms(model, environment, configurations.values())
    robot = with_lock_disks(robot, [layout for steps in configurations.values() for layout in step_layouts(steps)])
    train = tuple(key for key in configurations if key not in set(holdout))
    test = tuple(key for key in configurations if key in set(holdout))
    if not train:
        raise ModelError("nothing left to fit: every configuration is held out")
    report_disks = (n // 2, n) if report_disks is None else tuple(report_disks)
    gravity = np.asarray(environment.gravity, dtype=float)

    # nominal forward runs (warm start) and the Kabsch start rotation
    solver_options = solver if solver is not None else SolverOptions()
    nominal_env = environment
    nominal = {key: verify_forward(robot, list(configurations[key]), nominal_env, model, solver) for key in train}
    model_points, measured_points = [], []
    for key in train:
        if is_complete(nominal[key], configurations[key]):
            array = np.asarray(measurements[key])
            model_points.append(nominal[key].final.disk_positions[array[:, 0].astype(int)])
            measured_points.append(array[:, 1:])
    initial_rotation = _kabsch(np.vstack(model_points), np.vstack(measured_points)) if model_points else np.eye(3)
    initial_angles = rotation_angles(initial_rotation) if fit_rotation else np.zeros(3)

    fit_function = _fit_gauss_newton if method == "gauss_newton" else _fit_ipopt
    fit, youngs_scale, angles = fit_function(
        robot, configurations, measurements, train=train, nominal=nominal, environment=environment,
        gravity_in_measurement_frame=gravity_in_measurement_frame, fit_e=fit_youngs_modulus, fit_r=fit_rotation,
        initial_angles=initial_angles, model=model, options=options, compiled=solver_options.compiled,
    )
    build = fit.build_time_s
    messages = [] if fit.success else [f"fit did not converge ({fit.status})"]
    youngs = robot.youngs_modulus * youngs_scale
    rotation = rotation_matrix(angles)

    # forward predictions with the fitted values (the fitted modulus makes cores of its own, which no other run is
    # likely to share: not compiled for later runs)
    fitted = replace(robot, youngs_modulus=youngs)
    fitted_solver = replace(solver_options, compiled=False) if solver_options.compiled == "auto" else solver
    env = Environment(tuple(rotation.T @ gravity)) if gravity_in_measurement_frame else environment
    per_config, errors_by_key, predictions = {}, {}, {}
    for key, steps in configurations.items():
        result = predictions[key] = verify_forward(fitted, list(steps), env, model, fitted_solver)
        array = np.asarray(measurements[key])
        if not is_complete(result, steps):
            messages.append(f"prediction of {key!r} did not converge")
            continue
        predicted = (rotation @ result.final.disk_positions[array[:, 0].astype(int)].T).T
        errors = np.linalg.norm(predicted - array[:, 1:], axis=1)
        errors_by_key[key] = dict(zip(array[:, 0].astype(int), errors, strict=True))
        per_config[key] = {"rms_m": float(np.sqrt(np.mean(errors**2))), "max_m": float(np.max(errors)),
                           "held_out": key in test}

    def rms(keys) -> float:
        values = [e for k in keys if k in errors_by_key for e in errors_by_key[k].values()]
        return float(np.sqrt(np.mean(np.square(values)))) if values else float("nan")

    report_keys = test if test else train
    statistics = []
    labels = {key: (groups or {}).get(key, "all") for key in report_keys}
    for group in sorted(set(labels.values())):
        keys = [k for k in report_keys if labels[k] == group]
        for disk in report_disks:
            values = np.array([errors_by_key[k][disk] for k in keys if k in errors_by_key and disk in errors_by_key[k]])
            if values.size == 0:
                continue
            pct = 100.0 * values / robot.length
            statistics.append(
                ErrorStatistics(group, int(disk), int(values.size), float(np.mean(pct)), float(np.median(pct)),
                                float(np.min(pct)), float(np.max(pct)), float(np.mean(values)), float(np.max(values)))
            )
    success = not messages
    return CalibrationResult(
        success=success,
        message="ok" if success else "; ".join(messages),
        youngs_modulus=youngs,
        angles=np.asarray(angles, dtype=float),
        rotation=rotation,
        initial_youngs_modulus=robot.youngs_modulus,
        initial_angles=initial_angles,
        train_ids=train,
        test_ids=test,
        train_rms_m=rms(train),
        test_rms_m=rms(test),
        statistics=tuple(statistics),
        per_configuration=per_config,
        fit=fit,
        build_time_s=build,
        solve_time_s=time.perf_counter() - start - build,
        predictions=predictions,
    )


def _calibration_parameters(nlp, robot, s, steps, *, measured, gravity, p=None):
    n = robot.n_disks
    if p is None:
        p = nlp.base_parameters(robot)
        nlp.parameters.set(p, "gravity", gravity)
        nlp.parameters.set(p, "w_shape", 1.0)
    set_step_parameters(nlp, p, s, steps, robot, with_tensions=True)
    array = np.asarray(measured)
    targets, weights = np.zeros((n + 1, 3)), np.zeros(n + 1)
    targets[array[:, 0].astype(int)] = array[:, 1:]
    weights[array[:, 0].astype(int)] = 1.0
    nlp.parameters.set(p, ("targets", s), targets.ravel())
    nlp.parameters.set(p, ("weights", s), weights)
    return p


def _fit_ipopt(robot, configurations, measurements, *, train, nominal, environment, gravity_in_measurement_frame, fit_e,
               fit_r, initial_angles, model, options, compiled=False):
    """Full space: one NLP over every training configuration, exact Hessian (build time grows with the steps)."""
    gravity = np.asarray(environment.gravity, dtype=float)
    sequences = tuple(step_layouts(configurations[key]) for key in train)
    spec = nlp_spec(robot, model, sequences, free_tensions=False, fit_youngs_modulus=fit_e, fit_rotation=fit_r,
                    gravity_in_measurement_frame=gravity_in_measurement_frame)
    nlp, t_nlp = build_nlp(spec)
    ipopt, t_build = ipopt_solver(nlp, options, "exact")
    p = nlp.base_parameters(robot)
    nlp.set_layouts(p, sequences)
    nlp.parameters.set(p, "gravity", gravity)
    nlp.parameters.set(p, "w_shape", 1.0)
    w0 = np.zeros(nlp.n_w)
    for s, key in enumerate(train):
        _calibration_parameters(nlp, robot, s, list(configurations[key]), measured=measurements[key], gravity=gravity,
                                p=p)
        warm_start(nlp, w0, s, nominal[key], None)
    if fit_e:
        nlp.variables.set(w0, "E", 1.0)
    if fit_r:
        nlp.variables.set(w0, "angles", initial_angles)
    lbx, ubx = nlp.variable_bounds(options.max_tension)
    lbg, ubg = nlp.constraint_bounds()
    fit = run_ipopt(nlp, ipopt, t_nlp + t_build, w0, p, lbx=lbx, ubx=ubx, lbg=lbg, ubg=ubg)
    youngs_scale = float(nlp.variables.get(fit.w, "E")[0]) if fit_e else 1.0
    angles = nlp.variables.get(fit.w, "angles") if fit_r else np.zeros(3)
    return fit, youngs_scale, angles


@dataclass
class GaussNewtonState:
    """One training configuration inside :func:`_fit_gauss_newton` (``w`` is updated in place as theta moves).

    Attributes
    ----------
    nlp : SequenceNlp
        The configuration's full-space NLP (fixed tensions; E and angles as variables).
    function : casadi.Function
        ``(w, p) -> (g_eq, dg_eq/dw, e, de/dw)``: equilibria, their Jacobian, residuals of the fit and their
        Jacobian (:meth:`~tdcr_nlp.model.inverse_nlp.SequenceNlp.gauss_newton_function`).
    p : ndarray, shape (n_p,)
        Its parameter vector (tensions, loads, measured positions).
    w : ndarray, shape (n_w,)
        The current point: states of every step and theta.
    theta_index : ndarray of int
        Positions of theta (E scale, angles) in ``w``.
    x_index : ndarray of int
        Positions of the states (everything else) in ``w``.
    """

    nlp: SequenceNlp
    function: ca.Function
    p: np.ndarray
    w: np.ndarray
    theta_index: np.ndarray
    x_index: np.ndarray


def _fit_gauss_newton(robot, configurations, measurements, *, train, nominal, environment, gravity_in_measurement_frame,
                      fit_e, fit_r, initial_angles, model, options, compiled=False, max_iterations=60):
    """Levenberg-Marquardt on theta = (E / E_ref, angles) with implicit-function sensitivities (``compiled``:
    the Gauss-Newton Functions' compiled twins where the cache has them, :func:`gauss_newton_function`).

    Per configuration (one Function per sequence signature): the equilibria of its steps ``g(x, theta) = 0`` are
    restored by Newton on the stacked steps (warm, so the branch is kept), then ``dx/dtheta = -g_x^{-1} g_theta``
    and the residual Jacobian ``e_theta + e_x dx/dtheta`` (exact, CasADi). The steps are the package's one
    Levenberg-Marquardt loop (:func:`tdcr_nlp.solve.least_squares.levenberg_marquardt`, stopped where the gradient,
    the step or the decrease vanish); the states follow a trial step by the tangent ``x + (dx/dtheta) d`` and a
    restoration, and go back where the trial is rejected.
    """
    start = time.perf_counter()
    gravity = np.asarray(environment.gravity, dtype=float)
    build = 0.0
    states: list[GaussNewtonState] = []
    for key in train:
        steps = list(configurations[key])
        layouts = step_layouts(steps)
        spec = nlp_spec(robot, model, (layouts,), free_tensions=False, fit_youngs_modulus=fit_e, fit_rotation=fit_r,
                        gravity_in_measurement_frame=gravity_in_measurement_frame)
        t0 = time.perf_counter()
        nlp = build_sequence_nlp(spec)
        function = gauss_newton_function(nlp, compiled)
        build += time.perf_counter() - t0
        p = _calibration_parameters(nlp, robot, 0, steps, measured=measurements[key], gravity=gravity)
        nlp.set_layouts(p, (layouts,))
        if not fit_r:
            nlp.parameters.set(p, "angles", np.zeros(3))
        w = np.zeros(nlp.n_w)
        warm_start(nlp, w, 0, nominal[key], None)
        theta_index = np.concatenate([np.arange(nlp.n_w)[nlp.variables.slices[k]] for k in ("E", "angles")
                                      if nlp.variables.has(k)])
        x_index = np.setdiff1d(np.arange(nlp.n_w), theta_index)
        states.append(GaussNewtonState(nlp, function, p, w, theta_index, x_index))
    theta = np.concatenate(([np.ones(1)] if fit_e else [])
                           + ([np.asarray(initial_angles, dtype=float)] if fit_r else []))

    def with_theta(state: GaussNewtonState, w, th):
        w = np.array(w)
        w[state.theta_index] = th
        return w

    def restore(state: GaussNewtonState, w) -> tuple[np.ndarray, bool]:
        function, p, x_index = state.function, state.p, state.x_index
        for _ in range(40):
            g, jac_g, _, _ = function(w, p)
            g = g.full().ravel()
            norm = float(np.max(np.abs(g), initial=0.0))
            if not np.isfinite(norm):
                return w, False
            if norm <= 1e-12:
                return w, True
            jac = jac_g.full()[:, x_index]
            try:
                step = -np.linalg.solve(jac, g)
            except np.linalg.LinAlgError:
                return w, False
            alpha = 1.0
            for _ in range(30):
                trial = np.array(w)
                trial[x_index] += alpha * step
                g_trial = function(trial, p)[0].full().ravel()
                if np.all(np.isfinite(g_trial)) and np.max(np.abs(g_trial)) < (1 - 0.5 * alpha) * norm:
                    break
                alpha *= 0.5
            w = trial
        g = function(w, p)[0].full().ravel()
        return w, bool(np.max(np.abs(g), initial=0.0) <= 1e-10)

    def linearise(th):
        """Residuals, reduced Jacobian and tangents at theta (states restored in place)."""
        residuals, jacobians, tangents = [], [], []
        for state in states:
            function, p, theta_index = state.function, state.p, state.theta_index
            x_index = state.x_index
            w, ok = restore(state, with_theta(state, state.w, th))
            if not ok:
                return None
            state.w = w
            _, jac_g, e, jac_e = function(w, p)
            jac_g, jac_e = jac_g.full(), jac_e.full()
            sensitivity = -np.linalg.solve(jac_g[:, x_index], jac_g[:, theta_index])
            residuals.append(e.full().ravel())
            jacobians.append(jac_e[:, theta_index] + jac_e[:, x_index] @ sensitivity)
            tangents.append(sensitivity)
        return np.concatenate(residuals), np.vstack(jacobians), tangents

    # the states follow each trial step by their tangents (then a restoration); a rejected trial puts them back
    tangents: dict[str, list | None] = {"accepted": None, "candidate": None}
    saved: list[np.ndarray] = []

    def evaluate(th: np.ndarray, step: np.ndarray | None):
        if tangents["candidate"] is not None:  # the last trial was accepted
            tangents["accepted"], tangents["candidate"] = tangents["candidate"], None
        if step is not None:
            saved[:] = [np.array(state.w) for state in states]
            assert tangents["accepted"] is not None  # set at the start point
            for state, tangent in zip(states, tangents["accepted"], strict=True):
                state.w = np.array(state.w)
                state.w[state.x_index] += tangent @ step
        out = linearise(th)
        if out is None:
            return None
        if step is None:
            tangents["accepted"] = out[2]
        else:
            tangents["candidate"] = out[2]
        return out[0], out[1]

    def rejected() -> None:
        tangents["candidate"] = None
        for state, w in zip(states, saved, strict=True):
            state.w = w

    settings = LevenbergMarquardtOptions(max_iterations=max_iterations, gradient_tolerance=1e-14,
                                         step_tolerance=1e-10, decrease_tolerance=1e-14, initial_damping=1e-3)
    lm = levenberg_marquardt(theta, evaluate, settings, rejected=rejected)
    theta, iterations, residual = lm.x, lm.iterations, lm.residual
    status = {"converged": "converged", "damping exploded (no descent)": "no_descent",
              "max_iterations": "max_iterations"}.get(lm.message, "restoration_failed")
    fit = NlpRun(
        w=np.array(theta),
        objective=float(residual @ residual),
        constraints=np.zeros(0),
        lam_x=np.zeros(0),
        status=status,
        success=status in ("converged", "no_descent") and bool(np.all(np.isfinite(residual))),
        iterations=iterations,
        solve_time_s=time.perf_counter() - start - build,
        build_time_s=build,
        max_equality_violation=0.0,
    )
    youngs_scale = float(theta[0]) if fit_e else 1.0
    angles = theta[1 if fit_e else 0 :] if fit_r else np.zeros(3)
    return fit, youngs_scale, np.asarray(angles, dtype=float)
