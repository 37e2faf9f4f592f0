"""Explorer latency: how long a tension-slider move takes to be answered, solve and redraw, for the seed robot.

Starts ``tdcr-nlp explore configs/paper_case1.yaml`` in-process (the seed robot of docs/model.md section 1), opens
it in headless Chromium (``scripts/install_browser.sh``) and moves tendon 2's slider one notch (0.01 N) at a
time with the keyboard, alternately up and down. In the page, the time runs from the key press to the end of
plotly's redraw of the new shape (``plotly_afterplot``): request, sequence step, compliance, figure, response
and drawing. Prints the median and quartiles, and the server-side sequence-step times.

    python scripts/bench_explorer.py [--moves 60]
"""

from __future__ import annotations

import argparse
import os
import platform
import shutil
import sys
import threading
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from selenium import webdriver  # noqa: E402
from selenium.webdriver.chrome.service import Service  # noqa: E402
from selenium.webdriver.common.by import By  # noqa: E402
from selenium.webdriver.common.keys import Keys  # noqa: E402
from selenium.webdriver.support.ui import WebDriverWait  # noqa: E402

from tdcr_nlp.explorer import ExplorerSession, build_app, make_server  # noqa: E402
from tdcr_nlp.scenario import load_scenario  # noqa: E402

LISTEN = """
window.__keys = []; window.__drawn = [];
document.addEventListener('keydown', () => window.__keys.push(performance.now()), true);
document.querySelector('#scene .js-plotly-plot').on('plotly_afterplot', () => window.__drawn.push(performance.now()));
"""


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--moves", type=int, default=60)
    args = parser.parse_args()
    chromium, driver_path = shutil.which("chromium"), shutil.which("chromedriver")
    if not (chromium and driver_path):
        sys.exit("needs chromium and chromedriver: bash scripts/install_browser.sh")
    session = ExplorerSession(load_scenario(ROOT / "configs" / "paper_case1.yaml"))
    server = make_server(build_app(session), 0)
    threading.Thread(target=server.serve_forever, daemon=True).start()
    options = webdriver.ChromeOptions()
    options.binary_location = chromium
    for argument in ("--headless=new", "--no-sandbox", "--disable-gpu", "--window-size=1400,900"):
        options.add_argument(argument)
    driver = webdriver.Chrome(service=Service(driver_path), options=options)
    try:
        driver.get(f"http://{server.host}:{server.port}/")
        wait = WebDriverWait(driver, 60, poll_frequency=0.002)
        wait.until(lambda d: d.find_elements(By.CSS_SELECTOR, "#scene .js-plotly-plot .main-svg"))
        driver.execute_script(LISTEN)
        handle = driver.find_elements(By.CSS_SELECTOR, "[role=slider]")[1]
        latencies, solves, responses = [], [], []
        for move in range(args.moves):
            drawn_before = driver.execute_script("return window.__drawn.length")
            moves_before = session.moves
            handle.send_keys(Keys.ARROW_RIGHT if move % 2 == 0 else Keys.ARROW_LEFT)
            wait.until(lambda d, moves_before=moves_before, drawn_before=drawn_before: session.moves > moves_before
                       and d.execute_script("return window.__drawn.length") > drawn_before)
            time.sleep(0.05)  # let any further redraw events of this move arrive
            keys, drawn = driver.execute_script("return [window.__keys, window.__drawn]")
            latencies.append(min(t for t in drawn[drawn_before:] if t >= keys[-1]) - keys[-1])
            answered = driver.execute_script(
                "return performance.getEntriesByType('resource').filter(e => e.name.includes('_dash-update-component'))"
                ".map(e => [e.startTime, e.responseEnd])")
            request = [e for e in answered if e[0] >= keys[-1]]
            responses.append((request[0][0] - keys[-1], request[0][1] - request[0][0]) if request else (np.nan, np.nan))
            solves.append(session.current.solve_time_s * 1e3)
    finally:
        driver.quit()
        server.shutdown()
    latencies = np.array(latencies[3:])  # the first moves warm up the page and the solver caches
    solves = np.array(solves[3:])
    responses = np.array(responses[3:])
    print(f"machine: {platform.machine()}, {os.cpu_count()} cores, {platform.processor() or platform.platform()}; "
          f"python {platform.python_version()}; {time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())}")
    print(f"slider move answered (key press -> shape redrawn), {len(latencies)} moves: median "
          f"{np.median(latencies):.1f} ms, quartiles {np.percentile(latencies, 25):.1f} / "
          f"{np.percentile(latencies, 75):.1f} ms, "
          f"max {latencies.max():.1f} ms")
    print(f"of which: key press -> request sent median {np.nanmedian(responses[:, 0]):.1f} ms; request -> response "
          f"received median {np.nanmedian(responses[:, 1]):.1f} ms; the sequence step in it (server) median "
          f"{np.median(solves):.1f} ms, max {solves.max():.1f} ms; the rest is the page's update and WebGL redraw")


if __name__ == "__main__":
    main()
