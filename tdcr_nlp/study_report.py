"""Interactive twins of the study figures (layer 5): one self-contained HTML page per study PNG, with hover values.

Same rows as :mod:`tdcr_nlp.plotting`'s PNGs (the Fig. 7 curves, the speed-accuracy chart, the robustness
map; the same-shape pairs as :mod:`tdcr_nlp.report` pages); plotly's JavaScript is embedded so the pages work
offline. ``*_figure`` builds the figure (``plotly.graph_objects``, imported there) and ``same_shape_page`` the
page (plain plotly JSON, :func:`tdcr_nlp.report.runs_page`, without importing plotly's package);
:func:`tdcr_nlp.results_io.write_page` writes them.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    import plotly.graph_objects as go

CONFIGURATIONS = {1: ("#1f77b4", "proximal locked (configuration 1)"),
                  2: ("#d62728", "distal locked (configuration 2)")}


def lock_position_figure(rows: list[dict], paper_unlocked_cmi: float) -> go.Figure:
    """Fig. 7: CMI against the middle lock disk ``d``, C- and S-shape panels, one curve per configuration and
    locking formulation; hover gives d, CMI and the run."""
    import plotly.graph_objects as go
    from plotly.subplots import make_subplots

    figure = make_subplots(rows=1, cols=2, subplot_titles=("(a) C-shape", "(b) S-shape"))
    for column, shape in enumerate(("C", "S"), start=1):
        for locking in sorted({r["locking"] for r in rows}):
            for configuration, (colour, name) in CONFIGURATIONS.items():
                sel = sorted((r for r in rows if r["locking"] == locking and r["shape"] == shape
                              and r["configuration"] == configuration), key=lambda r: r["d"])
                if not sel:
                    continue
                figure.add_trace(go.Scatter(
                    x=[r["d"] for r in sel], y=[r["cmi_m_N"] for r in sel], mode="lines+markers",
                    name=f"{name}, {locking}", legendgroup=f"{configuration}{locking}", showlegend=column == 1,
                    line=dict(color=colour, dash="solid" if locking == "internal_moment" else "dash"),
                    marker=dict(symbol="circle" if locking == "internal_moment" else "square", size=6),
                    customdata=[[r["locking"], r["configuration"], bool(r["success"])] for r in sel],
                    hovertemplate=(f"{shape}-shape, d = %{{x}}<br>CMI %{{y:.4g}} m/N<br>%{{customdata[0]}}, "
                                   "configuration %{customdata[1]}, converged %{customdata[2]}<extra></extra>"),
                ), row=1, col=column)
        unlocked = [r["cmi_m_N"] for r in rows if r["configuration"] == 0]
        if unlocked:
            figure.add_hline(y=unlocked[0], line=dict(color="#555", dash="dot"), row=1, col=column,
                             annotation_text=f"unlocked C-shape (ours) {unlocked[0]:.4g}")
        figure.add_hline(y=paper_unlocked_cmi, line=dict(color="#999", dash="dashdot"), row=1, col=column,
                         annotation_text=f"unlocked C-shape (paper) {paper_unlocked_cmi}",
                         annotation_position="bottom right")
        figure.update_xaxes(title_text="index d of the middle lock disk", row=1, col=column)
        figure.update_yaxes(title_text="CMI [m/N]", row=1, col=column)
    figure.update_layout(title="CMI against lock position (seed Fig. 7)", height=560, hovermode="closest")
    return figure


def speed_accuracy_figure(rows: list[dict], reference: str, floor: float, front: list[int],
                          summary: list[tuple[float, float, str, str]]) -> go.Figure:
    """Time per step against disk-position error: every scene's point (small) and each model/solver's median
    over scenes (large), the Pareto front of the medians; hover gives model, solver, scene and both values."""
    import plotly.graph_objects as go

    figure = go.Figure()
    good = [r for r in rows if r["success"] and np.isfinite(r["max_disk_error_m"])]
    for index, (t, e, model, solver) in enumerate(summary):
        colour = "#d62728" if model.startswith("Cosserat") else f"hsl({(index * 47) % 360}, 65%, 45%)"
        sel = [r for r in good if r["model"] == model and r["solver"] == solver]
        figure.add_trace(go.Scatter(
            x=[r["time_per_step_s"] * 1e3 for r in sel], y=[max(r["max_disk_error_m"], floor) * 1e3 for r in sel],
            mode="markers", marker=dict(color=colour, size=5, opacity=0.45), legendgroup=f"{model}/{solver}",
            showlegend=False, text=[str(r.get("scene", "")) for r in sel],
            hovertemplate=f"{model} / {solver}<br>scene %{{text}}<br>%{{x:.3g}} ms per step<br>error %{{y:.3g}} "
                          "mm<extra></extra>",
        ))
        figure.add_trace(go.Scatter(
            x=[t * 1e3], y=[e * 1e3], mode="markers", name=f"{model} / {solver}", legendgroup=f"{model}/{solver}",
            marker=dict(color=colour, size=12, line=dict(color="black", width=1)),
            hovertemplate=f"{model} / {solver}: median over scenes<br>%{{x:.3g}} ms per step<br>error %{{y:.3g}} "
                          "mm<extra></extra>",
        ))
    figure.add_trace(go.Scatter(x=[summary[i][0] * 1e3 for i in front], y=[summary[i][1] * 1e3 for i in front],
                                mode="lines", name="Pareto front", line=dict(color="black", dash="dash"),
                                hoverinfo="skip"))
    figure.update_xaxes(type="log", title_text="time per sequence step [ms]")
    figure.update_yaxes(type="log", title_text=f"largest disk-position error [mm] (against {reference})")
    figure.update_layout(title="speed against accuracy (large markers: medians over the scenes)", height=700)
    return figure


def robustness_figure(rows: list[dict], panels: list[tuple[str, str, str | None]]) -> go.Figure:
    """Where each method fails: one panel per method of (tension ratio, tip bending angle) per step, green
    converged on the continuation's branch, orange elsewhere, red failed; hover gives scene, step, friction
    and the failure message."""
    import plotly.graph_objects as go
    from plotly.subplots import make_subplots

    columns = 3
    n_rows = -(-len(panels) // columns)
    figure = make_subplots(rows=n_rows, cols=columns, subplot_titles=[p[0] for p in panels],
                           horizontal_spacing=0.06, vertical_spacing=0.12 / max(1, n_rows - 1) if n_rows > 1 else 0.1)
    kinds = (("converged, same branch", "#2ca02c", "circle"), ("converged, other branch", "#ff7f0e", "circle"),
             ("failed", "#d62728", "x"))
    for number, (_title, key, branch) in enumerate(panels):
        row, column = number // columns + 1, number % columns + 1
        sel = [r for r in rows if key in r]
        ok = np.array([bool(r[key]) for r in sel], dtype=bool)
        same = np.array([bool(r[branch]) if branch else bool(r[key]) for r in sel], dtype=bool)
        for (name, colour, symbol), mask in zip(kinds, (ok & same, ok & ~same, ~ok), strict=True):
            chosen = [r for r, m in zip(sel, mask, strict=True) if m]
            figure.add_trace(go.Scatter(
                x=[r["tension_ratio"] for r in chosen], y=[r["bend_angle_deg"] for r in chosen], mode="markers",
                name=name, legendgroup=name, showlegend=number == 0,
                marker=dict(color=colour, symbol=symbol, size=5 if symbol == "circle" else 8),
                customdata=[[r["scene"], r["step"], r.get("friction", 0.0), r.get("message", "") or ""]
                            for r in chosen],
                hovertemplate=("scene %{customdata[0]} step %{customdata[1]}, friction %{customdata[2]:.2f}<br>"
                               "tension ratio %{x:.2f}, bend %{y:.0f} deg<br>%{customdata[3]}<extra></extra>"),
            ), row=row, col=column)
        figure.update_xaxes(title_text="largest tension / 90-degree tension", row=row, col=column)
        figure.update_yaxes(title_text="tip bending angle [deg]", row=row, col=column)
    figure.update_layout(title="robustness: where each method fails", height=330 * n_rows + 80)
    return figure


def same_shape_page(pairs: list, title: str = "same shape, different stiffness") -> str:
    """The same-shape study's sequences as a report page (:mod:`tdcr_nlp.report`, HTML text): for each ``d`` the
    proximal-locked and then the distal-locked sequence, each with its tip compliance ellipsoid and CMI."""
    from tdcr_nlp.report import ReportRun, runs_page

    runs = []
    for pair in pairs:
        gap = (("largest disk gap to the other sequence", f"{pair.max_disk_distance_m * 1e3:.3g} mm"),)
        for name, sequence, found in (("proximal locked", pair.proximal, pair.proximal_compliance),
                                      ("distal locked", pair.distal, pair.distal_compliance)):
            record = None if found is None else {"matrix": found.matrix, "cmi": found.cmi, "step": sequence.final.index}
            runs.append(ReportRun(f"d = {pair.d}, {name}", [sequence.rest, *sequence.steps], record, notes=gap))
    return runs_page(title, runs)
