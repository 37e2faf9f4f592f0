"""The explorer's session (no browser): moves are sequence steps, bad input keeps the state, the export
reproduces the moves through ``tdcr-nlp solve``."""

from __future__ import annotations

import json
import math
import re
from functools import cache
from pathlib import Path

import numpy as np
import pytest

from helpers import default_sigint

from tdcr_nlp.analysis.sequence import run_sequence
from tdcr_nlp.cli import main
from tdcr_nlp.explorer import ExplorerSession, parse_tension, readouts
from tdcr_nlp.loading import Step
from tdcr_nlp.scenario import load_scenario

ROOT = Path(__file__).resolve().parents[1]
CASE1 = ROOT / "configs" / "paper_case1.yaml"


@cache
def _scenario():
    return load_scenario(CASE1)


def test_session_starts_where_the_scenario_ends():
    session = ExplorerSession(_scenario())
    direct = run_sequence(_scenario().robot, _scenario().steps, _scenario().environment, _scenario().model)
    np.testing.assert_allclose(session.current.tip_position, direct.final.tip_position, atol=1e-12)
    assert session.tensions == (0.49, 2.45, 0.49) and session.locked == (0, 8)
    assert session.cmi == pytest.approx(0.09234, rel=1e-3)


def test_a_move_is_a_sequence_step_and_the_export_reproduces_it(tmp_path):
    scenario = _scenario()
    session = ExplorerSession(scenario)
    assert session.move((0.49, 2.9, 0.8), (0, 8)).accepted
    assert session.move((0.49, 2.9, 0.8), (0, 8, 16)).accepted  # engage the tip lock
    assert session.move((1.5, 0.49, 0.49), (0, 16)).accepted  # release disk 8, pull tendon 1
    assert session.moves == 3 and session.current.locked == (0, 16)
    steps = list(scenario.steps) + [Step((0, 8), (0.49, 2.9, 0.8)), Step((0, 8, 16), (0.49, 2.9, 0.8)),
                                    Step((0, 16), (1.5, 0.49, 0.49))]
    direct = run_sequence(scenario.robot, steps, scenario.environment, scenario.model, scenario.solver)
    assert direct.success
    np.testing.assert_allclose(session.current.tip_position, direct.final.tip_position, atol=1e-9, rtol=0)
    exported = tmp_path / "explored.yaml"
    exported.write_text(session.export_yaml())
    assert len(load_scenario(exported).steps) == 5
    assert main(["solve", str(exported), "--out", str(tmp_path / "out"), "--quiet", "--no-plots", "--no-cache"]) == 0
    document = json.loads((tmp_path / "out" / "result.json").read_text())
    np.testing.assert_allclose(document["steps"][-1]["tip_position_m"], session.current.tip_position, atol=1e-9, rtol=0)


@pytest.mark.parametrize("text", ["abc", "-0.5", "nan", "inf", ""])
def test_bad_tension_text_is_refused_with_a_message(text):
    value, problem = parse_tension(text, "tendon 2")
    assert value is None and problem.startswith("tendon 2: expected") and repr(text) in problem


def test_bad_move_keeps_the_last_good_state():
    session = ExplorerSession(_scenario())
    before = session.current
    for tensions in [(0.49, math.nan, 0.49), (0.49, -1.0, 0.49), (0.49, 2.45)]:
        outcome = session.move(tensions, (0, 8))
        assert not outcome.accepted and "state kept" in outcome.message
    outcome = session.move((0.49, 2.45, 0.49), (0, 5))  # disk 5 has no lock mechanism
    assert not outcome.accepted and "locks: expected disks among [0, 8, 16]; found [5]" in outcome.message
    assert session.current is before and session.moves == 0
    texts = readouts(session, outcome, 0.01)
    assert [float(v) for v in texts["tip-readout"].split()] == before.tip_position.tolist()


def test_explore_refuses_an_invalid_scenario_with_exit_2(tmp_path, capsys):
    bad = tmp_path / "bad.yaml"
    bad.write_text(CASE1.read_text().replace("n_disks: 16", "n_disks: -3").replace("locked: [0, 8]", "locked: [0, 9]"))
    assert main(["explore", str(bad), "--port", "0"]) == 2
    captured = capsys.readouterr()
    err = captured.err
    assert "robot.n_disks: expected an integer in 1..64 (the largest robot the model is built for); found -3" in err
    assert "2 problems" in err and "sequence[1].locked[1]: expected one of robot.lock_disks [0, 8, 16]; found 9" in err
    assert "http://" not in captured.out  # nothing served: no URL printed


def test_explore_command_serves_on_localhost_prints_its_url_and_stops_on_ctrl_c():
    import os
    import signal
    import subprocess
    import sys
    import urllib.request

    # PYTHONFAULTHANDLER: a process that does not stop is sent SIGABRT below, and then prints every thread's stack
    env = dict(os.environ, PYTHONPATH=str(ROOT), PYTHONFAULTHANDLER="1")
    process = subprocess.Popen([sys.executable, "-m", "tdcr_nlp.cli", "explore", str(CASE1), "--port", "0",
                                "--no-cache"],
                               stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env,
                               preexec_fn=default_sigint)
    try:
        line = process.stdout.readline()
        match = re.search(r"http://(127\.0\.0\.1):(\d+)/", line)
        assert match, line + process.stderr.read() if process.poll() is not None else line
        with urllib.request.urlopen(match.group(0), timeout=30) as response:
            assert response.status == 200 and "explore paper_case1" in response.read().decode()
    finally:
        process.send_signal(signal.SIGINT)
        try:
            _, err = process.communicate(timeout=30)  # reads both pipes, so a chatty process cannot block on them
        except subprocess.TimeoutExpired:
            process.send_signal(signal.SIGABRT)
            _, err = process.communicate(timeout=30)
            raise AssertionError(f"explore did not stop within 30 s of SIGINT; its threads:\n{err}") from None
    assert process.returncode == 130, err
    assert "Traceback" not in err and err.strip().startswith("interrupted while serving"), err


def test_a_step_that_does_not_converge_is_refused_and_the_state_kept():
    import dataclasses

    session = ExplorerSession(_scenario())
    before = session.current

    def failing_step(previous, step, index, environment, first):
        return dataclasses.replace(previous, index=index, success=False, message="no equilibrium (forced)")

    session.runner.step = failing_step
    outcome = session.move((0.49, 3.5, 0.49), (0, 8))
    assert not outcome.accepted and "did not converge, state kept: no equilibrium (forced)" in outcome.message
    assert session.current is before and session.moves == 0 and len(session.steps) == 2


def test_export_keeps_the_point_loads_of_the_scenario(tmp_path):
    scenario = load_scenario(ROOT / "configs" / "bend_tip_load.yaml")
    session = ExplorerSession(scenario)
    assert session.move((1.9, 0.0, 0.0), (0,)).accepted
    exported = tmp_path / "explored.yaml"
    exported.write_text(session.export_yaml())
    replay = load_scenario(exported)
    assert replay.steps[-1].loads == scenario.steps[-1].loads and replay.steps[-1].tensions == (1.9, 0.0, 0.0)
    result = run_sequence(replay.robot, replay.steps, replay.environment, replay.model, replay.solver)
    np.testing.assert_allclose(result.final.tip_position, session.current.tip_position, atol=1e-9, rtol=0)


def _page_request(app, session, tensions, typed, locks, changed: str) -> dict:
    """POST one change to the page's callback as the browser does (Dash's update request); the answer by id."""
    n = len(tensions)
    slider = [{"id": {"index": k, "role": "tension-slider"}, "property": "value", "value": tensions[k]}
              for k in range(n)]
    boxes = [{"id": {"index": k, "role": "tension-input"}, "property": "value", "value": typed[k]} for k in range(n)]
    names = list(readouts(session, None, 0.0))
    outputs = [{"id": "scene", "property": "figure"}, [{"id": s["id"], "property": "value"} for s in slider],
               [{"id": b["id"], "property": "value"} for b in boxes], {"id": "locks", "property": "value"},
               {"id": "message", "property": "children"}, *[{"id": name, "property": "children"} for name in names]]
    body = {"output": next(key for key in app.callback_map if key.startswith("..scene.")),
            "outputs": outputs, "inputs": [slider, boxes, {"id": "locks", "property": "value", "value": list(locks)}],
            "changedPropIds": [changed], "state": []}
    response = app.server.test_client().post("/_dash-update-component", json=body)
    assert response.status_code in (200, 204), response.get_data(as_text=True)
    answer = response.get_json() or {}
    return {key: value.get("children", value.get("figure")) for key, value in answer.get("response", {}).items()}


def test_the_page_answers_bad_input_with_a_message_and_keeps_serving():
    """Without a browser: the page's own requests (Flask test client) with text, negative and NaN tensions get a
    message, no new figure and the tip unchanged; the next good value is solved as usual."""
    from tdcr_nlp.explorer import build_app

    session = ExplorerSession(_scenario())
    app = build_app(session)
    tensions = list(session.tensions)
    typed = [f"{t:.12g}" for t in tensions]
    tip = readouts(session, None, 0.0)["tip-readout"]
    box = '{"index":1,"role":"tension-input"}.value'
    for bad in ("abc", "-1", "nan"):
        answer = _page_request(app, session, tensions, typed[:1] + [bad] + typed[2:], session.locked, box)
        assert answer["message"] == f"tendon 2: expected {'a' if bad == 'abc' else 'a finite'} tension >= 0 N; " \
                                    f"found {bad!r} (state kept)"
        assert "scene" not in answer and answer["tip-readout"] == tip and session.moves == 0
    answer = _page_request(app, session, tensions, typed[:1] + ["2.5"] + typed[2:], session.locked, box)
    assert answer["message"] == "" and session.moves == 1 and session.tensions[1] == 2.5 and answer["scene"]["data"]
    direct = run_sequence(session.scenario.robot, [*session.scenario.steps, Step((0, 8), (0.49, 2.5, 0.49))],
                          session.scenario.environment, session.scenario.model, session.scenario.solver)
    np.testing.assert_allclose([float(v) for v in answer["tip-readout"].split()], direct.final.tip_position,
                               atol=1e-9, rtol=0)
