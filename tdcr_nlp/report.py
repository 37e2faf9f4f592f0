"""Interactive HTML report of solved sequences (layer 5): ``result.html`` beside ``result.json``.

One self-contained page (plotly.js embedded, so it works offline): a 3D scene of the robot that
the user can turn and zoom, with equal axis scales, and a slider with one position per solved step (the rest
state first); "play" animates the sequence through the continuous loading path of every step (up to 12
accepted points of the runner's path per step, ``StepResult.loading_path``). Each frame draws backbone, disks
(engaged locks in red), rods (rods in a locked portion thick and red), tendons, the lock mechanisms (filled
when engaged) and, where the tip compliance was computed, the ellipsoid of tip displacements under a small
force in every direction; a table beside it lists the step's tensions, piece tensions, internal moments or rod
forces, stability and solver figures. A page can hold several sequences (:class:`ReportRun`, one after the
other on the slider, e.g. every configuration of a calibration, with its measured disks).

The figure is built as plain plotly JSON (dicts and numpy arrays, in the form plotly's own validation gives it:
tests/test_report.py checks that plotly leaves it unchanged) and written into the page the way plotly's
``to_html`` writes one (:func:`figure_page`), without importing plotly's Python package, which costs about half
a second per ``tdcr-nlp solve`` process (docs/benchmarks.md, "Start-up of tdcr-nlp solve"). :func:`runs_figure`
gives the same figure as a ``plotly.graph_objects.Figure`` for callers that want one.

The geometry is :func:`tdcr_nlp.scene_geometry.step_geometry` (the same data as the PNG figures); nothing is
re-solved."""

from __future__ import annotations

import base64
import json
import uuid
from dataclasses import dataclass, replace
from functools import lru_cache

import numpy as np

from tdcr_nlp.analysis.sequence import StepResult, step_problem
from tdcr_nlp.errors import OutputError
from tdcr_nlp.scene_geometry import ellipsoid_points, step_geometry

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


# The grid of make_subplots(rows=1, cols=2, column_widths=[0.62, 0.38], specs=[[scene, table]]) (plotly's default
# spacing), written out so that the page needs no plotly import; tests/test_report.py checks it against plotly.
SCENE_DOMAIN = {"x": [0.0, 0.558], "y": [0.0, 1.0]}
TABLE_DOMAIN = {"x": [0.658, 1.0], "y": [0.0, 1.0]}


def _table(rows: list[tuple[str, str]]) -> dict:
    """The table trace (plain plotly JSON) of (quantity, value) rows."""
    return {"type": "table", "columnwidth": [0.38, 0.62],
            "header": {"align": "left", "fill": {"color": "#dde4ee"}, "values": ["quantity", "value"]},
            "cells": {"align": "left", "height": 22, "values": [[r[0] for r in rows], [r[1] for r in rows]]}}


def _cube(points: np.ndarray) -> dict:
    """Scene axes with one common scale: equal ranges about the points' centre, shown as a cube."""
    points = points[np.all(np.isfinite(points), axis=1)]
    low, high = points.min(axis=0), points.max(axis=0)
    centre, half = 0.5 * (low + high), 0.5 * np.max(high - low) + 5.0
    axes = {f"{a}axis": {"range": [float(c - half), float(c + half)], "title": {"text": f"{a} [mm]"},
                         "autorange": False}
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


def sequence_figure(steps: list[StepResult], title: str, compliance: dict | None = None):
    """The report figure of one sequence (a ``plotly.graph_objects.Figure``): 3D scene plus table, one slider
    position per step.

    ``compliance`` is a ``compliance_record`` (its ``matrix`` [m/N, rad/N...] and ``step`` index): the
    ellipsoid and CMI are shown on that step.
    """
    return runs_figure([ReportRun("", steps, compliance)], title)


def runs_figure(runs: list[ReportRun], title: str):
    """:func:`runs_figure_dict` as a ``plotly.graph_objects.Figure`` (imports plotly; the pages do not need it)."""
    import plotly.graph_objects as go

    return go.Figure(runs_figure_dict(runs, title))


def runs_figure_dict(runs: list[ReportRun], title: str) -> dict:
    """The report figure of one or more sequences as plain plotly JSON ``{"data", "layout", "frames"}`` (numeric
    arrays as numpy arrays [mm]): 3D scene plus table, one animation frame and slider position per step (frames
    ``"<index>"``, or ``"<label>: <index>"`` when a run has a label), and before each step's frame the accepted
    points of its continuous loading path (``"<index>.<k>"``), which "play" runs through. The layout has no
    ``template``: :func:`figure_page` adds plotly's default one, as plotly does."""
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
                frames.append({"data": scene_traces(state) + [empty, table], "name": f"{prefix}{step.index}.{k}"})
            measured = _measured(run.measured_m, run.measured_text, shown) if step.index == last else empty
            traces = scene_traces(step, matrix)
            frames.append({"data": traces + [measured, table], "name": f"{prefix}{step.index}"})
            extents.append(_extent(traces))
            label = str(step.index) if step.index else "rest"
            slider_steps.append((frames[-1]["name"], f"{run.label} {label}" if run.label else label))
        if run.measured_m is not None and len(run.measured_m):
            extents.append(np.asarray(run.measured_m, dtype=float) * 1e3)
    opening = next(f for f in frames if f["name"] == slider_steps[-1][0])  # the page opens on the last step
    data = [dict(trace, scene="scene") for trace in opening["data"][:-1]]
    data.append(dict(opening["data"][-1], domain=TABLE_DOMAIN))
    animate = dict(mode="immediate", frame=dict(duration=0, redraw=True), transition=dict(duration=0))
    slider = dict(
        active=len(slider_steps) - 1, currentvalue=dict(prefix="step: "), pad=dict(t=20), x=0.08, len=0.92,
        steps=[dict(label=label, method="animate", args=[[name], animate]) for name, label in slider_steps],
    )
    play = dict(type="buttons", showactive=False, x=0.0, y=0.0, xanchor="left", yanchor="top", pad=dict(t=45),
                buttons=[dict(label="play", method="animate",
                              args=[None,
                                    dict(mode="immediate", frame=dict(duration=150, redraw=True), fromcurrent=True)])])
    layout = dict(
        scene=dict(domain=SCENE_DOMAIN, **_cube(np.vstack(extents))), title={"text": title}, height=720,
        sliders=[slider], updatemenus=[play], legend=dict(x=0.0, y=1.0), margin=dict(l=10, r=10, t=50, b=10),
        meta=dict(n_disks=int(runs[0].steps[0].robot.n_disks), steps=[name for name, _ in slider_steps]),
    )
    return {"data": data, "layout": layout, "frames": frames}


def _extent(traces: list[dict]) -> np.ndarray:
    """The points of a step's backbone and disk traces (3, as drawn): what the equal axis ranges must hold
    (``StepGeometry.points``, without computing the geometry again)."""
    chosen = [t for t in traces if t["name"] in ("backbone", "disks", "locked disks")]
    return np.vstack([np.column_stack([t["x"], t["y"], t["z"]]) for t in chosen])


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
    """The self-contained report page of one or more sequences (:func:`runs_figure_dict`) as HTML text (the
    inverse commands' pages, :mod:`tdcr_nlp.inverse_report`)."""
    return figure_page(runs_figure_dict(runs, title))


# ---------------------------------------------------------------- the page, as plotly.io.to_html writes one
_SHORT_TYPES = {"int8": "i1", "uint8": "u1", "int16": "i2", "uint16": "u2", "int32": "i4", "uint32": "u4",
                "float32": "f4", "float64": "f8"}
_UNSAFE = (("<", "\\u003c"), (">", "\\u003e"), ("/", "\\u002f"))


def _typed_array(value: np.ndarray):
    """A numpy array as plotly.js's typed-array spec ``{"dtype", "bdata"(, "shape")}`` (base64 of the raw
    values), as plotly's ``to_typed_array_spec`` gives it; an empty or non-numeric array as a list."""
    if value.size == 0:
        return []
    if value.dtype == np.int64:
        for narrow in (np.int8, np.int16, np.int32):
            info = np.iinfo(narrow)
            if info.min <= value.min() and value.max() <= info.max:
                value = value.astype(narrow)
                break
    if str(value.dtype) not in _SHORT_TYPES:
        return value.tolist()
    spec = {"dtype": _SHORT_TYPES[str(value.dtype)], "bdata": base64.b64encode(value.tobytes()).decode()}
    if value.ndim > 1:
        spec["shape"] = str(value.shape)[1:-1]
    return spec


def _json_value(value):
    if isinstance(value, np.ndarray):
        return _typed_array(value)
    if isinstance(value, np.generic):
        return value.item()
    raise OutputError(f"a report figure holds a {type(value).__name__}, which has no JSON form")


def to_json(value) -> str:
    """Compact JSON of plain plotly JSON with numpy arrays as typed arrays, with ``<``, ``>`` and ``/`` escaped
    (safe inside a ``<script>`` element), as plotly's ``to_json_plotly`` writes it."""
    text = json.dumps(value, default=_json_value, separators=(",", ":"))
    for unsafe, safe in _UNSAFE:
        text = text.replace(unsafe, safe)
    return text


@lru_cache(maxsize=1)
def _default_template() -> str:
    """plotly's default template ("plotly") as JSON text (what plotly puts in ``layout.template``)."""
    from tdcr_nlp.results_io import plotly_package_file

    return to_json(json.loads(plotly_package_file("package_data/templates/plotly.json")))


def figure_page(figure: dict) -> str:
    """A self-contained HTML page of a plain plotly JSON figure ``{"data", "layout"(, "frames")}``, as plotly's
    ``to_html(include_plotlyjs=True, full_html=True, auto_play=False)`` writes it (plotly.js embedded; the
    default template unless the layout has one)."""
    from tdcr_nlp.results_io import plotly_package_file

    layout = figure.get("layout", {})
    layout_json = to_json(layout)
    if "template" not in layout:
        layout_json = '{"template":' + _default_template() + ("," + layout_json[1:] if len(layout_json) > 2 else "}")
    div = str(uuid.uuid4())
    add_frames = ""
    if figure.get("frames"):
        add_frames = (".then(function(){\n                            Plotly.addFrames('" + div + "', "
                      + to_json(figure["frames"]) + ");\n                        })")
    height = layout.get("height", "100%")
    height = f"{height}px" if isinstance(height, (int, float)) else height
    script = (f'                if (document.getElementById("{div}")) {{                    Plotly.newPlot('
              f'                        "{div}",                        {to_json(figure.get("data", []))},'
              f'                        {layout_json},                        {{"responsive": true}}'
              f"                    ){add_frames}                }}")
    return ("<!doctype html>\n<html>\n<head>\n    <meta charset=\"utf-8\" />\n"
            "    <style>html, body {height: 100%;}</style>\n</head>\n<body>\n    "
            f'<div style="height:{height}; width:100%;">                '
            "        <script>window.PlotlyConfig = {MathJaxConfig: 'local'};</script>\n"
            f"        <script>{plotly_package_file('package_data/plotly.min.js')}</script>                "
            f'<div id="{div}" class="plotly-graph-div" style="height:100%; width:100%;"></div>'
            "            <script>                window.PLOTLYENV=window.PLOTLYENV || {};"
            f"                {script};            </script>        </div>\n</body>\n</html>")
