"""``result.html`` beside the result.json of every inverse command (tdcr_nlp.inverse_report), on a 4-disk robot:
the page exists, embeds its library, draws the answer's sequence with the answer's numbers, and is the page
plotly would write of the same figure (the page is written as plain plotly JSON, without plotly's package)."""

from __future__ import annotations

import json
import math
import os
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import yaml

from helpers import page_figure, tiny_scenario
from tdcr_nlp import report
from tdcr_nlp.cli import main

TINY = tiny_scenario()
ROOT = Path(__file__).resolve().parents[1]


def _run(tmp_path: Path, command: str, config: dict, code: int = 0) -> tuple[dict, dict]:
    """Run ``command`` on ``config`` (with the tiny scenario; exit ``code``); return result.json and
    result.html's figure."""
    (tmp_path / "s.yaml").write_text(yaml.safe_dump(TINY))
    path = tmp_path / "inverse.yaml"
    path.write_text(yaml.safe_dump({"scenario": "s.yaml", "name": "tiny_inverse", **config}))
    out = tmp_path / "out"
    written = []  # the plain figures the command's page was written from

    def recording(figure: dict) -> str:
        written.append(figure)
        return page_of(figure)

    page_of = report.figure_page
    with pytest.MonkeyPatch.context() as patch:
        patch.setattr(report, "figure_page", recording)
        assert main([command, str(path), "--out", str(out), "--quiet", "--workers", "1", "--no-cache"]) == code
    page = (out / "result.html").read_text()
    assert "Plotly.newPlot" in page and not re.search(r"<script[^>]+src=", page)  # self-contained: works offline
    figure = page_figure(out / "result.html")
    assert len(written) == 1
    _assert_plotly_writes(written[0], figure, tmp_path)
    return json.loads((out / "result.json").read_text()), figure


def _assert_plotly_writes(plain: dict, figure: dict, tmp_path: Path) -> None:
    """plotly's validation and its own ``to_html`` of the plain figure ``plain`` embed ``figure`` (the page's,
    decoded): every key, value, typed array and frame, the default template."""
    import plotly.graph_objects as go
    import plotly.io as pio

    (tmp_path / "plotly.html").write_text(pio.to_html(go.Figure(plain), include_plotlyjs=True, full_html=True,
                                                       auto_play=False))
    theirs = page_figure(tmp_path / "plotly.html")
    assert json.dumps(figure, sort_keys=True) == json.dumps(theirs, sort_keys=True)
    assert figure["frames"] and figure["layout"]["template"]["layout"]
    # and as written: the same typed arrays (dtype, bytes, shape), the same escaping
    ours_raw, theirs_raw = (_embedded(tmp_path / "out" / "result.html"), _embedded(tmp_path / "plotly.html"))
    assert ours_raw == theirs_raw


def _embedded(path: Path) -> list:
    """The JSON arguments of a page's ``Plotly.newPlot`` (data, layout, config) and ``Plotly.addFrames`` (frames),
    as written (typed arrays not decoded)."""
    text = path.read_text()
    decoder = json.JSONDecoder()
    found, end = [], text.rindex("Plotly.newPlot(")
    for opening in "[{{":
        value, end = decoder.raw_decode(text, text.index(opening, end))
        found.append(value)
    value, _ = decoder.raw_decode(text, text.index("[", text.index("addFrames(", end)))
    return [*found, value]


def _frame(figure: dict, name: str) -> dict:
    """Traces of the frame ``name`` by trace name, the table as ``"table"`` (quantity -> value)."""
    frame = next(f for f in figure["frames"] if f["name"] == name)
    traces = {t.get("name"): t for t in frame["data"] if t.get("type") != "table"}
    cells = frame["data"][-1]["cells"]["values"]
    traces["table"] = dict(zip(cells[0], cells[1], strict=True))
    return traces


def _points(trace: dict) -> np.ndarray:
    if not len(trace["x"]):
        return np.zeros((0, 3))
    points = np.column_stack([np.asarray(trace[a], dtype=float) for a in "xyz"])
    return points[np.all(np.isfinite(points), axis=1)]


def _slider(figure: dict) -> list[str]:
    return [s["args"][0][0] for s in figure["layout"]["sliders"][0]["steps"]]


def test_calibrate_page_shows_every_configuration_with_its_measured_disks(tmp_path):
    configurations = {
        "a": {"sequence": [{"locked": [0], "tensions_N": [0.5, 0.0, 0.0]}]},
        "b": {"sequence": [{"locked": [0], "tensions_N": [0.0, 0.5, 0.0]}]},
        "c": {"sequence": [{"locked": [0], "tensions_N": [0.3, 0.0, 0.3]},
                           {"locked": [0, 2], "tensions_N": [0.0, 0.4, 0.0]}]},
    }
    document, figure = _run(tmp_path, "calibrate", {
        "kind": "calibrate", "configurations": configurations, "holdout": ["b"], "report_disks": [2, 4],
        "synthetic": {"youngs_modulus_Pa": 50.0e9, "angles_deg": [1.0, -2.0, 3.0], "noise_m": 0.0}})
    result = document["result"]
    assert _slider(figure) == ["a (fitted): 0", "a (fitted): 1", "b (held out): 0", "b (held out): 1",
                               "c (fitted): 0", "c (fitted): 1", "c (fitted): 2"]
    rotation = np.array(result["rotation"])
    rows = [line.split(",") for line in (tmp_path / "out" / "measurements.csv").read_text().splitlines()[1:]]
    for key in configurations:
        first = [name.split(" ")[0] for name in _slider(figure)].index(key)
        last = _slider(figure)[first + len(configurations[key]["sequence"])]
        traces = _frame(figure, last)
        measured = np.array([[float(v) for v in r[2:]] for r in rows if r[0] == key]) @ rotation * 1e3  # base frame, mm
        np.testing.assert_allclose(_points(traces["measured disks"]), measured, atol=1e-9)
        # no noise: the fitted model's tip lies on the measured tip (a wrong rotation would miss it by millimetres)
        assert np.linalg.norm(_points(traces["tip"])[0] - measured[-1]) < 1e-3
        assert f"{result['youngs_modulus_Pa'] / 1e9:.4f} GPa" in traces["table"]["fitted values"]
        rms = result["per_configuration"][key]["rms_m"]
        assert f"RMS error {rms * 1e3:.3g} mm" in traces["table"]["measured disks"]
        assert len(_points(_frame(figure, last.replace(last.split(": ")[1], "0"))["measured disks"])) == 0
    assert "held out" in _frame(figure, "b (held out): 1")["table"]["measured disks"]


def test_seed_recipe_place_locks_page_shows_each_optimum_with_its_ellipsoid(tmp_path):
    document, figure = _run(tmp_path, "place-locks", {"kind": "place_locks", "shapes": ["C"], "configurations": [1, 2]})
    optima = document["result"]["optima"]
    assert len(optima) == 2
    for optimum in optima:
        label = f"{optimum['shape']}-shape configuration {optimum['configuration']}, locks {optimum['disks']}"
        assert f"{label}: 2" in _slider(figure)
        traces = _frame(figure, f"{label}: 2")
        assert traces["table"]["placement"].startswith(f"lowest CMI {optimum['cmi_m_N']:.6g} m/N")
        assert traces["table"]["tip compliance CMI [m/N]"].startswith(f"{optimum['cmi_m_N']:.4g}")  # = the answer
        end = 0 if optimum["configuration"] == 1 else 4
        assert traces["table"]["engaged locks"] == str(sorted({end, *optimum["disks"]}))
        np.testing.assert_allclose(_points(traces["tip"])[0], np.array(optimum["tip_position_m"]) * 1e3, atol=1e-9)
        assert len(_points(traces["compliance ellipsoid (10 mN)"])) > 100


def test_plan_page_ends_at_the_target_with_the_tip_ellipsoid(tmp_path):
    length, bend = TINY["robot"]["length_m"], math.pi / 4
    tip = [length / bend * (1 - math.cos(bend)), 0.0, length / bend * math.sin(bend)]
    document, figure = _run(tmp_path, "plan", {"kind": "plan", "max_steps": 1, "stiffness": "max",
                                               "target": {"tip_position_m": tip, "position_tolerance_m": 1e-3}})
    best = document["result"]["alternatives"][0]
    traces = _frame(figure, _slider(figure)[-1])
    error_mm = np.linalg.norm(_points(traces["tip"])[0] - np.array(tip) * 1e3)
    assert error_mm == pytest.approx(best["tip_error_m"] * 1e3, abs=1e-6)  # the page's run is the answer's
    assert error_mm <= 1.0 + 1e-6  # within the 1 mm tolerance
    assert traces["table"]["tip compliance CMI [m/N]"].startswith(f"{best['cmi_m_N']:.4g}")
    assert len(_points(traces["compliance ellipsoid (10 mN)"])) > 100


def test_same_shape_page_is_the_verified_sequence_with_its_cmi(tmp_path):
    target = [{"locked": [0], "tensions_N": [0.4, 0.0, 0.0]}, {"locked": [0, 2], "tensions_N": [0.0, 0.3, 0.0]}]
    config = {"kind": "same_shape", "target_sequence": target, "shape_tolerance_m": 1e-4,
              "sequence": [{"locked": [0], "tensions_N": [0.3, 0.0, 0.0]},
                           {"locked": [0, 2], "tensions_N": [0.0, 0.2, 0.0]}]}
    config["cmi_objective"] = "min"  # both phases: the page shows the sequence after the CMI phase
    document, figure = _run(tmp_path, "same-shape", config)
    found = document["result"]
    traces = _frame(figure, _slider(figure)[-1])
    assert _slider(figure) == ["0", "1", "2"]
    np.testing.assert_allclose(_points(traces["tip"])[0], np.array(found["disk_positions_m"][-1]) * 1e3, atol=1e-9)
    assert traces["table"]["tensions [N]"] == ", ".join(f"{v:.4g}" for v in found["tensions_N"][-1])
    assert traces["table"]["tip compliance CMI [m/N]"].startswith(f"{found['cmi_m_N']:.4g}")
    assert len(_points(traces["compliance ellipsoid (10 mN)"])) > 100


def test_plan_without_a_feasible_order_shows_the_closest_one_marked(tmp_path):
    document, figure = _run(tmp_path, "plan", {"kind": "plan", "max_steps": 1, "stiffness": "none",
                                               "target": {"tip_position_m": [0.0, 0.0, 0.3]}}, code=1)
    result = document["result"]
    assert not result["success"] and "out of reach" in result["message"]
    closest = result["alternatives"][0]
    traces = _frame(figure, _slider(figure)[-1])
    assert traces["table"]["answer"] == f"NONE FEASIBLE: the closest candidate is shown ({result['message']})"
    assert traces["table"]["tensions [N]"] == ", ".join(f"{max(v, 0.0):.4g}" for v in closest["tensions_N"][-1])


def test_calibrate_and_same_shape_write_their_pages_without_a_plotting_package(tmp_path):
    """In a fresh interpreter, ``calibrate`` and ``same-shape`` write result.html without importing plotly's or
    matplotlib's package (their figure validation and imports were most of these commands' page time,
    docs/benchmarks.md)."""
    (tmp_path / "s.yaml").write_text(yaml.safe_dump(TINY))
    configs = {
        "calibrate": {"kind": "calibrate", "report_disks": [2, 4],
                      "configurations": {"a": {"sequence": [{"locked": [0], "tensions_N": [0.5, 0.0, 0.0]}]},
                                         "b": {"sequence": [{"locked": [0], "tensions_N": [0.0, 0.5, 0.0]}]}},
                      "synthetic": {"youngs_modulus_Pa": 50.0e9, "angles_deg": [1.0, -2.0, 3.0], "noise_m": 0.0}},
        "same-shape": {"kind": "same_shape", "shape_tolerance_m": 1e-4,
                       "target_sequence": [{"locked": [0], "tensions_N": [0.4, 0.0, 0.0]}],
                       "sequence": [{"locked": [0], "tensions_N": [0.3, 0.0, 0.0]}]},
    }
    calls = []
    for command, config in configs.items():
        (tmp_path / f"{command}.yaml").write_text(yaml.safe_dump({"scenario": "s.yaml", "name": command, **config}))
        calls.append(f"assert main([{command!r}, {str(tmp_path / f'{command}.yaml')!r}, '--out', "
                     f"{str(tmp_path / command)!r}, '--quiet', '--workers', '1', '--no-cache']) == 0")
    code = "\n".join(["import sys, json", "from tdcr_nlp.cli import main", *calls,
                      "print(json.dumps(sorted(sys.modules)))"])
    done = subprocess.run([sys.executable, "-c", code], cwd=ROOT, env=dict(os.environ, PYTHONPATH=str(ROOT)),
                          capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stderr
    loaded = {name.split(".")[0] for name in json.loads(done.stdout.splitlines()[-1])}
    assert "casadi" in loaded and "tdcr_nlp" in loaded  # the scan sees what is imported
    assert not loaded & {"matplotlib", "mpl_toolkits", "plotly", "_plotly_utils", "PIL"}
    for command in configs:
        assert "Plotly.newPlot" in (tmp_path / command / "result.html").read_text()
