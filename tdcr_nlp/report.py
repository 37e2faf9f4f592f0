"""Interactive HTML report of solved sequences (layer 5): ``result.html`` beside ``result.json``.

One self-contained page (plotly, its JavaScript embedded, so it works offline): a 3D scene of the robot that
the user can turn and zoom, with equal axis scales, and a slider with one position per solved step (the rest
state first); "play" animates the sequence through the continuous loading path of every step (up to 12
accepted points of the runner's path per step, ``StepResult.loading_path``). Each frame draws backbone, disks
(engaged locks in red), rods (rods in a locked portion thick and red), tendons, the lock mechanisms (filled
when engaged) and, where the tip compliance was computed, the ellipsoid of tip displacements under a small
force in every direction; a table beside it lists the step's tensions, piece tensions, internal moments or rod
forces, stability and solver figures. A page can hold several sequences (:class:`ReportRun`, one after the
other on the slider, e.g. every configuration of a calibration, with its measured disks).

The geometry is :func:`tdcr_nlp.plotting.step_geometry` (the same data as the PNG figures); nothing is re-solved."""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np
import plotly.graph_objects as go
from plotly.subplots import make_subplots

from tdcr_nlp.analysis.sequence import StepResult, step_problem
from tdcr_nlp.plotting import ellipsoid_points, step_geometry

ELLIPSOID_FORCE_N = 0.01
TRACE_NAMES = (
    "backbone", "rods", "locked rods", "disks", "locked disks", "tendons",
    "lock mechanisms (free)", "lock mechanisms (engaged)", "tip", "compliance ellipsoid",
)


def _polylines(curves) -> np.ndarray:
    """Curves (each (k, 3)) joined into one (sum k + count, 3) array with NaN rows between them."""
    pieces = []
    for curve in curves:
        pieces.extend([np.asarray(curve, dtype=float), np.full((1, 3), np.nan)])
    return np.vstack(pieces) if pieces else np.zeros((0, 3))


def _line(points: np.ndarray, name: str, colour: str, width: float, dash: str = "solid") -> dict:
    points = np.asarray(points, dtype=float).reshape(-1, 3)
    return dict(type="scatter3d", x=points[:, 0], y=points[:, 1], z=points[:, 2], mode="lines", name=name,
                line=dict(color=colour, width=width, dash=dash), hoverinfo="skip", connectgaps=False)


def _markers(points: np.ndarray, name: str, colour: str, symbol: str, *, size: float, text: list[str]) -> dict:
    points = np.asarray(points, dtype=float).reshape(-1, 3)
    return dict(type="scatter3d", x=points[:, 0], y=points[:, 1], z=points[:, 2], mode="markers", name=name,
                text=text, marker=dict(color=colour, symbol=symbol, size=size, line=dict(color="black", width=1)),
                hovertemplate="%{text}<br>(%{x:.2f}, %{y:.2f}, %{z:.2f}) mm<extra></extra>")


def rod_pieces(rods: np.ndarray, locked: np.ndarray, want_locked: bool) -> np.ndarray:
    """The rods' points on curve pieces whose locked flag equals ``want_locked``, NaN elsewhere and between
    runs: shape (p, 3), ready for one line trace."""
    wanted = np.asarray(locked, dtype=bool) == want_locked
    if not wanted.any() or not len(rods):
        return np.zeros((0, 3))
    on_run = np.zeros(len(wanted) + 1, dtype=bool)
    on_run[:-1] |= wanted
    on_run[1:] |= wanted
    cuts = np.flatnonzero(~wanted) + 1  # break the line inside every piece that is not wanted
    lines = []
    for rod in rods:
        points = np.where(on_run[:, None], rod, np.nan)
        lines.append(np.insert(points, cuts, np.nan, axis=0))
        lines.append(np.full((1, 3), np.nan))
    return np.vstack(lines)


def scene_traces(step: StepResult, compliance_matrix: np.ndarray | None = None) -> list[dict]:
    """The 3D traces (plotly ``scatter3d`` dicts, mm) of one step, always ``len(TRACE_NAMES)`` of them in that
    order. Plain dicts: the explorer sends them as they are, without plotly's (slow) validation."""
    geometry = step_geometry(step)
    locked = set(geometry.locked_disks)
    free_rings = [ring for j, ring in enumerate(geometry.disk_rings) if j not in locked]
    locked_rings = [ring for j, ring in enumerate(geometry.disk_rings) if j in locked]
    centres = step.disk_positions * 1e3
    free_locks = [d for d in geometry.lock_disks if d not in locked]
    engaged = [d for d in geometry.lock_disks if d in locked]
    ellipsoid = np.zeros((0, 3))
    if compliance_matrix is not None:
        grid = ellipsoid_points(geometry.tip, np.asarray(compliance_matrix)[:3, :3], ELLIPSOID_FORCE_N)
        ellipsoid = _polylines(list(grid) + list(grid.transpose(1, 0, 2)))
    backbone = _line(geometry.backbone, "backbone", "#1f77b4", 6)
    backbone.pop("hoverinfo")
    backbone["hovertemplate"] = "backbone (%{x:.2f}, %{y:.2f}, %{z:.2f}) mm<extra></extra>"
    return [
        backbone,
        _line(rod_pieces(geometry.rods, geometry.rod_locked, False), "rods", "seagreen", 2),
        _line(rod_pieces(geometry.rods, geometry.rod_locked, True), "locked rods", "crimson", 5),
        _line(_polylines(free_rings), "disks", "#777777", 2),
        _line(_polylines(locked_rings), "locked disks", "crimson", 5),
        _line(_polylines(geometry.tendon_holes), "tendons", "#222222", 2, dash="dash"),
        _markers(centres[free_locks], "lock mechanisms (free)", "black", "circle-open", size=8,
                 text=[f"lock disk {d}: free" for d in free_locks]),
        _markers(centres[engaged], "lock mechanisms (engaged)", "crimson", "diamond", size=6,
                 text=[f"lock disk {d}: engaged" for d in engaged]),
        _markers(geometry.tip[None, :], "tip", "gold", "circle", size=5, text=["tip"]),
        _line(ellipsoid, f"compliance ellipsoid ({ELLIPSOID_FORCE_N * 1e3:.0f} mN)", "darkorange", 1.5),
    ]


def _numbers(values, digits: int = 4) -> str:
    return ", ".join(f"{v:.{digits}g}" for v in np.ravel(values)) if np.size(values) else "-"


def step_table_rows(step: StepResult, cmi: float | None = None) -> list[tuple[str, str]]:
    """(quantity, value) rows describing one step for the report table (units in the names)."""
    tip = step.tip_position * 1e3
    status = "converged" if step.success else f"NOT CONVERGED: {step.message}"
    rows = [
        ("step", f"{step.index} {step.label}".strip()),
        ("engaged locks", str(list(step.locked)) if step.locked else "none"),
        ("status", status),
        ("tip [mm]", f"({tip[0]:.2f}, {tip[1]:.2f}, {tip[2]:.2f})"),
        ("stability",
         f"{'stable' if step.stability.stable else 'UNSTABLE'} (min. eigenvalue "
         f"{step.stability.min_real_eigenvalue:.3g})"),
        ("tensions [N]", _numbers(step.tensions)),
    ]
    pieces = np.asarray(step.tendon_tensions)
    if pieces.size and np.ptp(pieces, axis=1).max() > 1e-12 * max(1.0, np.abs(pieces).max()):
        for k, row in enumerate(pieces):
            rows.append((f"tendon {k + 1} piece tensions [N], base to tip", _numbers(row, 3)))
    else:
        rows.append(("piece tensions", "equal to the actuator tensions (no friction)"))
    for i, portion in enumerate(step.portions):
        if step.internal_moments.size:
            rows.append((f"internal moment, portion {portion} [N mm]", _numbers(step.internal_moments[i] * 1e3)))
        if np.abs(step.rod_forces).max(initial=0.0) > 0:
            rows.append((f"rod forces, portion {portion} [N], tension positive", _numbers(step.rod_forces[i])))
            ratio = step.rod_compression_ratio[i]
            rows.append((f"rod compression / Euler load ({step.rod_euler_load:.3g} N), portion {portion}",
                         _numbers(ratio, 3) + ("  BUCKLED" if np.any(ratio > 1.0) else "")))
    if cmi is not None:
        rows.append(("tip compliance CMI [m/N]",
                     f"{cmi:.4g} (ellipsoid: tip displacement under {ELLIPSOID_FORCE_N * 1e3:.0f} mN)"))
    rows += [
        ("solver", f"{step.method}, {step.iterations} iterations, residual {step.residual_norm:.1e}"),
        ("solve time", f"{step.solve_time_s * 1e3:.1f} ms, {step.substeps} continuation substeps"),
    ]
    if step.snap_through_at is not None:
        rows.append(("snap-through", f"at {step.snap_through_at:.3f} of the step"))
    return rows


def _table(rows: list[tuple[str, str]]) -> go.Table:
    return go.Table(
        columnwidth=[0.38, 0.62],
        header=dict(values=["quantity", "value"], align="left", fill_color="#dde4ee"),
        cells=dict(values=[[r[0] for r in rows], [r[1] for r in rows]], align="left", height=22),
    )


def _cube(points: np.ndarray) -> dict:
    """Scene axes with one common scale: equal ranges about the points' centre, shown as a cube."""
    points = points[np.all(np.isfinite(points), axis=1)]
    low, high = points.min(axis=0), points.max(axis=0)
    centre, half = 0.5 * (low + high), 0.5 * np.max(high - low) + 5.0
    axes = {f"{a}axis": dict(range=[c - half, c + half], title=f"{a} [mm]", autorange=False)
            for a, c in zip("xyz", centre, strict=True)}
    return dict(aspectmode="cube", **axes)


@dataclass(frozen=True)
class ReportRun:
    """One solved sequence on a report page.

    Attributes
    ----------
    label : str
        Names the sequence on the slider and in the table ("" on a page with one sequence).
    steps : list of StepResult
        The rest state first, then every step.
    compliance : dict, optional
        A ``compliance_record`` (its ``matrix`` and ``step`` index): the ellipsoid and CMI on that step.
    measured_m : ndarray (k, 3), optional
        Measured disk positions [m] in the robot's base frame, drawn on the last step.
    measured_text : tuple of str
        Hover text of each measured point.
    notes : tuple of (str, str)
        Extra (quantity, value) rows of every step's table.
    """

    label: str
    steps: list
    compliance: dict | None = None
    measured_m: np.ndarray | None = None
    measured_text: tuple = ()
    notes: tuple = ()


def _measured(points_m: np.ndarray | None, text, shown: bool) -> dict:
    """The measured-disks trace (empty without points; in the legend only on pages that have measurements)."""
    points = np.zeros((0, 3)) if points_m is None else np.asarray(points_m, dtype=float) * 1e3
    trace = _markers(points, "measured disks", "magenta", "x", size=4, text=list(text) or ["measured"] * len(points))
    return dict(trace, showlegend=shown)


def sequence_figure(steps: list[StepResult], title: str, compliance: dict | None = None) -> go.Figure:
    """The report figure of one sequence: 3D scene plus table, one slider position per step.

    ``compliance`` is a ``compliance_record`` (its ``matrix`` [m/N, rad/N...] and ``step`` index): the
    ellipsoid and CMI are shown on that step.
    """
    return runs_figure([ReportRun("", steps, compliance)], title)


def runs_figure(runs: list[ReportRun], title: str) -> go.Figure:
    """The report figure of one or more sequences: 3D scene plus table, one animation frame and slider
    position per step (frames ``"<index>"``, or ``"<label>: <index>"`` when a run has a label), and before
    each step's frame the accepted points of its continuous loading path (``"<index>.<k>"``), which "play"
    runs through."""
    frames, extents, slider_steps = [], [], []
    shown = any(run.measured_m is not None for run in runs)
    empty = _measured(None, (), shown)
    for run in runs:
        prefix = f"{run.label}: " if run.label else ""
        last = run.steps[-1].index
        for step in run.steps:
            matrix = cmi = None
            if run.compliance is not None and int(run.compliance["step"]) == step.index:
                matrix, cmi = np.asarray(run.compliance["matrix"]), float(run.compliance["cmi"])
            rows = step_table_rows(step, cmi)
            if run.label:
                rows.insert(1, ("sequence", run.label))
            table = _table(rows + list(run.notes))
            for k, state in enumerate(path_states(step)[:-1]):  # the continuous loading path, for "play"
                frames.append(go.Frame(name=f"{prefix}{step.index}.{k}", data=scene_traces(state) + [empty, table]))
            measured = _measured(run.measured_m, run.measured_text, shown) if step.index == last else empty
            frames.append(go.Frame(name=f"{prefix}{step.index}", data=scene_traces(step, matrix) + [measured, table]))
            extents.append(step_geometry(step).points)
            label = str(step.index) if step.index else "rest"
            slider_steps.append((frames[-1].name, f"{run.label} {label}" if run.label else label))
        if run.measured_m is not None and len(run.measured_m):
            extents.append(np.asarray(run.measured_m, dtype=float) * 1e3)
    figure = make_subplots(rows=1, cols=2, column_widths=[0.62, 0.38], specs=[[{"type": "scene"}, {"type": "table"}]])
    opening = next(f for f in frames if f.name == slider_steps[-1][0])  # the page opens on the last step
    for trace in opening.data[:-1]:
        figure.add_trace(trace, row=1, col=1)
    figure.add_trace(opening.data[-1], row=1, col=2)
    figure.frames = frames
    animate = dict(mode="immediate", frame=dict(duration=0, redraw=True), transition=dict(duration=0))
    slider = dict(
        active=len(slider_steps) - 1, currentvalue=dict(prefix="step: "), pad=dict(t=20), x=0.08, len=0.92,
        steps=[dict(label=label, method="animate", args=[[name], animate]) for name, label in slider_steps],
    )
    play = dict(type="buttons", showactive=False, x=0.0, y=0.0, xanchor="left", yanchor="top", pad=dict(t=45),
                buttons=[dict(label="play", method="animate",
                              args=[None,
                                    dict(mode="immediate", frame=dict(duration=150, redraw=True), fromcurrent=True)])])
    figure.update_layout(
        title=title, height=720, sliders=[slider], updatemenus=[play], scene=_cube(np.vstack(extents)),
        legend=dict(x=0.0, y=1.0), margin=dict(l=10, r=10, t=50, b=10),
        meta=dict(n_disks=int(runs[0].steps[0].robot.n_disks), steps=[name for name, _ in slider_steps]),
    )
    return figure


def path_states(step: StepResult, most: int = 12) -> list[StepResult]:
    """The step at (at most ``most``, evenly picked) accepted points of its continuous loading path, drawn as
    steps of their own (frames from the model's ``disk_frames``, nothing re-solved); the step itself last."""
    path = list(step.loading_path)
    if len(path) <= 1:
        return [step]
    picks = np.unique(np.linspace(0, len(path) - 1, min(most, len(path))).round().astype(int))
    problem = step_problem(step)
    states = []
    for k in picks[:-1]:
        x = np.asarray(path[k])
        states.append(replace(step, x=x, disk_frames=problem.frames(x)))
    return states + [step]


def result_page(title: str, steps: list[StepResult], compliance: dict | None = None) -> str:
    """The self-contained report page of one sequence as HTML text (plotly's JavaScript embedded: works offline);
    :func:`tdcr_nlp.results_io.write_result_html` writes it."""
    return runs_page(title, [ReportRun("", steps, compliance)])


def runs_page(title: str, runs: list[ReportRun]) -> str:
    """The self-contained report page of one or more sequences (:func:`runs_figure`) as HTML text (the inverse
    commands' pages, :mod:`tdcr_nlp.inverse_report`)."""
    return runs_figure(runs, title).to_html(include_plotlyjs=True, full_html=True, auto_play=False)
