"""The report page and the explorer in a real browser: headless Chromium (Debian's ``chromium`` and
``chromium-driver``, installed by ``.ci/run`` through ``scripts/install_browser.sh``) driven by selenium.

One browser session for the module. Every test saves screenshots in ``out/browser-screenshots/`` (git-ignored;
the folder is printed with ``-s``): they are for a person to look at, not compared. With
``--readme-screenshots`` (tests/conftest.py) the tests also write the README's two screenshots,
``docs/figures/report_page.png`` (the report of configs/paper_case1.yaml at step 2) and
``docs/figures/explorer_page.png`` (the explorer after three moves):

    python -m pytest -q -m slow tests/test_browser.py --readme-screenshots

Slow (every test here): starting Chromium and rendering each page with its software GL takes 25-40 s of one
test worker, much of it in the browser's own processes (docs/benchmarks.md "Default test suite time, session
2"). The default run checks what the pages hold without a browser: the figure each page embeds is what plotly
writes (test_report.py, test_inverse_report.py, test_study_pages.py) and the explorer's moves, bad input and
export through its callbacks and a served page (test_explorer.py).
"""

from __future__ import annotations

import shutil
import threading
from pathlib import Path

import numpy as np
import pytest
import yaml

pytestmark = pytest.mark.slow

CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")
CHROMEDRIVER = shutil.which("chromedriver")
if not (CHROMIUM and CHROMEDRIVER):
    pytest.skip("Chromium or chromedriver not installed (scripts/install_browser.sh installs them; .ci/run runs it)",
                allow_module_level=True)

from selenium import webdriver  # noqa: E402
from selenium.webdriver.chrome.service import Service  # noqa: E402
from selenium.webdriver.common.action_chains import ActionChains  # noqa: E402
from selenium.webdriver.common.by import By  # noqa: E402
from selenium.webdriver.common.keys import Keys  # noqa: E402
from selenium.webdriver.support.ui import WebDriverWait  # noqa: E402

from tdcr_nlp.analysis.sequence import run_sequence  # noqa: E402
from tdcr_nlp.cli import main  # noqa: E402
from tdcr_nlp.explorer import ExplorerSession, build_app, make_server  # noqa: E402
from tdcr_nlp.loading import Step  # noqa: E402
from tdcr_nlp.scenario import load_scenario, scenario_from_yaml_text  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
CASE1 = ROOT / "configs" / "paper_case1.yaml"
WAIT_S = 60


@pytest.fixture(scope="module")
def browser():
    options = webdriver.ChromeOptions()
    options.binary_location = CHROMIUM
    for argument in ("--headless=new", "--no-sandbox", "--disable-gpu", "--disable-dev-shm-usage",
                     "--window-size=1400,900", "--use-angle=swiftshader", "--enable-unsafe-swiftshader"):
        options.add_argument(argument)
    driver = webdriver.Chrome(service=Service(CHROMEDRIVER), options=options)
    yield driver
    driver.quit()


@pytest.fixture(scope="module")
def screenshots():
    folder = ROOT / "out" / "browser-screenshots"  # out/ is git-ignored; each run overwrites the files
    folder.mkdir(parents=True, exist_ok=True)
    print(f"\nscreenshots in {folder}")
    return folder


@pytest.fixture(scope="module")
def readme_figures(request):
    """The README's figure folder when ``--readme-screenshots`` is given, else None."""
    return ROOT / "docs" / "figures" if request.config.getoption("--readme-screenshots") else None


def _wait(driver, condition, what: str):
    return WebDriverWait(driver, WAIT_S, poll_frequency=0.05).until(lambda d: condition(d), message=what)


# ------------------------------------------------------------------------------------------- report
SCENE_STATE = """
const gd = document.querySelector('.js-plotly-plot');
const rings = name => { const x = Array.from(gd._fullData.find(t => t.name === name).x); let c = 0;
  for (let i = 0; i < x.length; i++) {
    if (Number.isFinite(x[i]) && (i + 1 === x.length || !Number.isFinite(x[i + 1]))) c++;
  }
  return c; };
return {active: gd._fullLayout.sliders[0].active, steps: gd.layout.sliders[0].steps.length,
        disks: rings('disks') + rings('locked disks'), locked: rings('locked disks'),
        table_step: gd.data[gd.data.length - 1].cells.values[1][0]};
"""


def test_report_page_shows_every_disk_and_its_slider_reaches_every_step(browser, screenshots, readme_figures,
                                                                       tmp_path):
    assert main(["solve", str(CASE1), "--out", str(tmp_path), "--quiet", "--no-plots"]) == 0
    scenario = load_scenario(CASE1)
    browser.get((tmp_path / "result.html").as_uri())
    _wait(browser, lambda d: d.execute_script("return !!document.querySelector('.js-plotly-plot .main-svg')"),
          "plot drawn")
    state = browser.execute_script(SCENE_STATE)
    assert state["steps"] == len(scenario.steps) + 1
    assert state["disks"] == scenario.robot.n_disks + 1  # every disk of the robot, base included
    rail = browser.find_element(By.CSS_SELECTOR, ".slider-container .slider-rail-touch-rect")
    width = rail.size["width"]
    expected_locked = [0] + [len(step.locked) for step in scenario.steps]
    for index in range(state["steps"]):  # click the rail where each step sits, as a user does
        fraction = index / (state["steps"] - 1)
        x = int((fraction - 0.5) * (width - 30))
        ActionChains(browser).move_to_element_with_offset(rail, x, 0).click().perform()
        _wait(browser, lambda d, i=index: d.execute_script(SCENE_STATE)["active"] == i, f"slider at step {index}")
        state = _wait(browser,
                      lambda d, i=index: (s := d.execute_script(SCENE_STATE))["table_step"].startswith(str(i)) and s,
                      f"frame of step {index} drawn")
        assert state["disks"] == scenario.robot.n_disks + 1
        assert state["locked"] == expected_locked[index]
        browser.save_screenshot(str(screenshots / f"report_step{index}.png"))
        if readme_figures is not None and index == 2:
            browser.save_screenshot(str(readme_figures / "report_page.png"))


CALIBRATE_STATE = """
const gd = document.querySelector('.js-plotly-plot');
const points = name => Array.from(gd._fullData.find(t => t.name === name).x).filter(Number.isFinite).length;
const values = gd.data[gd.data.length - 1].cells.values[1];
return {active: gd._fullLayout.sliders[0].active, names: gd.layout.sliders[0].steps.map(s => s.args[0][0]),
        measured: points('measured disks'), table: [values[0].split(' ')[0], values[1]]};
"""


def test_calibrate_page_draws_every_configuration_and_its_measured_disks(browser, screenshots, tmp_path):
    """An inverse command's page (written as plain plotly JSON, without plotly's package) in plotly.js: every
    configuration's frames play, the measured disks on each configuration's last step only."""
    from helpers import tiny_scenario

    (tmp_path / "s.yaml").write_text(yaml.safe_dump(tiny_scenario()))
    configurations = {"a": {"sequence": [{"locked": [0], "tensions_N": [0.5, 0.0, 0.0]}]},
                      "b": {"sequence": [{"locked": [0], "tensions_N": [0.3, 0.0, 0.3]},
                                         {"locked": [0, 2], "tensions_N": [0.0, 0.4, 0.0]}]}}
    (tmp_path / "c.yaml").write_text(yaml.safe_dump({
        "scenario": "s.yaml", "name": "tiny_calibrate", "kind": "calibrate", "configurations": configurations,
        "report_disks": [2, 4], "synthetic": {"youngs_modulus_Pa": 50.0e9, "angles_deg": [1.0, -2.0, 3.0]}}))
    assert main(["calibrate", str(tmp_path / "c.yaml"), "--out", str(tmp_path / "out"), "--quiet",
                 "--workers", "1"]) == 0
    browser.get((tmp_path / "out" / "result.html").as_uri())
    _wait(browser, lambda d: d.execute_script("return !!document.querySelector('.js-plotly-plot .main-svg')"),
          "plot drawn")
    state = browser.execute_script(CALIBRATE_STATE)
    assert state["names"] == ["a (fitted): 0", "a (fitted): 1", "b (fitted): 0", "b (fitted): 1", "b (fitted): 2"]
    rows = (tmp_path / "out" / "measurements.csv").read_text().splitlines()[1:]
    measured = {key: sum(row.startswith(f"{key},") for row in rows) for key in configurations}
    assert measured == {"a": 4, "b": 4}  # every disk measured (the report disks are what the fit reports)
    assert state["active"] == 4 and state["measured"] == measured["b"]  # opens on the last step, its measured disks
    for index, name in enumerate(state["names"]):
        browser.execute_script("const gd = document.querySelector('.js-plotly-plot'); Plotly.animate(gd, "
                               "[arguments[0]], {mode: 'immediate', frame: {duration: 0, redraw: true}, "
                               "transition: {duration: 0}});", name)
        last = index + 1 == len(state["names"]) or state["names"][index + 1].endswith(": 0")
        sequence, step = name.split(": ")
        drawn = _wait(browser, lambda d, t=[step, sequence]: (s := d.execute_script(CALIBRATE_STATE))["table"]
                      == t and s, f"frame {name} drawn")  # the table's step (index first) and sequence rows
        assert drawn["measured"] == (measured[name[0]] if last else 0), name
        browser.save_screenshot(str(screenshots / f"calibrate_{index}.png"))


# ----------------------------------------------------------------------------------------- explorer
@pytest.fixture(scope="module")
def explorer():
    session = ExplorerSession(load_scenario(CASE1))
    server = make_server(build_app(session), 0)
    thread = threading.Thread(target=server.serve_forever, daemon=True)
    thread.start()
    yield session, f"http://{server.host}:{server.port}/"
    server.shutdown()
    thread.join(timeout=10)
    server.server_close()


def _text(driver, element_id: str) -> str:
    return driver.find_element(By.ID, element_id).text


def _tip(driver) -> np.ndarray:
    return np.array([float(v) for v in _text(driver, "tip-readout").split()])


def test_explorer_slider_lock_bad_input_and_export(browser, screenshots, readme_figures, explorer):
    session, url = explorer
    scenario = session.scenario
    browser.get(url)
    _wait(browser, lambda d: d.find_elements(By.ID, "tip-readout") and _text(d, "tip-readout"), "page loaded")
    start = _tip(browser)
    np.testing.assert_allclose(start, session.current.tip_position, atol=0)

    # move tendon 2's slider one notch (keyboard on the slider handle); the sliders render after the readout
    _wait(browser, lambda d: len(d.find_elements(By.CSS_SELECTOR, "[role=slider]")) >= 2, "sliders drawn")
    handle = browser.find_elements(By.CSS_SELECTOR, "[role=slider]")[1]
    handle.send_keys(Keys.ARROW_RIGHT)
    _wait(browser, lambda d: "1 moves" in _text(d, "step-count"), "slider move solved")
    sent = session.steps[-1].tensions
    assert sent[1] == pytest.approx(2.46, abs=1e-12) and sent[0] == 0.49 and sent[2] == 0.49
    direct = run_sequence(scenario.robot, [*scenario.steps, Step((0, 8), sent)], scenario.environment,
                          scenario.model, scenario.solver)
    moved = _tip(browser)
    assert np.linalg.norm(moved - start) > 1e-5  # the readout changed ...
    np.testing.assert_allclose(moved, direct.final.tip_position, atol=1e-9, rtol=0)  # ... to run_sequence's tip
    assert "stable" in _text(browser, "stability") and _text(browser, "cmi").startswith("CMI 0.0")
    assert "solve " in _text(browser, "solve-time")
    browser.save_screenshot(str(screenshots / "explorer_slider.png"))

    # bad input: a message in the page, the state kept, the server still answering
    for bad in ("abc", "-1", "nan"):
        box = browser.find_elements(By.CSS_SELECTOR, ".tension-input input, input.tension-input")[0]
        box.send_keys(Keys.CONTROL, "a")  # select the text and type over it, as a user does
        box.send_keys(bad, Keys.ENTER)
        _wait(browser, lambda d, b=bad: repr(b) in _text(d, "message"), f"message for {bad!r}")
        assert "expected" in _text(browser, "message") and "state kept" in _text(browser, "message")
        np.testing.assert_allclose(_tip(browser), moved, atol=0)
    browser.save_screenshot(str(screenshots / "explorer_bad_input.png"))
    assert session.moves == 1

    # engage the tip lock
    browser.find_element(By.XPATH, "//label[contains(., 'disk 16')]//input").click()
    _wait(browser, lambda d: "locked [0, 8, 16]" in _text(d, "step-count"), "lock engaged")
    assert session.current.locked == (0, 8, 16) and _text(browser, "message") == ""

    # then pull tendon 1 by typing a value
    box = browser.find_elements(By.CSS_SELECTOR, ".tension-input input, input.tension-input")[0]
    box.send_keys(Keys.CONTROL, "a")
    box.send_keys("1.25", Keys.ENTER)
    _wait(browser, lambda d: "3 moves" in _text(d, "step-count"), "typed tension solved")
    final = _tip(browser)
    browser.save_screenshot(str(screenshots / "explorer.png"))
    if readme_figures is not None:
        browser.save_screenshot(str(readme_figures / "explorer_page.png"))

    # export: the YAML reproduces the page's tip
    browser.find_element(By.ID, "export").click()
    text = _wait(browser, lambda d: _text(d, "export-yaml"), "exported YAML")
    exported = scenario_from_yaml_text(text, source="exported")
    assert [s.locked for s in exported.steps][-3:] == [(0, 8), (0, 8, 16), (0, 8, 16)]
    assert yaml.safe_load(text)["sequence"][-1]["tensions_N"] == [1.25, sent[1], 0.49]
    replay = run_sequence(exported.robot, exported.steps, exported.environment, exported.model, exported.solver)
    np.testing.assert_allclose(replay.final.tip_position, final, atol=1e-9, rtol=0)
    browser.save_screenshot(str(screenshots / "explorer_export.png"))
