"""Figures drawn from results (layer 5): robot shapes in 3D, study charts.

Every ``plot_*`` returns its figure (matplotlib, with its resolution as the figure's dpi; charts with an
interactive twin return the plotly twin too); :func:`tdcr_nlp.results_io.save_figure` writes them. Nothing here
touches files.

What a shape figure draws (backbone, rods, disks, tendons, ellipsoids) is :mod:`tdcr_nlp.scene_geometry`, the
same data as the HTML report's; nothing is re-solved.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import matplotlib

matplotlib.use("Agg")
from matplotlib.figure import Figure  # noqa: E402  (no pyplot: no GUI state, a faster import)
from matplotlib.ticker import MaxNLocator  # noqa: E402
import numpy as np  # noqa: E402

from tdcr_nlp.scene_geometry import (MM, StepGeometry, ellipsoid_points, shape_heading,  # noqa: E402, F401 (API)
                                     step_geometry)

if TYPE_CHECKING:  # annotations only: the figure process imports no model (tdcr_nlp.figure_files)
    from tdcr_nlp.analysis.sequence import StepResult


def _set_equal_3d(ax, points: np.ndarray) -> None:
    centre = 0.5 * (points.max(axis=0) + points.min(axis=0))
    half = 0.5 * np.max(points.max(axis=0) - points.min(axis=0)) + 5.0
    ax.set_xlim(centre[0] - half, centre[0] + half)
    ax.set_ylim(centre[1] - half, centre[1] + half)
    ax.set_zlim(max(centre[2] - half, points[:, 2].min() - 5.0), centre[2] + half)


def draw_geometry(ax, geometry: StepGeometry, colour: str = "C0", label: str | None = None) -> np.ndarray:
    """Draw backbone, disks (locks in red), rods and tendons of a step's geometry into a 3D axis (mm); return
    the points drawn."""
    ax.plot(*geometry.backbone.T, color=colour, lw=2.0, label=label)
    locked_disks = set(geometry.locked_disks)
    for j, ring in enumerate(geometry.disk_rings):
        ax.plot(*ring.T, color="crimson" if j in locked_disks else "0.45", lw=1.6 if j in locked_disks else 0.8)
    for rod in geometry.rods:
        ax.plot(*rod.T, color="seagreen", lw=0.8)
    for holes in geometry.tendon_holes:
        ax.plot(*holes.T, color="0.1", lw=0.6, ls="--")
    return geometry.points


def draw_step(ax, step: StepResult, colour: str = "C0", label: str | None = None) -> np.ndarray:
    """Draw backbone, disks, rods and tendons of ``step`` into a 3D axis (mm); return the points drawn."""
    return draw_geometry(ax, step_geometry(step), colour, label)


def shape_figure(geometry: StepGeometry, heading: str) -> Figure:
    """The 3D figure of one step's geometry with ``heading`` (:func:`~tdcr_nlp.scene_geometry.shape_heading`)
    as its title (110 dpi)."""
    fig = Figure(figsize=(6.0, 6.0), dpi=110)
    ax = fig.add_subplot(111, projection="3d")
    points = draw_geometry(ax, geometry)
    _set_equal_3d(ax, points)
    ax.set_xlabel("x [mm]")
    ax.set_ylabel("y [mm]")
    ax.set_zlabel("z [mm]")
    ax.set_title(heading, fontsize=9)
    for axis in (ax.xaxis, ax.yaxis, ax.zaxis):  # at most 5 intervals per axis: 3D ticks are costly to lay out
        axis.set_major_locator(MaxNLocator(5))
    # the margins tight_layout finds for this figure (one 3D axes, a title of `lines` lines at 9 pt), fixed:
    # tight_layout draws the figure once more to measure it, a third of the figure's time (docs/benchmarks.md,
    # "The shape figure drawn faster")
    lines = heading.count("\n") + 1
    fig.subplots_adjust(left=0.025, right=0.95, bottom=0.035, top=0.965 - 0.025 * lines)
    return fig


def plot_step(step: StepResult, title: str = "") -> Figure:
    """The 3D figure of one solved step: backbone, disks (locks in red), rods, tendons (110 dpi)."""
    return shape_figure(step_geometry(step), shape_heading(step, title))


PAPER_UNLOCKED_C_CMI = 1.36  # seed section VI-C


def plot_lock_position_study(rows: list[dict]):
    """Two panels (C-shape, S-shape) of CMI against the middle lock disk ``d`` (the seed's Fig. 7, 120 dpi) and
    its interactive twin (plotly, hover values): ``(figure, twin)``."""
    fig = Figure(figsize=(10.0, 4.0), dpi=120)
    axes = fig.subplots(1, 2, sharey=False)
    lockings = sorted({r["locking"] for r in rows})
    styles = {1: ("C0", "proximal locked (configuration 1)"), 2: ("C3", "distal locked (configuration 2)")}
    for ax, shape in zip(axes, ("C", "S"), strict=True):
        for locking in lockings:
            line = "-" if locking == "internal_moment" else "--"
            marker = "o" if locking == "internal_moment" else "s"
            for configuration, (colour, name) in styles.items():
                sel = sorted(
                    (r for r in rows if r["locking"] == locking and r["shape"] == shape
                     and r["configuration"] == configuration),
                    key=lambda r: r["d"],
                )
                if sel:
                    ax.plot([r["d"] for r in sel], [r["cmi_m_N"] for r in sel], line, marker=marker, ms=3.5,
                            color=colour, label=f"{name}, {locking}")
        unlocked = [r["cmi_m_N"] for r in rows if r["configuration"] == 0]
        if unlocked:
            ax.axhline(unlocked[0], color="0.3", lw=1.0, ls=":", label=f"unlocked C-shape (ours): {unlocked[0]:.3f}")
        ax.axhline(PAPER_UNLOCKED_C_CMI, color="0.6", lw=0.8, ls="-.", label="unlocked C-shape (paper): 1.36")
        ax.set_title(f"({'a' if shape == 'C' else 'b'}) {shape}-shape")
        ax.set_xlabel("index d of the middle lock disk")
        ax.set_ylabel("CMI [m/N]")
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=6.5, loc="upper center")
    fig.tight_layout()
    from tdcr_nlp.study_report import lock_position_figure

    return fig, lock_position_figure(rows, PAPER_UNLOCKED_C_CMI)


def _ellipsoid(ax, centre_mm: np.ndarray, translational: np.ndarray, force_N: float, colour: str) -> None:
    points = ellipsoid_points(centre_mm, translational, force_N)
    ax.plot_wireframe(points[..., 0], points[..., 1], points[..., 2], color=colour, lw=0.4, alpha=0.6)


def plot_same_shape(pairs: list, force_N: float = 0.01) -> tuple[Figure, str]:
    """One 3D panel per ``d``: both sequences' shapes and their tip compliance ellipsoids (``force_N`` load;
    110 dpi), and its interactive twin (the report page of both sequences of every ``d``): ``(figure, twin)``."""
    fig = Figure(figsize=(4.2 * len(pairs), 4.6), dpi=110)
    for index, pair in enumerate(pairs, start=1):
        ax = fig.add_subplot(1, len(pairs), index, projection="3d")
        drawn = [draw_step(ax, pair.proximal.final, "C0", "proximal locked"),
                 draw_step(ax, pair.distal.final, "C3", "distal locked")]
        if pair.success:
            _ellipsoid(ax, pair.proximal.final.tip_position * MM, pair.proximal_compliance.translational, force_N, "C0")
            _ellipsoid(ax, pair.distal.final.tip_position * MM, pair.distal_compliance.translational, force_N, "C3")
        _set_equal_3d(ax, np.vstack(drawn))
        ax.set_title(
            f"d = {pair.d}: largest disk gap {pair.max_disk_distance_m * MM:.2f} mm\n"
            f"CMI {pair.proximal_compliance.cmi if pair.success else float('nan'):.3g} vs "
            f"{pair.distal_compliance.cmi if pair.success else float('nan'):.3g} m/N",
            fontsize=8,
        )
        ax.set_xlabel("x [mm]")
        ax.set_ylabel("y [mm]")
        ax.set_zlabel("z [mm]")
        if index == 1:
            ax.legend(fontsize=7)
    fig.suptitle(f"same shape, different stiffness; ellipsoids: tip displacement under {force_N * 1e3:.0f} mN",
                 fontsize=9)
    fig.tight_layout()
    from tdcr_nlp.study_report import same_shape_page

    return fig, same_shape_page(pairs)  # interactive twin: both sequences of every d


def plot_speed_accuracy(rows: list[dict], reference: str = "", floor: float = 1e-9):
    """Log time per step against log max disk-position error, one marker per model and solver, per scene;
    the Pareto front (over all scenes' medians) drawn. Errors below ``floor`` [m] are drawn at the floor
    (120 dpi). Returns ``(figure, twin)``: the interactive twin shows every scene's point too."""
    from tdcr_nlp.analysis.speed_accuracy import pareto_front

    good = [r for r in rows if r["success"] and np.isfinite(r["max_disk_error_m"])]
    keys = sorted({(r["model"], r["solver"]) for r in good})
    fig = Figure(figsize=(9.0, 6.0), dpi=120)
    ax = fig.subplots()
    markers = "osD^v<>ph*XP"
    summary = []
    for index, (model, solver) in enumerate(keys):
        sel = [r for r in good if r["model"] == model and r["solver"] == solver]
        t = np.median([r["time_per_step_s"] for r in sel])
        e = max(np.median([r["max_disk_error_m"] for r in sel]), floor)
        summary.append((t, e, model, solver))
        colour = "C3" if model.startswith("Cosserat") else f"C{index % 10}"
        ax.loglog([t * 1e3], [e * 1e3], markers[index % len(markers)], color=colour, ms=6, label=f"{model} / {solver}")
    front = pareto_front([(t, e) for t, e, _, _ in summary])
    ax.loglog([summary[i][0] * 1e3 for i in front], [summary[i][1] * 1e3 for i in front], "k--", lw=1.0,
              label="Pareto front")
    ax.set_xlabel("median time per sequence step [ms]")
    ax.set_ylabel(f"largest disk-position error [mm], median over scenes\n(against {reference})", fontsize=9)
    ax.set_title("speed against accuracy: median over the study's scenes", fontsize=10)
    ax.grid(alpha=0.3, which="both")
    ax.legend(fontsize=5.5, ncol=2, loc="upper right")
    fig.tight_layout()
    from tdcr_nlp.study_report import speed_accuracy_figure

    return fig, speed_accuracy_figure(rows, reference, floor, front, summary)


def plot_robustness(rows: list[dict], methods: tuple[str, ...]):
    """Where each method fails: panels of (largest tension / 90-degree tension, tip bending angle) per step,
    green = converged on the continuation's branch, orange = converged elsewhere, red = failed (110 dpi).
    Returns ``(figure, twin)``, the twin with hover values."""
    panels: list[tuple[str, str, str | None]] = [("continuation (default chain)", "continuation_success", None)]
    for method in methods:
        for start in ("warm", "cold"):
            panels.append((f"{method}, direct {start}", f"{method}_{start}_success", f"{method}_{start}_same_branch"))
    columns = 3
    rows_count = -(-len(panels) // columns)
    fig = Figure(figsize=(4.2 * columns, 3.3 * rows_count), dpi=110)
    axes = fig.subplots(rows_count, columns, squeeze=False)
    for ax, (title, key, branch) in zip(axes.ravel(), panels, strict=False):
        sel = [r for r in rows if key in r]
        if not sel:
            ax.set_visible(False)
            continue
        x = np.array([r["tension_ratio"] for r in sel])
        y = np.array([r["bend_angle_deg"] for r in sel])
        ok = np.array([bool(r[key]) for r in sel])
        same = np.array([bool(r[branch]) if branch else bool(r[key]) for r in sel])
        ax.scatter(x[ok & same], y[ok & same], s=5, c="tab:green", label="converged, same branch")
        ax.scatter(x[ok & ~same], y[ok & ~same], s=9, c="tab:orange", label="converged, other branch")
        ax.scatter(x[~ok], y[~ok], s=14, c="tab:red", marker="x", label="failed")
        share = ok.mean() if len(ok) else float("nan")
        ax.set_title(f"{title}: {share:.1%} converged" + (f", {same.mean():.1%} same branch" if branch else ""),
                     fontsize=8)
        ax.set_xlabel("largest tension / 90-degree tension", fontsize=8)
        ax.set_ylabel("tip bending angle [deg]", fontsize=8)
        ax.grid(alpha=0.3)
    for ax in axes.ravel()[len(panels):]:
        ax.set_visible(False)
    axes[0, 0].legend(fontsize=6)
    fig.tight_layout()
    from tdcr_nlp.study_report import robustness_figure

    drawn = [panel for panel in panels if any(panel[1] in r for r in rows)]
    return fig, robustness_figure(rows, drawn)


def plot_lock_placement(result) -> Figure:
    """CMI landscape of a lock placement: CMI against d (one lock) or a d1-d2 map (two locks), optimum starred
    (120 dpi)."""

    shapes = sorted({c.shape for c in result.candidates})
    configurations = sorted({c.configuration for c in result.candidates})
    names = {1: "proximal locked (configuration 1)", 2: "distal locked (configuration 2)"}
    if result.n_locks == 1:
        fig = Figure(figsize=(5.0 * len(shapes), 4.0), dpi=120)
        axes = fig.subplots(1, len(shapes), squeeze=False)
        for ax, shape in zip(axes[0], shapes, strict=True):
            for k, configuration in enumerate(configurations):
                sel = sorted((c for c in result.candidates if c.shape == shape and c.configuration == configuration),
                             key=lambda c: c.disks)
                ax.semilogy([c.disks[0] for c in sel], [c.cmi for c in sel], "-o", ms=3.5, color=f"C{3 * k}",
                            label=names.get(configuration, str(configuration)))
                best = result.optima[(shape, configuration)]
                ax.semilogy([best.disks[0]], [best.cmi], "*", ms=14, color=f"C{3 * k}", markeredgecolor="k")
            ax.set_title(f"{shape}-shape: {result.objective} CMI (star)")
            ax.set_xlabel("lock disk d")
            ax.set_ylabel("CMI [m/N]")
            ax.grid(alpha=0.3, which="both")
            ax.legend(fontsize=7)
    else:
        pairs = [(s, c) for s in shapes for c in configurations]
        fig = Figure(figsize=(4.5 * len(pairs), 4.0), dpi=120)
        axes = fig.subplots(1, len(pairs), squeeze=False)
        n = max(max(c.disks) for c in result.candidates) + 1
        for ax, (shape, configuration) in zip(axes[0], pairs, strict=True):
            grid = np.full((n, n), np.nan)
            for c in result.candidates:
                if c.shape == shape and c.configuration == configuration and len(c.disks) >= 2:
                    grid[c.disks[1], c.disks[0]] = c.cmi
            image = ax.imshow(np.log10(grid), origin="lower", cmap="viridis")
            best = result.optima[(shape, configuration)]
            ax.plot(best.disks[0], best.disks[1], "r*", ms=14)
            ax.set_title(f"{shape}-shape, configuration {configuration}")
            ax.set_xlabel("first lock disk")
            ax.set_ylabel("second lock disk")
            fig.colorbar(image, ax=ax, label="log10 CMI [m/N]")
    fig.tight_layout()
    return fig


def plot_task_landscape(result) -> Figure:
    """A task placement's landscape: the ranking measure of every feasible layout (a d1-d2 map for two placed
    locks with one order per layout, otherwise by layout), infeasible layouts marked on the axis, best starred."""
    feasible = [c for c in result.layouts if c.feasible]
    two = result.n_locks == 2 and len({c.placed for c in result.layouts}) == len(result.layouts)
    fig = Figure(figsize=(6.5, 4.5), dpi=120)
    ax = fig.subplots()
    if two and feasible:
        n = max(max(c.placed) for c in result.layouts) + 1
        grid = np.full((n, n), np.nan)
        for c in feasible:
            grid[c.placed[1], c.placed[0]] = c.measure
        image = ax.imshow(np.log10(grid), origin="lower", cmap="viridis")
        fig.colorbar(image, ax=ax, label=f"log10 {result.measure} [m/N]")
        for c in result.layouts:
            if not c.feasible:
                ax.plot(c.placed[0], c.placed[1], "x", color="0.5", ms=4)
        best = result.best
        ax.plot(best.placed[0], best.placed[1], "*", ms=14, color="w", markeredgecolor="k")
        ax.set_xlabel("first placed lock disk")
        ax.set_ylabel("second placed lock disk")
    else:
        labels = [" ".join(map(str, c.order)) for c in result.layouts]
        x = np.arange(len(result.layouts))
        values = [c.measure if c.feasible else np.nan for c in result.layouts]
        ax.semilogy(x, values, "o", ms=4, label="feasible")
        low = min((v for v in values if v == v), default=1.0)
        infeasible = [i for i, c in enumerate(result.layouts) if not c.feasible]
        ax.semilogy(infeasible, [low] * len(infeasible), "x", color="0.5", label="infeasible")
        if feasible:
            ax.semilogy([0], [result.layouts[0].measure], "*", ms=14, color="C1", markeredgecolor="k", label="best")
        if len(labels) <= 40:
            ax.set_xticks(x, labels, rotation=90, fontsize=6)
        ax.set_xlabel("layout (lock order), ranked")
        ax.set_ylabel(f"{result.measure} [m/N]")
        ax.legend(fontsize=7)
    ax.set_title(f"{len(feasible)} of {len(result.layouts)} layouts feasible, {result.objective} {result.measure}")
    fig.tight_layout()
    return fig


def plot_layout_shapes(result, count: int = 3) -> Figure:
    """The verified final shapes of the best ``count`` feasible layouts of a task placement (3D, mm)."""
    fig = Figure(figsize=(6.0, 5.5), dpi=120)
    ax = fig.add_subplot(projection="3d")
    shown = [c for c in result.layouts if c.feasible and c.disk_positions is not None][:count]
    points = [np.zeros((1, 3))]
    for k, c in enumerate(shown):
        xyz = c.disk_positions * 1e3
        points.append(xyz)
        ax.plot(xyz[:, 0], xyz[:, 1], xyz[:, 2], "-o", ms=2.5, color=f"C{k}",
                label=f"#{c.rank} locks {list(c.order)}: {c.measure:.3g} m/N")
        ax.plot(*xyz[list(c.order)].T, "s", ms=6, color=f"C{k}", markeredgecolor="k")
    _set_equal_3d(ax, np.vstack(points))
    ax.set_xlabel("x [mm]")
    ax.set_ylabel("y [mm]")
    ax.set_zlabel("z [mm]")
    ax.set_title("best layouts (squares: lock disks)" if shown else "no feasible layout")
    if shown:
        ax.legend(fontsize=7)
    fig.tight_layout()
    return fig
