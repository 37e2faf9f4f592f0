"""``tdcr-nlp study`` writes an interactive twin of each chart (tdcr_nlp.study_report) beside its PNG: the Fig. 7
curves, the speed-accuracy chart and the robustness map, self-contained, with the rows' values and hover text;
the same-shape study's sequences as a report page."""

from __future__ import annotations

import csv
import re
from pathlib import Path

import numpy as np
import pytest
import yaml

from helpers import page_figure, tiny_scenario
from tdcr_nlp.cli import main

ROOT = Path(__file__).resolve().parents[1]
SMALL = tiny_scenario("small")


def _study(tmp_path: Path, config: dict, page: str) -> tuple[list[dict], dict]:
    """Run the study; return its rows.csv and the figure of ``page`` (checked to be self-contained)."""
    (tmp_path / "small.yaml").write_text(yaml.safe_dump(SMALL))
    path = tmp_path / "study.yaml"
    path.write_text(yaml.safe_dump(config))
    out = tmp_path / "out"
    assert main(["study", str(path), "--out", str(out), "--workers", "1", "--quiet", "--no-cache"]) == 0
    assert (out / page).with_suffix(".png").stat().st_size > 0  # the PNG stays, for papers
    text = (out / page).read_text()
    assert "Plotly.newPlot" in text and not re.search(r"<script[^>]+src=", text)
    with (out / "rows.csv").open() as handle:
        return list(csv.DictReader(handle)), page_figure(out / page)


def test_fig7_page_has_every_curve_with_hover_values(tmp_path):
    config = {"kind": "lock_position_compliance", "scenario": "small.yaml", "d_values": [1, 2, 3],
              "lockings": ["internal_moment"]}
    rows, figure = _study(tmp_path, config, "cmi_vs_lock_position.html")
    curves = [t for t in figure["data"] if t.get("mode") == "lines+markers"]
    assert len(curves) == 4  # C and S, configurations 1 and 2
    for curve in curves:
        shape = "C" if curve.get("xaxis", "x") == "x" else "S"
        configuration = "1" if curve["name"].startswith("proximal") else "2"
        mine = sorted((r for r in rows if r["shape"] == shape and r["configuration"] == configuration),
                      key=lambda r: int(r["d"]))
        assert list(curve["x"]) == [int(r["d"]) for r in mine] == [1, 2, 3]
        np.testing.assert_allclose(curve["y"], [float(r["cmi_m_N"]) for r in mine], rtol=1e-12)
        assert "CMI %{y:.4g} m/N" in curve["hovertemplate"] and "d = %{x}" in curve["hovertemplate"]


@pytest.mark.slow
def test_speed_accuracy_page_has_every_scene_point_and_the_medians(tmp_path):
    rows, figure = _study(tmp_path, {"kind": "speed_accuracy", "scenes": [str(ROOT / "configs" / "bend_90.yaml")],
                                     "solvers": ["newton"], "repeats": 1,
                                     "reference": {"scheme": "rk4", "intervals_per_subsegment": 1}},
                          "speed_vs_accuracy.html")
    good = [r for r in rows if r["success"] == "True" and np.isfinite(float(r["max_disk_error_m"]))]
    scene_points = [t for t in figure["data"] if t.get("showlegend") is False]
    assert sum(len(t["x"]) for t in scene_points) == len(good) > 3
    for trace in scene_points:
        assert "scene %{text}" in trace["hovertemplate"] and "error %{y:.3g} mm" in trace["hovertemplate"]
        model = trace["hovertemplate"].split(" / ")[0]
        mine = sorted(float(r["time_per_step_s"]) * 1e3 for r in good if r["model"] == model)
        np.testing.assert_allclose(sorted(trace["x"]), mine, rtol=1e-12)
    assert any("median over scenes" in t.get("hovertemplate", "") for t in figure["data"])
    assert any(t.get("name") == "Pareto front" for t in figure["data"])


@pytest.mark.slow
def test_robustness_page_has_every_step_with_its_failure_message(tmp_path):
    rows, figure = _study(tmp_path, {"kind": "robustness", "scenes": 2, "seed": 3, "methods": ["newton"],
                                     "direct_subset": 1}, "robustness_map.html")
    continuation = [t for t in figure["data"] if t.get("xaxis", "x") == "x"]  # first panel: the default chain
    assert sum(len(t["x"]) for t in continuation) == len(rows)
    drawn = sorted((int(c[0]), int(c[1])) for t in continuation for c in t["customdata"])
    assert drawn == sorted((int(r["scene"]), int(r["step"])) for r in rows)
    assert all("scene %{customdata[0]} step %{customdata[1]}" in t["hovertemplate"] for t in continuation)


def test_same_shape_page_has_both_sequences_of_every_d_with_their_cmi(tmp_path):
    config = {"kind": "same_shape", "scenario": "small.yaml", "d_values": [1, 2], "lockings": ["internal_moment"]}
    rows, figure = _study(tmp_path, config, "same_shape_internal_moment.html")
    names = [s["args"][0][0] for s in figure["layout"]["sliders"][0]["steps"]]
    assert names == [f"d = {d}, {side} locked: {k}"
                     for d in (1, 2) for side in ("proximal", "distal") for k in range(3)]
    for row in rows:
        for side in ("proximal", "distal"):
            frame = next(f for f in figure["frames"] if f["name"] == f"d = {row['d']}, {side} locked: 2")
            cells = dict(zip(*frame["data"][-1]["cells"]["values"], strict=True))
            assert cells["tip compliance CMI [m/N]"].startswith(f"{float(row[f'cmi_{side}_locked_m_N']):.4g}")
            gap = f"{float(row['max_disk_distance_m']) * 1e3:.3g} mm"
            assert cells["largest disk gap to the other sequence"] == gap
            ellipsoid = next(t for t in frame["data"] if t.get("name", "").startswith("compliance ellipsoid"))
            assert np.isfinite(np.asarray(ellipsoid["x"], dtype=float)).sum() > 100
