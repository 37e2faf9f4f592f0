"""Result files: ``result.json`` exactly as docs/scenario.md specifies, plus documented extra keys (layer 5).

This module (with the scenario and config loaders and the CLI) is where files are written: JSON, CSV, text,
figures (drawn by :mod:`tdcr_nlp.plotting`), HTML pages (built by :mod:`tdcr_nlp.report` and
:mod:`tdcr_nlp.study_report`) and the study checkpoint (:class:`CheckpointStore`); the analysis and drawing
modules only return data, figures and text. The build cache is :mod:`tdcr_nlp.solve.disk_cache`.

Contract keys per step: ``success``, ``locked``, ``disk_frames`` (n+1 4x4 frames, base first, metres),
``tip_position_m``, ``residual_norm``, ``iterations``, ``solve_time_s``; top-level ``name``, ``steps`` and,
when asked for, ``compliance`` (``matrix`` 6x6, ``cmi``). Extra keys carry their units in their names.
A step after a failed one is listed with ``solved: false`` and no frames. Files are written atomically.
"""

from __future__ import annotations

import importlib.util
import json
import os
import pickle
import sqlite3
import tempfile
from functools import lru_cache, singledispatch
from pathlib import Path
from typing import TYPE_CHECKING, Any

import casadi as ca
import numpy as np

from tdcr_nlp import __version__
from tdcr_nlp.analysis.compliance import compliance
from tdcr_nlp.analysis.executor import PieceOutput
from tdcr_nlp.analysis.model_selection import ModelChoice
from tdcr_nlp.analysis.sequence import SequenceResult, StepResult
from tdcr_nlp.errors import OutputError

if TYPE_CHECKING:  # imported on the first record of one (tdcr-nlp solve never needs them)
    from tdcr_nlp.analysis.inverse.calibration import CalibrationResult, ErrorStatistics
    from tdcr_nlp.analysis.inverse.driver import NlpRun
    from tdcr_nlp.analysis.inverse.placement import (LayoutCandidate, PlacementCandidate, PlacementResult,
                                                     TaskPlacementResult)
    from tdcr_nlp.analysis.inverse.planning import PlanAlternative, PlanResult
    from tdcr_nlp.analysis.inverse.same_shape import SameShapeResult

CHECKPOINT_FILE = "checkpoint.sqlite"


def _step_record(step: StepResult) -> dict[str, Any]:
    return {
        "success": bool(step.success),
        "solved": True,
        "label": step.label,
        "locked": [int(d) for d in step.locked],
        "disk_frames": step.disk_frames.tolist(),
        "tip_position_m": step.tip_position.tolist(),
        "residual_norm": float(step.residual_norm),
        "iterations": int(step.iterations),
        "solve_time_s": float(step.solve_time_s),
        "message": step.message,
        "method": step.method,
        "continuation_substeps": int(step.substeps),
        "snap_through_at": step.snap_through_at,
        "stable": bool(step.stability.stable),
        "min_stiffness_eigenvalue": float(step.stability.min_real_eigenvalue),
        "tensions_N": step.tensions.tolist(),
        "friction_direction": ["pull" if d > 0 else "release" for d in step.friction_direction],
        "curvatures_1_m": step.curvatures.tolist(),
        "locked_portions": [list(pq) for pq in step.portions],
        "internal_moments_Nm": step.internal_moments.tolist(),
        "locked_lengths_m": step.locked_lengths.tolist(),
        "rod_lengths_m": step.rod_lengths.tolist(),
        "rod_forces_N": step.rod_forces.tolist(),
        "rod_euler_load_N": float(step.rod_euler_load),
        "rod_compression_ratio": step.rod_compression_ratio.tolist(),
        "rod_buckling": bool(step.rod_buckling),
        "stability_decided_by": step.stability.decided_by,
        "tendon_piece_tensions_N": step.tendon_tensions.tolist(),
        **({"rod_piece_forces_N": step.rod_piece_forces.tolist()} if step.rod_piece_forces is not None else {}),
    }


def summary_line(step: StepResult) -> str:
    """One console line of a solved step: status, locks, tip [mm], residual, iterations, time, stability."""
    tip = step.tip_position * 1e3
    status = "ok    " if step.success else "FAILED"
    stable = "stable" if step.stability.stable else "UNSTABLE"
    return (
        f"step {step.index} {status} locked={list(step.locked)} tip=({tip[0]:7.2f}, {tip[1]:7.2f}, {tip[2]:7.2f}) mm "
        f"residual={step.residual_norm:.1e} iterations={step.iterations} time={step.solve_time_s * 1e3:.1f} ms "
        f"{stable} [{step.method}]"
    )


def settings_record(model, solver) -> dict:
    """result.json's ``settings`` of a scenario's model and solver options (the command adds what ran)."""
    return {
        "locking": model.locking,
        "rod_points": model.rod_points,
        "rod_length": model.rod_length,
        "balance": model.balance,
        "solver": {
            "method": solver.method,
            "tolerance": solver.tolerance,
            "max_iterations": solver.max_iterations,
            "fallback": list(solver.fallback),
        },
        "residual_norm_units": "dimensionless: moment rows / (E I_total / L), length rows / L",
    }


def compliance_record(step: StepResult, compiled: bool | str = False) -> dict:
    """``compliance`` entry of result.json: ``matrix``, ``cmi`` and diagnostics of ``step``'s tip compliance
    (``compiled``: evaluated as the runner evaluated the step, see :func:`tdcr_nlp.analysis.compliance.compliance`)."""
    result = compliance(step, compiled)
    return {
        "matrix": result.matrix.tolist(),
        "cmi": result.cmi,
        "singular_values_m_N": result.singular_values.tolist(),
        "jacobian_condition": result.jacobian_condition,
        "near_singular": result.near_singular,
        "step": int(step.index),
    }


def result_document(
    name: str,
    result: SequenceResult,
    requested_steps: list[tuple[int, ...]],
    settings: dict[str, Any],
    compliance: dict[str, Any] | None = None,
) -> dict[str, Any]:
    """The JSON document of a solved sequence.

    Parameters
    ----------
    name : scenario name
    result : the solved sequence
    requested_steps : engaged locks of every requested step (unsolved ones are listed as such)
    settings : model and solver settings, echoed under ``settings``
    compliance : ``{"matrix": 6x6 list, "cmi": float, ...}`` or None
    """
    steps = [_step_record(s) for s in result.steps]
    for index in range(len(result.steps), len(requested_steps)):
        steps.append(
            {
                "success": False,
                "solved": False,
                "locked": [int(d) for d in requested_steps[index]],
                "disk_frames": None,
                "tip_position_m": None,
                "residual_norm": None,
                "iterations": 0,
                "solve_time_s": 0.0,
                "message": "not solved: an earlier step failed",
            }
        )
    if not result.rest.success and not result.steps:
        steps = [dict(s, message="not solved: the rest state failed") for s in steps]
    document: dict[str, Any] = {
        "name": name,
        "success": bool(result.success and len(result.steps) == len(requested_steps)),
        "steps": steps,
        "rest_state": _step_record(result.rest),
        "build_time_s": float(result.build_time_s),
        "settings": settings,
        "versions": {"tdcr_nlp": __version__, "casadi": ca.__version__,  # type: ignore[attr-defined]
                     "numpy": np.__version__},
    }
    if compliance is not None:
        document["compliance"] = compliance
    return document


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def _write_atomically(path: str | os.PathLike, suffix: str, fill, binary: bool = False) -> Path:
    """Write ``path`` through a temporary file in its folder and a rename: a reader sees the old file or the
    new one, never half of one; the temporary file is removed when anything fails. The file gets the usual
    permissions (``0666`` less the umask), not ``mkstemp``'s ``0600``."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=".tmp_", suffix=suffix)
    try:
        with (os.fdopen(fd, "wb") if binary else os.fdopen(fd, "w", newline="", encoding="utf-8")) as handle:
            fill(handle)
        os.chmod(tmp, 0o666 & ~_umask())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return path


def write_json(path: str | os.PathLike, document: dict[str, Any]) -> Path:
    """Write ``document`` to ``path`` atomically (temporary file, then rename)."""

    def fill(handle) -> None:
        json.dump(document, handle, indent=1, allow_nan=True)
        handle.write("\n")

    return _write_atomically(path, ".json", fill)


def write_csv(path: str | os.PathLike, rows: list[dict[str, Any]]) -> Path:
    """Write tidy rows (one dict per run) as CSV, atomically; the columns are the union of the rows' keys in
    first-seen order, and a row without a column leaves it empty."""
    import csv

    def fill(handle) -> None:
        if rows:
            columns = list(dict.fromkeys(key for row in rows for key in row))
            writer = csv.DictWriter(handle, fieldnames=columns)
            writer.writeheader()
            writer.writerows(rows)

    return _write_atomically(path, ".csv", fill)


def write_text(path: str | os.PathLike, text: str) -> Path:
    """Write ``text`` (UTF-8) to ``path`` atomically."""
    return _write_atomically(path, Path(path).suffix, lambda handle: handle.write(text))


def save_figure(path: str | os.PathLike, figure, twin=None) -> Path:
    """Write a matplotlib ``figure`` (format from the suffix, at the figure's own dpi) to ``path`` atomically;
    an interactive ``twin`` (plotly figure) goes beside it with the suffix ``.html``."""
    path = Path(path)
    _write_atomically(path, path.suffix, lambda handle: figure.savefig(handle, format=path.suffix[1:], dpi="figure"),
                      binary=True)
    if twin is not None:
        write_page(path.with_suffix(".html"), twin)
    return path


def write_bytes(path: str | os.PathLike, data: bytes) -> Path:
    """Write ``data`` to ``path`` atomically."""
    return _write_atomically(path, Path(path).suffix, lambda handle: handle.write(data), binary=True)


def write_page(path: str | os.PathLike, page) -> Path:
    """Write a self-contained HTML page: ``page`` is HTML text or a plotly figure (its JavaScript embedded, so
    the page works offline)."""
    if not isinstance(page, str):
        page = page.to_html(include_plotlyjs=True, full_html=True)
    return write_text(path, page)


@lru_cache(maxsize=4)
def plotly_package_file(relative: str) -> str:
    """A text file of the installed plotly package (``package_data/plotly.min.js``, its templates), found without
    importing plotly (:func:`tdcr_nlp.report.figure_page` embeds plotly.js the way plotly's ``to_html`` does)."""
    spec = importlib.util.find_spec("plotly")
    if spec is None or not spec.submodule_search_locations:
        raise ModuleNotFoundError("the HTML pages need the plotly package (its plotly.js): pip install plotly")
    return (Path(next(iter(spec.submodule_search_locations))) / relative).read_text(encoding="utf-8")


def write_result_html(path: str | os.PathLike, title: str, steps: list[StepResult],
                      compliance: dict | None = None) -> Path:
    """Write ``result.html``, the interactive report of a solved sequence (:func:`tdcr_nlp.report.result_page`)."""
    from tdcr_nlp.report import result_page

    return write_text(path, result_page(title, steps, compliance))


def check_output_dir(out: str | os.PathLike, files: tuple[str, ...] = ()) -> Path:
    """``out`` as a Path when results can be written there, else OutputError saying why (nothing is created).

    ``files``: names the command will write inside ``out`` (each must not be a folder).
    """
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise OutputError(f"--out {out}: expected a folder (or a path to create); found an existing file")
    if out.is_dir():
        for name in files:
            if (out / name).is_dir():
                raise OutputError(f"--out {out}: cannot write {out / name}: it is a folder")
        probe_in = out
    else:
        probe_in = out.parent
        while not probe_in.exists() and probe_in != probe_in.parent:
            probe_in = probe_in.parent
        if not probe_in.is_dir():
            raise OutputError(f"--out {out}: cannot create it: {probe_in} is a file, not a folder")
    try:
        fd, probe = tempfile.mkstemp(dir=probe_in, prefix=".tdcr_nlp_probe_")
        os.close(fd)
        os.unlink(probe)
    except OSError as error:
        raise OutputError(f"--out {out}: cannot write in {probe_in} ({error.strerror or error})") from None
    return out


# ------------------------------------------------------------------------------- records of other results
@singledispatch
def to_record(result) -> dict[str, Any]:
    """The JSON-ready record (SI units in the key names) of a result of the analysis layer: a model choice or
    an inverse problem's result (same shape, plan, lock placement, calibration) and their parts."""
    if not _INVERSE_RECORDS[0]:  # the inverse results' records are registered on first use
        _register_inverse_records()
        return to_record(result)
    raise OutputError(f"no result record for {type(result).__name__}")


_INVERSE_RECORDS = [False]


def _register_inverse_records() -> None:
    """Register the records of the inverse problems' results (their modules are imported only here: importing
    them costs a ``tdcr-nlp solve`` process about 30 ms, docs/benchmarks.md)."""
    from tdcr_nlp.analysis.inverse.calibration import CalibrationResult, ErrorStatistics
    from tdcr_nlp.analysis.inverse.driver import NlpRun
    from tdcr_nlp.analysis.inverse.placement import (LayoutCandidate, PlacementCandidate, PlacementResult,
                                                     TaskPlacementResult)
    from tdcr_nlp.analysis.inverse.planning import PlanAlternative, PlanResult
    from tdcr_nlp.analysis.inverse.same_shape import SameShapeResult

    _INVERSE_RECORDS[0] = True
    for kind, record in ((NlpRun, _nlp_run_record), (SameShapeResult, _same_shape_result_record),
                         (PlanAlternative, _plan_alternative_record), (PlanResult, _plan_result_record),
                         (PlacementCandidate, _placement_candidate_record),
                         (PlacementResult, _placement_result_record), (LayoutCandidate, _layout_candidate_record),
                         (TaskPlacementResult, _task_placement_result_record),
                         (ErrorStatistics, _error_statistics_record), (CalibrationResult, _calibration_result_record)):
        to_record.register(kind, record)


@to_record.register
def _(choice: ModelChoice) -> dict[str, Any]:
    o = choice.options
    return {
        "locking": o.locking,
        "rod_points": o.rod_points,
        "rod_length": o.rod_length,
        "planar": o.planar,
        "gravity_terms": o.gravity_terms,
        "wrench_terms": o.wrench_terms,
        "arcs_per_subsegment": o.arcs_per_subsegment,
        "constant_curvature": o.constant_curvature,
        "balance": o.balance,
        "reasons": list(choice.reasons),
    }


def _nlp_run_record(run: NlpRun) -> dict[str, Any]:
    return {
        "status": run.status,
        "success": run.success,
        "iterations": run.iterations,
        "objective": run.objective,
        "solve_time_s": run.solve_time_s,
        "build_time_s": run.build_time_s,
        "max_equality_violation": run.max_equality_violation,
    }


def _same_shape_result_record(result: SameShapeResult) -> dict[str, Any]:
    return {
        "success": result.success,
        "message": result.message,
        "layouts": [list(layout) for layout in result.layouts],
        "tensions_N": result.tensions.tolist(),
        "initial_max_disk_error_m": result.initial_max_disk_error_m,
        "nlp_max_disk_error_m": result.nlp_max_disk_error_m,
        "nlp_rms_disk_error_m": result.nlp_rms_disk_error_m,
        "verified_max_disk_error_m": result.verified_max_disk_error_m,
        "verified_rms_disk_error_m": result.verified_rms_disk_error_m,
        "branch_gap_m": result.branch_gap_m,
        "cmi_m_N": result.cmi,
        "nlp_cmi_m_N": result.nlp_cmi,
        "cmi_objective": result.cmi_objective,
        "shape_tolerance_m": result.shape_tolerance,
        "disk_positions_m": result.disk_positions.tolist(),
        "mirrored": result.mirrored,
        "phases": [to_record(phase) for phase in result.phases],
        "build_time_s": result.build_time_s,
        "solve_time_s": result.solve_time_s,
    }


def _plan_alternative_record(alternative: PlanAlternative) -> dict[str, Any]:
    return {
        "rank": alternative.rank,
        "order": list(alternative.order),
        "layouts": [list(layout) for layout in alternative.layouts],
        "tensions_N": alternative.tensions.tolist(),
        "feasible": alternative.feasible,
        "tip_error_m": alternative.tip_error_m,
        "direction_error_rad": alternative.direction_error_rad,
        "shape_error_m": alternative.shape_error_m,
        "cmi_m_N": alternative.cmi,
        "effort": alternative.effort,
        "score": alternative.score,
        "message": alternative.message,
        "phases": [to_record(phase) for phase in alternative.phases],
    }


def _plan_result_record(plan: PlanResult) -> dict[str, Any]:
    return {
        "success": plan.success,
        "message": plan.message,
        "stiffness": plan.stiffness,
        "alternatives": [to_record(a) for a in plan.alternatives],
        "build_time_s": plan.build_time_s,
        "solve_time_s": plan.solve_time_s,
    }


def _placement_candidate_record(candidate: PlacementCandidate) -> dict[str, Any]:
    return {
        "shape": candidate.shape,
        "configuration": candidate.configuration,
        "disks": list(candidate.disks),
        "cmi_m_N": candidate.cmi,
        "success": candidate.success,
        "tip_position_m": candidate.tip_position.tolist(),
    }


def _placement_result_record(result: PlacementResult) -> dict[str, Any]:
    return {
        "success": result.success,
        "objective": result.objective,
        "n_locks": result.n_locks,
        "method": result.method,
        "optima": [to_record(c) for c in result.optima.values()],
        "candidates": [to_record(c) for c in result.candidates],
        "solve_time_s": result.solve_time_s,
    }


def _layout_candidate_record(candidate: LayoutCandidate) -> dict[str, Any]:
    entry = candidate.row()
    entry.update(order=list(candidate.order), placed=list(candidate.placed), tensions_N=candidate.tensions.tolist(),
                 direction_error_rad=candidate.direction_error_rad,
                 disk_positions_m=None if candidate.disk_positions is None else candidate.disk_positions.tolist())
    entry.pop("direction_error_deg")
    return entry


def _task_placement_result_record(result: TaskPlacementResult) -> dict[str, Any]:
    return {"success": result.success, "measure": result.measure, "objective": result.objective,
            "n_locks": result.n_locks, "feasible_layouts": sum(c.feasible for c in result.layouts),
            "layouts": [to_record(c) for c in result.layouts], "solve_time_s": result.solve_time_s}


def _error_statistics_record(statistics: ErrorStatistics) -> dict[str, Any]:
    return dict(statistics.__dict__)


def _calibration_result_record(result: CalibrationResult) -> dict[str, Any]:
    return {
        "success": result.success,
        "message": result.message,
        "youngs_modulus_Pa": result.youngs_modulus,
        "angles_rad": result.angles.tolist(),
        "angles_deg": np.degrees(result.angles).tolist(),
        "rotation": result.rotation.tolist(),
        "initial_youngs_modulus_Pa": result.initial_youngs_modulus,
        "initial_angles_rad": None if result.initial_angles is None else np.asarray(result.initial_angles).tolist(),
        "train_ids": list(result.train_ids),
        "test_ids": list(result.test_ids),
        "train_rms_m": result.train_rms_m,
        "test_rms_m": result.test_rms_m,
        "statistics": [to_record(s) for s in result.statistics],
        "per_configuration": result.per_configuration,
        "fit": None if result.fit is None else to_record(result.fit),
        "build_time_s": result.build_time_s,
        "solve_time_s": result.solve_time_s,
    }


# ------------------------------------------------------------------------------------ study checkpoints
def checkpoint_problems(out: str | os.PathLike, print_: str) -> list[str]:
    """Why ``OUT/checkpoint.sqlite`` cannot resume the work with fingerprint ``print_`` (empty: it can)."""
    path = Path(out) / CHECKPOINT_FILE
    if not path.exists():
        return [f"--resume: expected a checkpoint {path} of an earlier run; found none"]
    try:
        with sqlite3.connect(path) as connection:
            found = connection.execute("SELECT value FROM meta WHERE key = 'fingerprint'").fetchone()
    except sqlite3.Error as error:
        return [f"--resume: expected an SQLite checkpoint at {path}; found an unreadable file ({error})"]
    if found is None or found[0] != print_:
        return [f"--resume: expected a checkpoint of this configuration in {path}; found one of another "
                "configuration (different pieces or settings)"]
    return []


class CheckpointStore:
    """The SQLite store of one run's finished pieces, ``OUT/checkpoint.sqlite`` (:mod:`tdcr_nlp.checkpoint`):
    table ``meta`` (the work's fingerprint, the piece count), table ``pieces`` (index, pickled output), one
    committed transaction per stored piece. ``resume=False`` starts a new file; ``out`` is created."""

    def __init__(self, out: Path, print_: str, total: int, resume: bool):
        out.mkdir(parents=True, exist_ok=True)
        self.path = out / CHECKPOINT_FILE
        if not resume and self.path.exists():
            self.path.unlink()
        self.connection = sqlite3.connect(self.path)
        with self.connection:
            self.connection.execute("CREATE TABLE IF NOT EXISTS meta (key TEXT PRIMARY KEY, value TEXT)")
            self.connection.execute("CREATE TABLE IF NOT EXISTS pieces (piece INTEGER PRIMARY KEY, output BLOB)")
            self.connection.execute("INSERT OR REPLACE INTO meta VALUES ('fingerprint', ?)", (print_,))
            self.connection.execute("INSERT OR REPLACE INTO meta VALUES ('total', ?)", (str(total),))

    def finished(self) -> dict[int, PieceOutput]:
        """Every stored piece output by index."""
        return {index: pickle.loads(blob)
                for index, blob in self.connection.execute("SELECT piece, output FROM pieces")}

    def store(self, index: int, output: PieceOutput) -> None:
        """Keep one finished piece (its own committed transaction)."""
        with self.connection:
            self.connection.execute("INSERT OR REPLACE INTO pieces VALUES (?, ?)",
                                    (index, pickle.dumps(output, protocol=4)))

    def close(self) -> None:
        """Close the store."""
        self.connection.close()
