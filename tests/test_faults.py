"""Fault corpus: hostile but fair input, damaged caches, unusable outputs, interrupts, crashes.

Every case runs the command line and checks the exit code of the contract (0 ok, 1 not converged, 2 invalid
input or output path, 3 internal error, 130 interrupted), that no traceback is printed, that the message names
the problem, and what is on disk afterwards. Most cases call ``tdcr_nlp.cli.main`` in-process (fast); a few run
``python -m tdcr_nlp.cli`` as a subprocess, where tracebacks, signals and exit codes are real.
"""

from __future__ import annotations

import contextlib
import io
import hashlib
import json
import math
import os
import shutil
import signal
import stat
import subprocess
import sys
import time
import zlib
from pathlib import Path

import numpy as np
import pytest
import yaml

from helpers import default_sigint, long_case1, tiny_scenario

from tdcr_nlp.solve import disk_cache
from tdcr_nlp import errors
from tdcr_nlp.cli import main
from tdcr_nlp.entry import START_INTERRUPTED
from tdcr_nlp.errors import ModelError, TdcrError
from tdcr_nlp.loading import Environment, PointWrench, Step
from tdcr_nlp.robot import RodSet, Robot, Tendon, seed_robot

ROOT = Path(__file__).resolve().parents[1]
TRACEBACK = "Traceback (most recent call last)"

TINY = tiny_scenario(sequence=[
    {"locked": [0], "tensions_N": [0.5, 0.0, 0.0]},
    {"locked": [0, 2], "tensions_N": [0.1, 0.4, 0.0]},
])


def edited(change) -> dict:
    data = json.loads(json.dumps(TINY))
    change(data)
    return data


def write_yaml(path: Path, data) -> Path:
    path.write_text(yaml.safe_dump(data) if not isinstance(data, str) else data)
    return path


def run_cli(args: list[str]) -> tuple[int, str, str]:
    """``tdcr_nlp.cli.main(args)`` in-process; returns ``(exit code, stdout, stderr)``."""
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        code = main(args)
    return code, out.getvalue(), err.getvalue()


def run_subprocess(args: list[str], env: dict | None = None, **kwargs) -> subprocess.CompletedProcess:
    """``python -m tdcr_nlp.cli ARGS`` importing this checkout."""
    environment = {**os.environ, "PYTHONPATH": str(ROOT), "OPENBLAS_NUM_THREADS": "1", **(env or {})}
    return subprocess.run([sys.executable, "-m", "tdcr_nlp.cli", *args], cwd=ROOT, env=environment,
                          capture_output=True, text=True, timeout=300, **kwargs)


@pytest.fixture(autouse=True)
def own_cache(tmp_path, monkeypatch):
    """Every case gets its own cache folder (and a fresh in-memory build cache)."""

    monkeypatch.setenv("TDCR_NLP_CACHE", str(tmp_path / "cache"))
    disk_cache._CACHES.clear()
    disk_cache._WARNED.clear()
    forget_builds()
    yield
    disk_cache.set_build_cache(None)
    disk_cache.set_disabled(False)
    forget_builds()


def forget_builds() -> None:
    """Drop the in-memory build caches, so that the next run goes to the disk cache."""
    from tdcr_nlp.model.problem import build_core, build_statics_problem

    build_core.cache_clear()
    build_statics_problem.cache_clear()


# ------------------------------------------------------------------------------------ the corpus table
def _scenario(change):
    def setup(tmp: Path) -> list[str]:
        return ["solve", str(write_yaml(tmp / "s.yaml", edited(change))), "--out", str(tmp / "out"), "--no-plots",
                "--no-cache"]

    return setup


def _text(text: str | bytes, command: tuple[str, ...] = ("validate",)):
    def setup(tmp: Path) -> list[str]:
        path = tmp / "s.yaml"
        path.write_bytes(text if isinstance(text, bytes) else text.encode())
        return [*command, str(path)]

    return setup


def _set(*keys_and_value):
    *keys, value = keys_and_value

    def change(data):
        target = data
        for key in keys[:-1]:
            target = target[key]
        target[keys[-1]] = value

    return change


def _out_is_file(tmp: Path) -> list[str]:
    (tmp / "taken").write_text("mine")
    return ["solve", str(write_yaml(tmp / "s.yaml", TINY)), "--out", str(tmp / "taken"), "--no-cache"]


def _out_under_file(tmp: Path) -> list[str]:
    (tmp / "taken").write_text("mine")
    return ["solve", str(write_yaml(tmp / "s.yaml", TINY)), "--out", str(tmp / "taken" / "sub"), "--no-cache"]


def _result_is_folder(tmp: Path) -> list[str]:
    (tmp / "out" / "result.json").mkdir(parents=True)
    return ["solve", str(write_yaml(tmp / "s.yaml", TINY)), "--out", str(tmp / "out"), "--no-cache"]


def _study(change):
    def setup(tmp: Path) -> list[str]:
        write_yaml(tmp / "s.yaml", TINY)
        data = {"kind": "lock_position_compliance", "scenario": "s.yaml", "d_values": [1, 2]}
        change(data)
        return ["study", str(write_yaml(tmp / "study.yaml", data)), "--out", str(tmp / "out"), "--no-cache"]

    return setup


def _inverse(command: str, data: dict, csv_text: str | None = None):
    def setup(tmp: Path) -> list[str]:
        write_yaml(tmp / "s.yaml", TINY)
        if csv_text is not None:
            (tmp / "data.csv").write_text(csv_text)
        return [command, str(write_yaml(tmp / "inverse.yaml", {"scenario": "s.yaml", **data})), "--out",
                str(tmp / "out")]

    return setup


def _endless(command: str):
    def setup(tmp: Path) -> list[str]:
        (tmp / "s.yaml").symlink_to("/dev/zero")
        return [command, str(tmp / "s.yaml"), *(["--out", str(tmp / "out")] if command == "solve" else [])]

    return setup


def _endless_csv(tmp: Path) -> list[str]:
    setup = _inverse("same-shape", SAME_SHAPE)
    (tmp / "data.csv").symlink_to("/dev/zero")
    return setup(tmp)


CALIBRATE = {"kind": "calibrate", "configurations": {"a": {"sequence": [{"locked": [0], "tensions_N": [0.5, 0, 0]}]},
                                                     "b": {"sequence": [{"locked": [0], "tensions_N": [0, 0.5, 0]}]}},
             "holdout": ["b"]}
CSV_HEADER = "config_id,disk,x_m,y_m,z_m\n"
GOOD_ROWS = "".join(f"a,{d},0.0,0.0,{0.025 * d}\n" for d in range(5))
TARGET_ROWS = "disk,x_m,y_m,z_m\n" + "".join(f"{d},0.0,0.0,{0.025 * d}\n" for d in range(5))
SAME_SHAPE = {"kind": "same_shape", "sequence": [{"locked": [4], "tensions_N": [0.5, 0, 0]}], "target_csv": "data.csv"}
PLAN = {"kind": "plan", "target": {"tip_position_m": [0.01, 0.0, 0.09]}}

# (id, setup(tmp) -> argv, exit code, words the message must contain, files that must not exist afterwards)
CORPUS = [
    # 3. output paths: checked before solving, nothing solved or written
    ("out-is-a-file", _out_is_file, 2, ["expected a folder", "existing file"], []),
    ("out-under-a-file", _out_under_file, 2, ["is a file"], []),
    ("result-json-is-a-folder", _result_is_folder, 2, ["result.json", "folder"], []),
    # 4. bounds where the program cannot work, with the bound in the message
    ("n-disks-100", _scenario(_set("robot", "n_disks", 100)), 2, ["robot.n_disks", "1..64", "100"], ["out"]),
    ("n-disks-1000", _scenario(_set("robot", "n_disks", 1000)), 2, ["robot.n_disks", "1..64"], ["out"]),
    ("n-disks-1e29", _scenario(_set("robot", "n_disks", 10**29)), 2, ["robot.n_disks", "1..64"], ["out"]),
    ("rod-points-100000", _scenario(_set("model", "rod_points", 100000)), 2, ["model.rod_points", "1..100"], ["out"]),
    ("tension-1e308", _scenario(lambda d: d["sequence"][0].update(tensions_N=[1e308, 0.0, 0.0])), 2,
     ["sequence[0].tensions_N[0]", "1e+06"], ["out"]),
    ("length-1e308", _scenario(_set("robot", "length_m", 1e308)), 2, ["robot.length_m", "1000"], ["out"]),
    ("length-1e-308", _scenario(_set("robot", "length_m", 1e-308)), 2, ["robot.length_m", "1e-06"], ["out"]),
    ("modulus-1e308", _scenario(lambda d: d["robot"]["backbone"].update(youngs_modulus_Pa=1e308)), 2,
     ["youngs_modulus_Pa", "1e+13"], ["out"]),
    ("tolerance-1e-300", _scenario(_set("solver", {"tolerance": 1e-300})), 2,
     ["solver.tolerance", "1e-14", "double-precision"], ["out"]),
    ("study-tension-inf", _study(_set("tension_N", float("inf"))), 2, ["tension_N", "finite"], ["out"]),
    ("study-d-out-of-range-and-schema", _study(lambda d: d.update(d_values=[0, 9], tension_N=-1.0)), 2,
     ["d_values[0]", ">= 1", "d_values[1]", "1..3", "tension_N"], ["out"]),
    # 5. YAML reader
    ("nul-byte", _text(b"name: a\x00b\n"), 2, ["control character", "#x0000"], []),
    ("nesting-500-flow", _text("a: " + "[" * 500 + "]" * 500 + "\n"), 2, ["nesting", "50"], []),
    ("nesting-500-block", _text("".join("  " * i + f"k{i}:\n" for i in range(500)) + "  " * 500 + "v\n"), 2,
     ["nesting", "50"], []),
    # 6. CSV files of inverse configs: file, row, column
    ("calibrate-missing-csv", _inverse("calibrate", {**CALIBRATE, "measurements_csv": "none.csv"}), 2,
     ["measurements_csv", "no file"], ["out"]),
    ("calibrate-nan-cell", _inverse("calibrate", {**CALIBRATE, "measurements_csv": "data.csv"},
                                    CSV_HEADER + GOOD_ROWS.replace("a,3,0.0", "a,3,nan")), 2,
     ["row 5", "column x_m", "'nan'"], ["out"]),
    ("calibrate-inf-cell", _inverse("calibrate", {**CALIBRATE, "measurements_csv": "data.csv"},
                                    CSV_HEADER + GOOD_ROWS.replace("a,2,0.0", "a,2,inf")), 2,
     ["row 4", "column x_m", "'inf'"], ["out"]),
    ("calibrate-unknown-config", _inverse("calibrate", {**CALIBRATE, "measurements_csv": "data.csv"},
                                          CSV_HEADER + GOOD_ROWS.replace("a,1,", "zz,1,")), 2,
     ["row 3", "column config_id", "'zz'"], ["out"]),
    ("same-shape-missing-column", _inverse("same-shape", SAME_SHAPE, TARGET_ROWS.replace("z_m", "zz")), 2,
     ["target_csv", "row 1", "missing z_m"], ["out"]),
    ("same-shape-disk-99", _inverse("same-shape", SAME_SHAPE, TARGET_ROWS + "99,0,0,0\n"), 2,
     ["row 7", "column disk", "0..4", "99"], ["out"]),
    ("same-shape-disk-minus-1", _inverse("same-shape", SAME_SHAPE, TARGET_ROWS.replace("\n4,", "\n-1,")), 2,
     ["column disk", "-1"], ["out"]),
    ("same-shape-missing-disk",
     _inverse("same-shape", SAME_SHAPE,
              "".join(line for line in TARGET_ROWS.splitlines(True) if not line.startswith("3,"))), 2,
     ["every disk", "disk(s) 3"], ["out"]),
    # 8. smaller
    ("locked-repeated", _scenario(lambda d: d["sequence"][1].update(locked=[0, 2, 2])), 2,
     ["sequence[1].locked", "distinct", "[2] repeated"], ["out"]),
    ("plan-lock-without-mechanism", _inverse("plan", {**PLAN, "lock_disks": [0, 3]}), 2,
     ["lock_disks", "found 3"], ["out"]),
    ("plan-zero-direction", _inverse("plan", {"kind": "plan", "target": {"tip_direction": [0.0, 0.0, 0.0]}}), 2,
     ["target.tip_direction", "nonzero"], ["out"]),
    ("same-shape-lock-without-mechanism",
     _inverse("same-shape", {**SAME_SHAPE, "sequence": [{"locked": [3], "tensions_N": [0.5, 0, 0]}]}, TARGET_ROWS), 2,
     ["sequence[0].locked", "lock_disks", "found 3"], ["out"]),
    ("calibrate-report-disks", _inverse("calibrate", {**CALIBRATE, "measurements_csv": "data.csv",
                                                      "report_disks": [99, -3]}, CSV_HEADER + GOOD_ROWS), 2,
     ["report_disks[0]", "report_disks[1]", "1..4"], ["out", "out/measurements.csv"]),
    # 9. inputs that never end (a device such as /dev/zero): read up to a cap, never into all memory
    ("scenario-is-dev-zero", _endless("validate"), 2, ["at most 10 MB"], []),
    ("solve-scenario-is-dev-zero", _endless("solve"), 2, ["at most 10 MB"], ["out"]),
    ("target-csv-is-dev-zero", _endless_csv, 2, ["target_csv", "more than 64 MB"], ["out"]),
    # the rest of the contract
    ("missing-file", lambda tmp: ["solve", str(tmp / "nope.yaml"), "--out", str(tmp / "out")], 2,
     ["expected a readable file"], ["out"]),
    ("bad-subcommand-argument", lambda tmp: ["cache", "drop"], 2, [], []),
]


@pytest.mark.parametrize("setup, code, words, absent", [c[1:] for c in CORPUS], ids=[c[0] for c in CORPUS])
def test_fault_corpus(tmp_path, setup, code, words, absent):
    args = setup(tmp_path)
    try:
        got, out, err = run_cli(args)
    except SystemExit as exit_:  # argparse usage errors exit 2 by themselves
        got, out, err = exit_.code, "", ""
    text = out + err
    assert got == code, text
    assert TRACEBACK not in text
    for word in words:
        assert word in text, (word, text)
    for name in absent:
        assert not (tmp_path / name).exists(), name
    assert not list(tmp_path.rglob(".tmp_*")), "a temporary file was left behind"


def test_output_checks_leave_what_was_there(tmp_path):
    args = _out_is_file(tmp_path)
    assert run_cli(args)[0] == 2
    assert (tmp_path / "taken").read_text() == "mine"


@pytest.mark.skipif(hasattr(os, "geteuid") and os.geteuid() == 0, reason="root may write into read-only folders")
def test_read_only_out_is_exit_2_before_solving(tmp_path):
    folder = tmp_path / "ro"
    folder.mkdir()
    folder.chmod(stat.S_IRUSR | stat.S_IXUSR)
    try:
        code, out, err = run_cli(["solve", str(write_yaml(tmp_path / "s.yaml", TINY)), "--out", str(folder),
                                  "--no-cache"])
    finally:
        folder.chmod(stat.S_IRWXU)
    assert code == 2 and "cannot write" in err and "rest" not in out


# ------------------------------------------------------------------------ solves: absurd but finite, outputs
def test_absurd_but_allowed_values_solve_or_fail_cleanly(tmp_path):
    """Tensions at the bound (1e6 N) and a micrometre robot: a result (exit 0 or 1), never a traceback."""
    for i, change in enumerate([lambda d: d["sequence"][0].update(tensions_N=[1e6, 1e6, 0.0]),
                                _set("robot", "length_m", 1e-6)]):
        out = tmp_path / f"out{i}"
        code, stdout, stderr = run_cli(["solve", str(write_yaml(tmp_path / f"s{i}.yaml", edited(change))), "--out",
                                        str(out), "--no-plots", "--no-cache"])
        assert code in (0, 1) and TRACEBACK not in stdout + stderr
        document = json.loads((out / "result.json").read_text())
        assert document["success"] == (code == 0)


def test_write_failure_after_the_solve_keeps_the_results(tmp_path, monkeypatch):
    import tdcr_nlp.results_io as results_io

    real = results_io.write_json

    def failing(path, document):
        if Path(path).parent == tmp_path / "out":
            raise PermissionError(13, "Permission denied", str(path))
        return real(path, document)

    monkeypatch.setattr(results_io, "write_json", failing)
    monkeypatch.setattr("tempfile.tempdir", str(tmp_path / "fallback"))
    (tmp_path / "fallback").mkdir()
    code, out, err = run_cli(["solve", str(write_yaml(tmp_path / "s.yaml", TINY)), "--out", str(tmp_path / "out"),
                              "--no-plots", "--no-cache"])
    assert code == 2 and TRACEBACK not in err
    assert f"cannot write {tmp_path / 'out' / 'result.json'}" in err
    kept = list((tmp_path / "fallback").glob("tdcr_nlp_*result.json"))
    assert len(kept) == 1 and str(kept[0]) in err
    assert len(json.loads(kept[0].read_text())["steps"]) == 2


def test_rerun_into_one_out_removes_stale_figures_and_files_are_0644_like(tmp_path):
    out = tmp_path / "out"
    out.mkdir()
    for name in ("shape_step1.png", "shape_step2.png", "shape_step3.png"):
        (out / name).write_bytes(b"old")
    code, _, _ = run_cli(["solve", str(write_yaml(tmp_path / "s.yaml", TINY)), "--out", str(out), "--no-plots",
                          "--no-cache"])
    assert code == 0
    assert not list(out.glob("shape_step*.png"))  # none of this run's: the old ones would contradict result.json
    umask = os.umask(0)
    os.umask(umask)
    assert stat.S_IMODE((out / "result.json").stat().st_mode) == 0o666 & ~umask


def test_internal_error_is_exit_3_with_one_line_and_debug_shows_the_traceback(tmp_path, monkeypatch):
    import tdcr_nlp.analysis.sequence as sequence

    def broken(self, *args, **kwargs):
        raise ValueError("something inside broke")

    monkeypatch.setattr(sequence.SequenceRunner, "step", broken)
    args = ["solve", str(write_yaml(tmp_path / "s.yaml", TINY)), "--out", str(tmp_path / "out"), "--no-plots",
            "--no-cache"]
    code, out, err = run_cli(args)
    assert code == 3 and TRACEBACK not in err
    lines = [line for line in err.splitlines() if line.strip()]
    assert len(lines) == 1 and "ValueError: something inside broke" in lines[0] and "--debug" in lines[0]
    kept = json.loads((tmp_path / "out" / "result.json").read_text())  # the rest state was solved: kept
    assert kept["rest_state"]["success"] and kept["steps"][0]["solved"] is False
    assert "internal error" in kept["steps"][0]["message"]
    code, out, err = run_cli(args + ["--debug"])
    assert code == 3 and TRACEBACK in err


def test_validate_checks_every_file_after_a_bad_one(tmp_path):
    bad = tmp_path / "bad.yaml"
    bad.write_bytes(b"\x00")
    good = write_yaml(tmp_path / "good.yaml", TINY)
    code, out, err = run_cli(["validate", str(bad), str(good)])
    assert code == 2 and f"{good}: ok" in out and str(bad) in err


def test_validate_reports_a_crash_and_goes_on(tmp_path, monkeypatch):
    import tdcr_nlp.scenario as scenario

    real = scenario.load_scenario

    def load(path):
        if Path(path).name == "a.yaml":
            raise RecursionError("maximum recursion depth exceeded")
        return real(path)

    monkeypatch.setattr(scenario, "load_scenario", load)
    first, second = write_yaml(tmp_path / "a.yaml", TINY), write_yaml(tmp_path / "b.yaml", TINY)
    code, out, err = run_cli(["validate", str(first), str(second)])
    assert code == 3 and f"{second}: ok" in out and "RecursionError" in err and TRACEBACK not in err


# ---------------------------------------------------------------------------------------- interrupts
def test_interrupt_in_a_step_exits_130_and_keeps_the_finished_steps(tmp_path, monkeypatch):
    import tdcr_nlp.analysis.sequence as sequence

    real = sequence.SequenceRunner.step

    def step(self, previous, step_, index, *args, **kwargs):
        if index == 2:
            raise KeyboardInterrupt
        return real(self, previous, step_, index, *args, **kwargs)

    monkeypatch.setattr(sequence.SequenceRunner, "step", step)
    code, out, err = run_cli(["solve", str(write_yaml(tmp_path / "s.yaml", TINY)), "--out", str(tmp_path / "out"),
                              "--no-plots", "--no-cache"])
    assert code == 130 and TRACEBACK not in err
    assert err.strip().splitlines() == [err.strip()]  # one line
    assert "interrupted while solving step 2 of 2" in err and "1 finished step kept" in err
    document = json.loads((tmp_path / "out" / "result.json").read_text())
    assert document["steps"][0]["success"] and document["steps"][1]["solved"] is False
    assert document["steps"][1]["message"] == "not solved: interrupted"
    page = (tmp_path / "out" / "result.html").read_text()  # the finished steps' page, beside result.json
    assert err.strip().endswith("result.json and result.html")
    assert '"name":"1"' in page and '"name":"2"' not in page  # the slider's frames: the rest state and step 1


def test_interrupt_that_casadi_turns_into_an_error_is_raised_again(monkeypatch):
    """CasADi reports a Ctrl-C inside its rootfinder as a RuntimeError: not a failed attempt (which would go on
    to the fallback chain), an interrupt."""
    from tdcr_nlp.model.problem import ModelOptions, build_statics_problem
    from tdcr_nlp.solve.backends import NewtonSolver

    problem = build_statics_problem(seed_robot(n_disks=1, lock_disks=(0,)), ModelOptions(rod_points=1), ())

    def interrupted(self, problem, x0, p):
        raise RuntimeError("Error in Function::call for 'rf' [Newton] at .../function.cpp:514:\nKeyboardInterrupt")

    monkeypatch.setattr(NewtonSolver, "_run", interrupted)
    with pytest.raises(KeyboardInterrupt):
        NewtonSolver().attempt(problem, np.zeros(problem.n_x), problem.parameters(tensions=np.zeros(3)))


def test_interrupt_that_ipopt_absorbs_is_raised_again(monkeypatch):
    """IPOPT turns a Ctrl-C into a failed return status; the counted SIGINT says it was an interrupt."""
    from tdcr_nlp.model.problem import ModelOptions, build_statics_problem
    from tdcr_nlp.solve.backends import IpoptSolver

    problem = build_statics_problem(seed_robot(n_disks=1, lock_disks=(0,)), ModelOptions(rod_points=1), ())
    solver = IpoptSolver()

    def absorbed(self, problem, x0, p):
        errors._INTERRUPTS[0] += 1  # what count_interrupt records when SIGINT arrives inside IPOPT
        return x0, 3, "NonIpopt_Exception_Thrown"

    monkeypatch.setattr(IpoptSolver, "_run", absorbed)
    p = problem.parameters(tensions=np.zeros(3))
    with pytest.raises(KeyboardInterrupt):
        solver.attempt(problem, np.zeros(problem.n_x), p)


def test_sigint_stops_a_real_run_with_one_line_and_exit_130(tmp_path):
    """A real SIGINT in the middle of a run (seed case 1 with three more steps, empty build cache): sent when the
    first built model appears in the cache, so it lands while the run goes on (two more models to build), not by
    timing: exit 130, one line, no traceback."""
    cache = tmp_path / "c"
    env = {**os.environ, "PYTHONPATH": str(ROOT), "OPENBLAS_NUM_THREADS": "1", "TDCR_NLP_CACHE": str(cache)}
    process = subprocess.Popen([sys.executable, "-m", "tdcr_nlp", "solve", str(long_case1(tmp_path)),
                                "--out", str(tmp_path / "out"), "--no-plots"], cwd=ROOT, env=env,
                               stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, preexec_fn=default_sigint)
    deadline = time.monotonic() + 120.0
    while not (cache / "functions").exists() and process.poll() is None and time.monotonic() < deadline:
        time.sleep(0.005)
    process.send_signal(signal.SIGINT)
    out, err = process.communicate(timeout=120)
    if process.returncode == 0:
        pytest.skip("the run finished before the signal arrived")
    assert process.returncode == 130, err
    assert TRACEBACK not in err and len(err.strip().splitlines()) == 1 and err.startswith("interrupted while"), err


# The entry point run with a Ctrl-C delivered the moment its start-up handler is installed, i.e. before the
# command line's heavy imports: the window a real Ctrl-C hits only by timing.
SIGINT_AT_START = """
import os, signal
import tdcr_nlp.entry as entry

install = signal.signal


def install_then_interrupt(signum, handler):
    previous = install(signum, handler)
    if handler is entry.interrupted_while_starting:
        os.kill(os.getpid(), signal.SIGINT)
    return previous


signal.signal = install_then_interrupt
entry.console_main()
"""


def test_sigint_while_the_command_starts_exits_130_with_one_line(tmp_path):
    """A Ctrl-C while numpy, CasADi and the package are still being imported: exit 130, one line, nothing
    written (the entry point's start-up handler)."""
    env = {**os.environ, "PYTHONPATH": str(ROOT), "OPENBLAS_NUM_THREADS": "1", "TDCR_NLP_CACHE": str(tmp_path / "c")}
    command = [sys.executable, "-c", SIGINT_AT_START, "solve", "x.yaml", "--out", str(tmp_path / "out")]
    process = subprocess.Popen(command, cwd=ROOT, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    out, err = process.communicate(timeout=120)
    assert process.returncode == 130, err
    assert err.strip() == START_INTERRUPTED and TRACEBACK not in err
    assert not (tmp_path / "out").exists()



# A Ctrl-C delivered while the command line builds its parser (after the heavy imports, before any command runs),
# and one delivered during interpreter shutdown after a command returned: the two windows between the entry
# point's start-up handler and the command's own (measured: 1 in 40 random Ctrl-Cs into `solve` hit the first and
# ended the process by the signal with a traceback before they were closed).
SIGINT_AT_PARSE = """
import argparse, os, signal
import tdcr_nlp.entry as entry

parse = argparse.ArgumentParser.parse_args


def interrupt_then_parse(self, *args, **kwargs):
    os.kill(os.getpid(), signal.SIGINT)
    return parse(self, *args, **kwargs)


argparse.ArgumentParser.parse_args = interrupt_then_parse
raise SystemExit(entry.console_main())
"""

SIGINT_AT_EXIT = """
import atexit, os, signal
import tdcr_nlp.entry as entry

atexit.register(lambda: os.kill(os.getpid(), signal.SIGINT))
raise SystemExit(entry.console_main())
"""


@pytest.mark.parametrize("script, code, message", [(SIGINT_AT_PARSE, 130, START_INTERRUPTED),
                                                   (SIGINT_AT_EXIT, 2, "")], ids=["at_parse", "at_exit"])
def test_sigint_between_start_up_and_the_command_never_ends_by_the_signal(tmp_path, script, code, message):
    """Exit 130 with the start-up line when the parser is being built; the command's own exit code (2 here, a
    missing scenario file) when the Ctrl-C comes after it returned. No traceback either way."""
    env = {**os.environ, "PYTHONPATH": str(ROOT), "OPENBLAS_NUM_THREADS": "1", "TDCR_NLP_CACHE": str(tmp_path / "c")}
    command = [sys.executable, "-c", script, "solve", "missing.yaml", "--out", str(tmp_path / "out")]
    process = subprocess.run(command, cwd=ROOT, env=env, capture_output=True, text=True, timeout=120,
                             preexec_fn=default_sigint)
    assert process.returncode == code, process.stderr
    assert TRACEBACK not in process.stderr
    if message:
        assert process.stderr.strip() == message
    else:
        assert "missing.yaml" in process.stderr
    assert not (tmp_path / "out").exists()


# ------------------------------------------------------------------------------------- damaged caches
def _first_run(tmp_path, extra=()) -> tuple[int, str]:
    args = ["solve", str(write_yaml(tmp_path / "s.yaml", TINY)), "--out", str(tmp_path / "out"), "--no-plots", *extra]
    code, out, err = run_cli(args)
    return code, err


def _resign(entry: Path, name: str) -> None:
    """Make the manifest match a replaced file (damage the checksum cannot see)."""
    manifest = json.loads((entry / "MANIFEST.json").read_text())
    data = (entry / name).read_bytes()
    manifest["files"][name] = {"size": len(data), "sha256": hashlib.sha256(data).hexdigest()}
    (entry / "MANIFEST.json").write_text(json.dumps(manifest))


@pytest.fixture(scope="module")
def first_run_cache(tmp_path_factory) -> Path:
    """The cache folder one first run of TINY leaves behind (built once: every damage case starts from a copy)."""
    folder = tmp_path_factory.mktemp("first_run")
    with pytest.MonkeyPatch.context() as patch:
        patch.setenv("TDCR_NLP_CACHE", str(folder / "cache"))
        try:
            assert _first_run(folder)[0] == 0
        finally:
            disk_cache.set_build_cache(None)
            disk_cache.set_disabled(False)
            disk_cache._CACHES.clear()
            disk_cache._WARNED.clear()
            forget_builds()
    return folder / "cache"


@pytest.mark.parametrize("damage", ["truncated", "garbage", "empty", "no-manifest", "signed-truncated",
                                    "signed-garbage", "signed-not-a-function"])
def test_damaged_function_entry_is_rebuilt_with_one_warning(tmp_path, damage, first_run_cache):
    shutil.copytree(first_run_cache, tmp_path / "cache")  # what a first run in tmp_path leaves
    entries = sorted((tmp_path / "cache" / "functions").iterdir())
    assert entries and all((e / "MANIFEST.json").exists() for e in entries)
    target = entries[0] / f"residual{disk_cache.FUNCTION_SUFFIX}"
    stored = target.read_bytes()
    assert zlib.decompress(stored)[:1] == b"P"  # compressed, packed from CasADi's nibble text
    if damage.endswith("truncated"):
        target.write_bytes(stored[: len(stored) // 2])
    elif damage.endswith("garbage"):
        target.write_bytes(b"\x7fELF not a function" * 100)
    elif damage == "empty":
        target.write_bytes(b"")
    elif damage == "signed-not-a-function":  # decompresses, but CasADi cannot read it
        target.write_bytes(zlib.compress(b"P" + bytes(range(256)) * 10))
    else:
        (entries[0] / "MANIFEST.json").unlink()
    if damage.startswith("signed"):
        _resign(entries[0], target.name)
    forget_builds()
    code, err = _first_run(tmp_path)
    assert code == 0 and TRACEBACK not in err
    warnings_ = [line for line in err.splitlines() if line.startswith("warning:")]
    assert len(warnings_) == 1 and "damaged" in warnings_[0] and "rebuilding" in warnings_[0]
    forget_builds()
    disk_cache._WARNED.clear()
    code, err = _first_run(tmp_path)
    assert code == 0 and "warning" not in err  # healed


def test_stored_functions_round_trip_compressed():
    """Packed and compressed, a Function comes back equal; a serialisation that is not nibble text is kept as
    text; a payload of an unknown kind is refused."""
    import casadi as ca

    x = ca.SX.sym("x", 4)
    y = ca.vertcat(*[ca.sin(x[i % 4] * (i + 1)) * x[(i + 1) % 4] for i in range(400)])
    function = ca.Function("f", [x], [y, ca.jacobian(y, x)])
    data = disk_cache.function_bytes(function)
    assert len(data) < len(function.serialize()) / 4
    back = disk_cache.function_from_bytes(data)
    value = np.array([0.3, -1.2, 2.0, 0.7])
    for a, b in zip(back(value), function(value), strict=True):
        np.testing.assert_array_equal(a.full(), b.full())

    class Text:
        def __init__(self, text: str):
            self.text = text

        def serialize(self) -> str:
            return self.text

    assert zlib.decompress(disk_cache.function_bytes(Text("abc q"))) == b"Tabc q"  # not nibbles: kept as text
    assert zlib.decompress(disk_cache.function_bytes(Text("ab cd"))) == b"Tab cd"  # a space is no nibble
    assert zlib.decompress(disk_cache.function_bytes(Text(function.serialize())))[:1] == b"P"
    with pytest.raises(ValueError, match="unknown payload kind"):
        disk_cache.function_from_bytes(zlib.compress(b"Zjunk"))


def test_cache_path_that_is_a_file_means_running_without_it(tmp_path, monkeypatch):
    (tmp_path / "blocker").write_text("")
    monkeypatch.setenv("TDCR_NLP_CACHE", str(tmp_path / "blocker"))
    code, err = _first_run(tmp_path)
    assert code == 0 and TRACEBACK not in err
    assert [line for line in err.splitlines() if line.startswith("warning:")] == [
        f"warning: build cache {tmp_path / 'blocker'} is not usable ({tmp_path / 'blocker'} is a file, not a folder); "
        "running without it"]


def test_unwritable_cache_folder_means_running_without_it(tmp_path, monkeypatch):
    """A cache under a file cannot be created: one warning, the solve goes on."""
    (tmp_path / "blocker").write_text("")
    monkeypatch.setenv("TDCR_NLP_CACHE", str(tmp_path / "blocker" / "cache"))
    code, err = _first_run(tmp_path)
    assert code == 0 and err.count("warning:") == 1 and "not usable" in err


def test_disk_cache_verifies_rebuilds_and_cleans(tmp_path):
    cache = disk_cache.DiskCache(tmp_path / "c", cap_bytes=10_000)
    folder = cache.store("compiled", "abc", lambda f: (f / "library.so").write_bytes(b"x" * 1000))
    assert folder is not None and cache.lookup("compiled", "abc", ("library.so",)) == folder
    # a truncated library (the SIGBUS case) or a garbage one never reaches dlopen
    for damage in (b"x" * 10, b"y" * 1000):
        (folder / "library.so").write_bytes(damage)
        with pytest.warns(disk_cache.CacheWarning, match="damaged"):
            disk_cache._WARNED.clear()
            assert cache.lookup("compiled", "abc", ("library.so",)) is None
        assert not folder.exists()
        folder = cache.store("compiled", "abc", lambda f: (f / "library.so").write_bytes(b"x" * 1000))
    # kill -9 while saving leaves "<key>.<pid>.tmp": removed by the next store when that process is gone
    dead = subprocess.Popen([sys.executable, "-c", "pass"])
    dead.wait()
    stale = tmp_path / "c" / "functions" / f"core_1.{dead.pid}.tmp"
    stale.mkdir(parents=True)
    (stale / "residual.casadi").write_bytes(b"half")
    mine = tmp_path / "c" / "functions" / f"core_2.{os.getpid()}.tmp"
    mine.mkdir()
    cache.store("functions", "core_3", lambda f: (f / "a.casadi").write_bytes(b"a"))
    assert not stale.exists() and mine.exists()


def test_disk_cache_is_bounded_least_recently_used_first(tmp_path):
    cache = disk_cache.DiskCache(tmp_path / "c", cap_bytes=3500)
    for i, key in enumerate(("a", "b", "c")):
        cache.store("functions", key, lambda f: (f / "x.casadi").write_bytes(b"0" * 1000))
        os.utime(tmp_path / "c" / "functions" / key / "MANIFEST.json", (1000 + i, 1000 + i))
    assert cache.lookup("functions", "a", ("x.casadi",)) is not None  # a is now the most recent
    cache.store("functions", "d", lambda f: (f / "x.casadi").write_bytes(b"0" * 1000))
    names = [e.name for e in cache.entries()]
    assert "functions/b" not in names and {"functions/a", "functions/c", "functions/d"} <= set(names)
    assert cache.info()["size_bytes"] <= 3500


@pytest.mark.parametrize("text", ["abc", "nan", "inf", "-5", "1e400"])
def test_a_cache_cap_that_is_no_size_warns_and_means_the_default(monkeypatch, text):
    monkeypatch.setenv("TDCR_NLP_CACHE_MAX_MB", text)
    disk_cache._WARNED.clear()
    with pytest.warns(disk_cache.CacheWarning, match="TDCR_NLP_CACHE_MAX_MB"):
        assert disk_cache.max_bytes() == int(disk_cache.DEFAULT_MAX_MB * 1e6)
    monkeypatch.setenv("TDCR_NLP_CACHE_MAX_MB", "0.5")
    assert disk_cache.max_bytes() == 500_000


def test_cache_info_and_clear_commands(tmp_path):
    assert _first_run(tmp_path)[0] == 0
    code, out, _ = run_cli(["cache", "info"])
    assert code == 0 and str(tmp_path / "cache") in out and "functions:" in out
    entries = int(out.split("entries: ")[1].split(",")[0])
    assert entries >= 1
    (tmp_path / "cache" / "notes.txt").write_text("not the cache's")  # a shared folder: only its own files go
    (tmp_path / "cache" / "builds").mkdir()
    code, out, _ = run_cli(["cache", "clear"])
    assert code == 0 and "MB freed" in out
    assert [p.name for p in (tmp_path / "cache").iterdir()] == ["notes.txt"]
    code, out, _ = run_cli(["cache", "info"])
    assert "entries: 0" in out


# ---------------------------------------------------------------------------------- the library's checks
ROBOT = seed_robot(n_disks=4, lock_disks=(0, 2, 4))
API_CASES = [
    ("wrench-disk-0", lambda: PointWrench(disk=0), "PointWrench.disk"),
    ("wrench-disk-minus-1", lambda: PointWrench(disk=-1), "PointWrench.disk"),
    ("wrench-force-nan", lambda: PointWrench(1, force=(float("nan"), 0, 0)), "PointWrench.force[0]"),
    ("negative-tension", lambda: Step((0,), (-1.0, 0.0, 0.0)), "Step.tensions[0]"),
    ("one-friction-direction", lambda: Step((0,), (1.0, 0.0, 0.0), friction_direction=(1.0,)),
     "Step.friction_direction"),
    ("repeated-lock", lambda: Step((0, 2, 2), (1.0, 0.0, 0.0)), "Step.locked"),
    ("rod-radius-0", lambda: RodSet(0.0, (0.0,), 0.5e-3), "RodSet.radius"),
    ("modulus-inf", lambda: Robot(0.1, 4, 1e-3, float("inf"), 0.3, (Tendon(0.0, 4e-3, 4),)), "youngs_modulus"),
    ("mass-nan", lambda: seed_robot(disk_mass=float("nan")), "disk_mass"),
    ("n-disks-string", lambda: seed_robot(n_disks="16"), "end_disk"),
    ("robot-n-disks-string", lambda: Robot(0.1, "4", 1e-3, 5e10, 0.3, (Tendon(0.0, 4e-3, 1),)), "n_disks"),
    ("gravity-2-values", lambda: Environment((0.0, -9.81)), "Environment.gravity"),
    ("tendon-radius-nan", lambda: Tendon(0.0, float("nan"), 4), "Tendon.radius"),
]


@pytest.mark.parametrize("make, field", [c[1:] for c in API_CASES], ids=[c[0] for c in API_CASES])
def test_domain_dataclasses_raise_the_package_error_naming_the_field(make, field):
    with pytest.raises(ModelError) as info:
        make()
    assert isinstance(info.value, TdcrError) and field in str(info.value)


def test_run_sequence_with_a_wrong_tension_count_names_it():
    from tdcr_nlp.analysis.sequence import run_sequence

    with pytest.raises(ModelError, match="one tension per tendon"):
        run_sequence(ROBOT, [Step((0,), (1.0, 0.0))])


def test_dataclasses_stay_hashable_and_accept_lists():
    step = Step([0, 2], [1.0, 0.0, 0.0], loads=[PointWrench(4, force=[0.0, 0.0, -0.01])])
    assert step == Step((0, 2), (1.0, 0.0, 0.0), loads=(PointWrench(4, force=(0.0, 0.0, -0.01)),))
    assert hash(step) == hash(Step((0, 2), (1.0, 0.0, 0.0), loads=(PointWrench(4, force=(0.0, 0.0, -0.01)),)))
    assert hash(ROBOT) == hash(seed_robot(n_disks=4, lock_disks=[0, 2, 4]))


# --------------------------------------------------------------------------- subprocess: real tracebacks
def test_no_traceback_reaches_the_terminal_in_a_real_process(tmp_path):
    """A few corpus cases as real processes (exit codes and stderr exactly as a user sees them)."""
    bad = tmp_path / "deep.yaml"
    bad.write_text("a: " + "[" * 500 + "]" * 500 + "\n")
    result = run_subprocess(["validate", str(bad), str(write_yaml(tmp_path / "good.yaml", TINY))])
    assert result.returncode == 2 and TRACEBACK not in result.stderr and "good.yaml: ok" in result.stdout
    (tmp_path / "taken").write_text("")
    result = run_subprocess(["solve", str(tmp_path / "good.yaml"), "--out", str(tmp_path / "taken")])
    assert result.returncode == 2 and TRACEBACK not in result.stderr and "existing file" in result.stderr
    result = run_subprocess(["--help"])
    assert result.returncode == 0 and "130" in result.stdout and "--debug" in result.stdout


def test_shipped_scenario_result_is_byte_identical_across_runs_timings_aside(tmp_path):
    """Two runs of a shipped scenario write the same result.json except the timing keys."""
    timing = {"solve_time_s", "build_time_s"}

    def strip(value):
        if isinstance(value, dict):
            return {k: strip(v) for k, v in value.items() if k not in timing}
        if isinstance(value, list):
            return [strip(v) for v in value]
        return value

    texts = []
    for run in range(2):
        out = tmp_path / f"out{run}"
        code, _, _ = run_cli(["solve", str(ROOT / "configs" / "bend_90.yaml"), "--out", str(out), "--no-plots"])
        assert code == 0
        texts.append((out / "result.json").read_text())
    documents = [json.loads(t) for t in texts]
    assert json.dumps(strip(documents[0]), sort_keys=True) == json.dumps(strip(documents[1]), sort_keys=True)
    differing = set()

    def walk(a, b, key=None):
        if isinstance(a, dict):
            for k in a:
                walk(a[k], b[k], k)
        elif isinstance(a, list):
            for x, y in zip(a, b, strict=False):
                walk(x, y, key)
        elif a != b:
            differing.add(key)

    walk(*documents)
    assert differing <= timing


def test_damaged_compiled_library_is_rebuilt_never_loaded(tmp_path):
    """A truncated library used to crash the process with SIGBUS in dlopen, a garbage one to fail the step; the
    checksum is checked first, so both are rebuilt (one warning each) and the compiled residual is right."""
    from tdcr_nlp.model.problem import ModelOptions, build_statics_problem
    from tdcr_nlp.solve import compiled

    if compiled.find_compiler() is None:
        pytest.skip("no C compiler")
    problem = build_statics_problem(seed_robot(n_disks=1, lock_disks=(0,)),
                                    ModelOptions(rod_points=1, gravity_terms=False, wrench_terms=False), ())
    x, p = np.full(problem.n_x, 0.1), problem.parameters(tensions=np.array([0.3, 0.0, 0.1]))
    expected = problem.residual(x, p).full()
    compiled._LOADED.clear()
    first = compiled.compiled_functions(problem)
    assert first.compiled and not first.from_cache
    library = Path(first.library)
    for damage in (library.read_bytes()[:4096], b"\x7fELF" + b"\x00" * 60000):
        bad = library.with_name("bad.so")  # a new file renamed over the old one: the library this process has
        bad.write_bytes(damage)            # mapped stays intact (truncating it in place would SIGBUS this test)
        os.replace(bad, library)
        compiled._LOADED.clear()
        disk_cache._WARNED.clear()
        with pytest.warns(disk_cache.CacheWarning, match="damaged"):
            again = compiled.compiled_functions(problem)
        assert again.compiled and not again.from_cache and again.library == str(library)
        assert np.allclose(again.residual(x, p).full(), expected, rtol=1e-12, atol=1e-14)
    compiled._LOADED.clear()
    assert compiled.compiled_functions(problem).from_cache
    compiled._LOADED.clear()


@pytest.mark.slow  # a solve in a subprocess killed mid-save; the default run keeps the damaged-entry cases above
def test_kill_9_while_an_entry_is_saved_leaves_nothing_that_breaks_the_next_run(tmp_path):
    """SIGKILL while the build cache writes its entry: the half-written ``.tmp`` folder is never read, the next
    run rebuilds and stores the entry and removes the dead process's folder."""
    env = {"TDCR_NLP_CACHE": str(tmp_path / "cache")}
    args = ["solve", str(ROOT / "configs" / "paper_case1.yaml"), "--out", str(tmp_path / "out"), "--no-plots",
            "--quiet"]
    environment = {**os.environ, "PYTHONPATH": str(ROOT), "OPENBLAS_NUM_THREADS": "1", **env}
    process = subprocess.Popen([sys.executable, "-m", "tdcr_nlp.cli", *args], cwd=ROOT, env=environment,
                               stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    functions = tmp_path / "cache" / "functions"
    partial = []
    while process.poll() is None and not partial:
        partial = list(functions.glob("*.tmp")) if functions.is_dir() else []
        time.sleep(0.002)
    if not partial:
        pytest.skip("the entry was saved before the poll saw it")
    process.kill()
    process.wait()
    assert partial[0].exists()
    result = run_subprocess(args, env=env)
    assert result.returncode == 0 and TRACEBACK not in result.stderr and "warning" not in result.stderr
    assert not list(functions.glob("*.tmp"))
    assert all((entry / "MANIFEST.json").exists() for entry in functions.iterdir())


def test_compliance_of_an_unstable_equilibrium_is_flagged(tmp_path, monkeypatch):
    import dataclasses

    import tdcr_nlp.analysis.sequence as sequence

    real = sequence.SequenceRunner.step

    def unstable(self, *args, **kwargs):
        result = real(self, *args, **kwargs)
        return dataclasses.replace(result, stability=dataclasses.replace(result.stability, stable=False))

    monkeypatch.setattr(sequence.SequenceRunner, "step", unstable)
    data = edited(_set("compliance", True))
    code, out, err = run_cli(["solve", str(write_yaml(tmp_path / "s.yaml", data)), "--out", str(tmp_path / "out"),
                              "--no-plots", "--no-cache"])
    assert code == 0 and "warning: the equilibrium is unstable" in err
    assert "unstable" in json.loads((tmp_path / "out" / "result.json").read_text())["compliance"]["warning"]


def test_a_study_output_that_fails_to_write_is_exit_2_naming_the_file(tmp_path, monkeypatch):
    import tdcr_nlp.checkpoint as checkpoint
    import tdcr_nlp.study_config as study_config

    def refuse(path, rows):
        raise PermissionError(13, "Permission denied", str(path))

    monkeypatch.setattr(study_config, "write_csv", refuse)
    monkeypatch.setattr(checkpoint, "write_csv", refuse)  # studies of independent pieces write their rows there
    args = _study(lambda d: d.update(d_values=[1], shapes=["C"], configurations=[1], lockings=["rod_axial"]))(tmp_path)
    code, out, err = run_cli(args + ["--quiet"])
    assert code == 2 and TRACEBACK not in err
    assert f"cannot write {tmp_path / 'out' / 'rows.csv'} (Permission denied)" in err


def test_a_found_plan_is_written_as_an_interactive_page_too(tmp_path):
    """``plan`` writes the best plan's forward sequence as result.html beside result.json."""
    length, bend = TINY["robot"]["length_m"], math.pi / 4  # the tip of a 45-degree constant-curvature bend
    tip = [length / bend * (1 - math.cos(bend)), 0.0, length / bend * math.sin(bend)]
    argv = _inverse("plan", {"kind": "plan", "target": {"tip_position_m": tip, "position_tolerance_m": 1e-3},
                             "max_steps": 1, "stiffness": "none"})(tmp_path)
    code, out, err = run_cli(argv + ["--quiet", "--workers", "1", "--no-cache"])
    assert code == 0 and TRACEBACK not in err, err
    document = json.loads((tmp_path / "out" / "result.json").read_text())
    assert document["result"]["success"] and document["result"]["alternatives"][0]["feasible"]
    page = (tmp_path / "out" / "result.html").read_text()
    assert "plotly" in page.lower() and len(page) > 1e6  # the embedded library: the page works offline


def test_asking_for_the_build_cache_in_use_keeps_the_models_in_memory(tmp_path):
    """``set_build_cache`` with the folder (or None) already in use changes nothing: a ``--no-cache`` command in a
    process without a cache does not rebuild the models it has; switching folders (or off) forgets them, so the
    next ones are loaded from, or saved to, the new place."""
    from tdcr_nlp.model.problem import build_core, core_cache_info, geometry_key
    from tdcr_nlp.model.options import ModelOptions

    robot = geometry_key(Robot(length=0.1, n_disks=4, backbone_diameter=1e-3, youngs_modulus=60e9, poisson_ratio=0.3,
                               tendons=(Tendon(0.0, 5e-3, 4),)))
    disk_cache.set_build_cache(None)
    first = build_core(robot, ModelOptions(), 0)
    disk_cache.set_build_cache(None)
    assert build_core(robot, ModelOptions(), 0) is first
    disk_cache.set_build_cache(tmp_path / "a")
    stored = build_core(robot, ModelOptions(), 0)
    assert stored is not first and core_cache_info().currsize == 1
    assert list((tmp_path / "a").rglob("*.casadi.z"))  # saved to the new folder
    disk_cache.set_build_cache(tmp_path / "a")
    assert build_core(robot, ModelOptions(), 0) is stored
    disk_cache.set_build_cache(tmp_path / "b")
    assert build_core(robot, ModelOptions(), 0) is not stored
