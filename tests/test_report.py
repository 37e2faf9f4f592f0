"""The HTML report (tdcr_nlp.report): geometry drawn from the solved steps, frames per step, self-contained page."""

from __future__ import annotations

import json
import re
from pathlib import Path

import numpy as np
import pytest

from helpers import GRAVITY, TAU1, TAU2, case1, page_figure, robot
from tdcr_nlp.analysis.sequence import SequenceRunner, step_problem
from tdcr_nlp.cli import main
from tdcr_nlp.loading import Environment, Step
from tdcr_nlp.model.problem import ModelOptions
from tdcr_nlp.scene_geometry import step_geometry
from tdcr_nlp.solve.path import ContinuationOptions
from tdcr_nlp.results_io import compliance_record
from tdcr_nlp.report import (SCENE_DOMAIN, TABLE_DOMAIN, TRACE_NAMES, ReportRun, figure_page, runs_figure_dict,
                             scene_traces, sequence_figure, step_table_rows)

ROOT = Path(__file__).resolve().parents[1]


def _rings(trace) -> int:
    """Number of NaN-separated polylines in a line trace."""
    x = np.array(trace["x"], dtype=float)
    return int(np.sum(np.isfinite(x[:-1]) & ~np.isfinite(x[1:])) + (np.isfinite(x[-1]) if x.size else 0))


def test_scene_draws_every_disk_and_marks_the_locked_ones():
    result = case1("internal_moment")
    step = result.steps[1]  # locks {0, 8}
    traces = {t["name"]: t for t in scene_traces(step)}
    n = step.robot.n_disks
    assert _rings(traces["disks"]) + _rings(traces["locked disks"]) == n + 1
    assert _rings(traces["locked disks"]) == 2
    engaged = traces["lock mechanisms (engaged)"]
    np.testing.assert_allclose(np.column_stack([engaged["x"], engaged["y"], engaged["z"]]),
                               step.disk_positions[[0, 8]] * 1e3)
    np.testing.assert_allclose([traces["tip"][a][0] for a in "xyz"], step.tip_position * 1e3)
    assert len(traces["compliance ellipsoid (10 mN)"]["x"]) == 0  # not computed here


def test_locked_rods_are_exactly_the_locked_portion():
    step = case1("internal_moment").steps[1]  # portion (0, 8) locked, (8, 16) free
    geometry = step_geometry(step)
    per_arc = (len(geometry.backbone) - 1) // 16
    assert geometry.rod_locked[: 8 * per_arc].all() and not geometry.rod_locked[8 * per_arc :].any()
    # backbone curve ends at the solved disks: the model's kinematics and the frames agree
    np.testing.assert_allclose(geometry.backbone[::per_arc], step.disk_positions * 1e3, atol=1e-9)


def _case1_with_loading_paths():
    """Case 1 under a strict acceptance ratio, so that both steps' loading paths have points between their ends
    (the shipped ratio takes each in one substep)."""
    return SequenceRunner(robot(), ModelOptions(), continuation=ContinuationOptions(corrector_ratio=0.05)).run(
        (Step((0,), TAU1), Step((0, 8), TAU2)), Environment(GRAVITY))


def test_figure_has_a_frame_and_slider_position_per_step_and_equal_axes():
    result = _case1_with_loading_paths()
    steps = [result.rest, *result.steps]
    record = compliance_record(result.final)
    figure = sequence_figure(steps, "case 1", record)
    names = [f.name for f in figure.frames]
    assert [name for name in names if "." not in name] == ["0", "1", "2"]
    assert [list(s.args[0]) for s in figure.layout.sliders[0].steps] == [["0"], ["1"], ["2"]]
    # "play" runs through each step's continuous loading path: its accepted points come before the step's frame
    for step in result.steps:
        path_frames = [f for f in figure.frames if f.name.startswith(f"{step.index}.")]
        assert len(step.loading_path) >= 1 and len(path_frames) == min(12, len(step.loading_path)) - 1
        assert names.index(str(step.index)) == names.index(path_frames[-1].name) + 1 if path_frames else True
        for frame in path_frames:
            tip = np.array([float(v[0]) for v in (frame.data[8].x, frame.data[8].y, frame.data[8].z)])
            at_path = [step_problem(step).frames(x)[-1, :3, 3] * 1e3 for x in step.loading_path]
            assert min(np.linalg.norm(tip - t) for t in at_path) < 1e-9
    assert sum("." in name for name in names) >= 2
    for frame in figure.frames:
        assert [t.name for t in frame.data[: len(TRACE_NAMES)]][:9] == list(TRACE_NAMES[:9])
    last = {t.name: t for t in figure.frames[-1].data}
    ellipsoid = np.column_stack([last["compliance ellipsoid (10 mN)"].x, last["compliance ellipsoid (10 mN)"].y,
                                 last["compliance ellipsoid (10 mN)"].z]).astype(float)
    ellipsoid = ellipsoid[np.all(np.isfinite(ellipsoid), axis=1)]
    radius = np.linalg.norm(ellipsoid - result.final.tip_position * 1e3, axis=1).max()
    largest = np.linalg.svd(np.array(record["matrix"])[:3, :3], compute_uv=False)[0]
    np.testing.assert_allclose(radius, largest * 0.01 * 1e3, rtol=2e-2)  # 10 mN along the softest direction
    scene = figure.layout.scene
    spans = [r[1] - r[0] for r in (scene.xaxis.range, scene.yaxis.range, scene.zaxis.range)]
    assert scene.aspectmode == "cube" and np.ptp(spans) < 1e-9


def test_table_lists_tensions_moments_stability_and_cmi():
    result = case1("internal_moment")
    rows = dict(step_table_rows(result.final, cmi=0.0923))
    assert rows["tensions [N]"] == "0.49, 2.45, 0.49"
    assert "stable" in rows["stability"]
    assert any(key.startswith("internal moment, portion (0, 8)") for key in rows)
    assert rows["tip compliance CMI [m/N]"].startswith("0.0923")
    rod_axial = dict(step_table_rows(case1("rod_axial").final))
    step = case1("rod_axial").final
    forces = rod_axial["rod forces, portion (0, 8) [N], tension positive"]
    np.testing.assert_allclose([float(v) for v in forces.split(", ")], step.rod_forces[0], rtol=1e-3)
    ratios = rod_axial[f"rod compression / Euler load ({step.rod_euler_load:.3g} N), portion (0, 8)"]
    np.testing.assert_allclose([float(v) for v in ratios.split(", ")], step.rod_compression_ratio[0], rtol=5e-3)
    assert ratios.count(", ") == 2 and "BUCKLED" not in ratios  # one per rod; none past its Euler load here
    from dataclasses import replace

    buckled = dict(step_table_rows(replace(step, rod_compression_ratio=np.array([[0.0, 1.2, 0.0]]))))
    key = f"rod compression / Euler load ({step.rod_euler_load:.3g} N), portion (0, 8)"
    assert buckled[key] == "0, 1.2, 0  BUCKLED"


def test_solve_writes_a_self_contained_result_html(tmp_path):
    assert main(["solve", str(ROOT / "configs" / "paper_case1.yaml"), "--out", str(tmp_path), "--quiet", "--no-plots",
                 "--no-cache"]) == 0
    page = (tmp_path / "result.html").read_text()
    assert not re.search(r"<script[^>]+src=", page)  # plotly.js embedded: works offline
    assert "Plotly.newPlot" in page and "paper_case1" in page
    doc = json.loads((tmp_path / "result.json").read_text())
    assert f"{doc['compliance']['cmi']:.4g}" in page


def test_the_page_embeds_the_figure_plotly_would_write(tmp_path):
    """The report is built as plain JSON and written without plotly: plotly's validation and its own to_html give
    the same figure (every key, value and typed array, the default template), and the grid is make_subplots's."""
    import plotly.graph_objects as go
    import plotly.io as pio
    from plotly.subplots import make_subplots

    result = _case1_with_loading_paths()
    runs = [ReportRun("", [result.rest, *result.steps], compliance_record(result.final)),
            ReportRun("measured", [result.rest, result.steps[0]], None, result.steps[0].disk_positions[::4],
                      ("a", "b", "c", "d", "e"), (("note", "value"),))]
    plain = runs_figure_dict(runs, "case 1 </script>")
    (tmp_path / "ours.html").write_text(figure_page(plain))
    (tmp_path / "plotly.html").write_text(pio.to_html(go.Figure(plain), include_plotlyjs=True, full_html=True,
                                                       auto_play=False))
    ours, theirs = page_figure(tmp_path / "ours.html"), page_figure(tmp_path / "plotly.html")
    assert json.dumps(ours, sort_keys=True) == json.dumps(theirs, sort_keys=True)
    assert len(ours["frames"]) > 5 and ours["layout"]["template"]["layout"]
    page = (tmp_path / "ours.html").read_text()
    assert page.count("</script>") == 3 and not re.search(r"<script[^>]+src=", page)  # the title is escaped
    grid = make_subplots(rows=1, cols=2, column_widths=[0.62, 0.38], specs=[[{"type": "scene"}, {"type": "table"}]])
    grid.add_trace(go.Table(), row=1, col=2)
    assert grid.layout.scene.domain.to_plotly_json() == SCENE_DOMAIN
    assert grid.data[0].domain.to_plotly_json() == TABLE_DOMAIN


# ------------------------------------------------------------------------- study figures' interactive twins
def _fig7_rows() -> list[dict]:
    rows = [{"locking": "internal_moment", "shape": "C", "configuration": 0, "d": 0, "cmi_m_N": 1.3569,
             "success": True}]
    for shape in ("C", "S"):
        for configuration in (1, 2):
            rows += [{"locking": "internal_moment", "shape": shape, "configuration": configuration, "d": d,
                      "cmi_m_N": 0.1 * d + configuration, "success": True} for d in range(1, 16)]
    return rows


def test_study_pngs_get_interactive_twins_with_the_same_values(tmp_path):
    from tdcr_nlp.plotting import plot_lock_position_study, plot_robustness, plot_speed_accuracy
    from tdcr_nlp.results_io import save_figure
    from tdcr_nlp.study_report import lock_position_figure, robustness_figure

    rows = _fig7_rows()
    save_figure(tmp_path / "fig7.png", *plot_lock_position_study(rows))
    page = (tmp_path / "fig7.html").read_text()
    assert not re.search(r"<script[^>]+src=", page) and "Plotly.newPlot" in page
    figure = lock_position_figure(rows, 1.36)
    curves = [t for t in figure.data if t.name == "distal locked (configuration 2), internal_moment"]
    assert len(curves) == 2  # C and S panels
    assert list(curves[0].x) == list(range(1, 16)) and curves[0].y[4] == pytest.approx(0.5 + 2)
    assert "CMI %{y:.4g} m/N" in curves[0].hovertemplate

    speed = [{"model": m, "solver": "newton", "success": True, "scene": f"s{k}", "time_per_step_s": t * (1 + k),
              "max_disk_error_m": e} for m, t, e in (("PCC", 1e-3, 5e-3), ("Cosserat fine", 1e-1, 1e-12))
             for k in range(3)]
    save_figure(tmp_path / "speed.png", *plot_speed_accuracy(speed, reference="reference"))
    assert "median over scenes" in (tmp_path / "speed.html").read_text()

    robust = [{"scene": k, "step": 1, "tension_ratio": 0.5 * k, "bend_angle_deg": 30.0 * k, "friction": 0.1,
               "message": "" if k % 3 else "fold", "continuation_success": bool(k % 3),
               "newton_warm_success": True, "newton_warm_same_branch": k % 2 == 0} for k in range(9)]
    save_figure(tmp_path / "robust.png", *plot_robustness(robust, ("newton",)))
    assert (tmp_path / "robust.html").stat().st_size > 1e6
    figure = robustness_figure(robust, [("continuation", "continuation_success", None),
                                        ("newton, direct warm", "newton_warm_success", "newton_warm_same_branch")])
    failed = [t for t in figure.data if t.name == "failed"]
    assert [len(t.x) for t in failed] == [3, 0]
    assert [c[3] for c in failed[0].customdata] == ["fold"] * 3


def test_friction_scenario_table_lists_piece_tensions(tmp_path):
    from tdcr_nlp.analysis.sequence import SequenceRunner
    from tdcr_nlp.scenario import load_scenario

    scenario = load_scenario(ROOT / "configs" / "paper_case1_friction.yaml")
    result = SequenceRunner(scenario.robot, scenario.model, scenario.solver).run(scenario.steps, scenario.environment)
    rows = dict(step_table_rows(result.final))
    pieces = result.final.tendon_tensions
    assert np.ptp(pieces[0]) > 1e-3  # friction: the pieces differ along the tendon
    values = [float(v) for v in rows["tendon 1 piece tensions [N], base to tip"].split(", ")]
    np.testing.assert_allclose(values, pieces[0], rtol=5e-3)
    assert "piece tensions" not in rows


def test_rod_pieces_split_at_the_lock_boundary():
    from tdcr_nlp.report import rod_pieces

    rod = np.arange(15, dtype=float).reshape(1, 5, 3)  # 5 points, 4 pieces
    locked = np.array([True, False, False, True])
    drawn = rod_pieces(rod, locked, True)
    runs = [chunk for chunk in np.split(drawn, np.flatnonzero(np.isnan(drawn[:, 0]))) if np.isfinite(chunk).any()]
    runs = [chunk[np.isfinite(chunk[:, 0])] for chunk in runs]
    assert [run[:, 0].tolist() for run in runs] == [[0.0, 3.0], [9.0, 12.0]]
    free = rod_pieces(rod, locked, False)
    free = free[np.isfinite(free[:, 0])]
    assert free[:, 0].tolist() == [3.0, 6.0, 9.0]


@pytest.mark.slow
def test_same_shape_writes_the_found_sequence_as_result_html(tmp_path):
    assert main(["same-shape", str(ROOT / "configs" / "inverse" / "same_shape_vi_b.yaml"), "--out", str(tmp_path),
                 "--quiet"]) == 0
    page = (tmp_path / "result.html").read_text()
    assert "Plotly.newPlot" in page and not re.search(r"<script[^>]+src=", page)
    found = json.loads((tmp_path / "result.json").read_text())["result"]
    assert len(found["tensions_N"]) == 2 and found["cmi_m_N"] > 0
    assert f"({found['disk_positions_m'][-1][0] * 1e3:.2f}, " in page  # the verified tip in the last step's table

