"""The study executor (tdcr_nlp.analysis.executor) and resumable runs (tdcr_nlp.checkpoint): results do not
depend on where they ran (this process, local workers, a Dask cluster), a killed study resumes to the same
bytes, Ctrl-C stops with exit 130 keeping what finished, and bad execution options are input errors."""

from __future__ import annotations

import os
import signal
import sqlite3
import subprocess
import sys
import time
from functools import partial
from pathlib import Path

import pytest

from helpers import default_sigint

from tdcr_nlp.analysis import executor
from tdcr_nlp.analysis.executor import ExecutorOptions, PieceOutput, execute
from tdcr_nlp.cli import main

ROOT = Path(__file__).resolve().parents[1]
SMALL_STUDY = """kind: robustness
name: small_robustness
scenes: {scenes}
seed: 7
methods: [newton, chord]
direct_subset: 2
"""
OUTPUTS = ("rows.csv", "summary.json")


def _square(x: int) -> PieceOutput:
    return PieceOutput(({"x": x, "square": x * x},), {"x": x})


def _study(folder: Path, scenes: int = 4) -> Path:
    path = folder / f"robustness_{scenes}.yaml"
    path.write_text(SMALL_STUDY.format(scenes=scenes))
    return path


def _env() -> dict:
    env = dict(os.environ, OPENBLAS_NUM_THREADS="1")
    env["PYTHONPATH"] = os.pathsep.join([str(ROOT)] + [p for p in env.get("PYTHONPATH", "").split(os.pathsep) if p])
    return env


def _cli(*args: str) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", "tdcr_nlp.cli", *args], env=_env(), text=True,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, preexec_fn=default_sigint)


def _finished_pieces(out: Path) -> int:
    try:
        with sqlite3.connect(out / "checkpoint.sqlite", timeout=1.0) as connection:
            return connection.execute("SELECT COUNT(*) FROM pieces").fetchone()[0]
    except sqlite3.Error:
        return 0


def _wait_for_pieces(proc: subprocess.Popen, out: Path, count: int, limit_s: float = 120.0) -> None:
    deadline = time.monotonic() + limit_s
    while _finished_pieces(out) < count:
        assert proc.poll() is None, proc.communicate()
        assert time.monotonic() < deadline, "the study did not finish a piece in time"
        time.sleep(0.05)


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    """The small study, uninterrupted, in this process (--workers 1)."""
    folder = tmp_path_factory.mktemp("reference")
    config = _study(folder)
    assert main(["study", str(config), "--out", str(folder / "out"), "--workers", "1", "--quiet"]) == 0
    return config, folder / "out"


# A study long enough that it is still running when the first finished piece is seen and the signal sent: its
# scenes past the second are one continuation each (tens of ms), so the 4-scene study's last pieces could
# finish in the same 0.2 s as its first, before a SIGINT arrived (a CI run saw exit 0).
LONG_STUDY_SCENES = 200


@pytest.fixture(scope="module")
def long_reference(tmp_path_factory):
    """The long study, uninterrupted, in this process (--workers 1)."""
    folder = tmp_path_factory.mktemp("long_reference")
    config = _study(folder, scenes=LONG_STUDY_SCENES)
    assert main(["study", str(config), "--out", str(folder / "out"), "--workers", "1", "--quiet"]) == 0
    return config, folder / "out"


def _note_a_library(x: int) -> PieceOutput:
    """A piece that misses a compiled library, as a forward run with ``compiled: auto`` does."""
    from tdcr_nlp.solve import compiled

    compiled.note_compiles({f"library_{x}": ("core", x)})
    return PieceOutput(({"x": x, "noting": compiled.background_compiles_on()},), {"x": x})


def test_libraries_missed_in_local_workers_reach_the_background_compile(monkeypatch):
    """A command with background compiles on (``compiled: auto``) compiles, after its run, the libraries its
    pieces missed, also those missed in worker processes (they come back with each piece's output)."""
    from tdcr_nlp.solve import compiled

    monkeypatch.setenv(compiled.BACKGROUND_ENV, "1")
    seen = {}
    compiled.set_background_compiles(True)
    try:
        assert execute(_note_a_library, [0, 1, 2], options=ExecutorOptions(workers=2), on_done=seen.__setitem__)
        noted = compiled.take_noted_compiles()
    finally:
        compiled.set_background_compiles(False)
    assert all(seen[i].rows[0]["noting"] for i in range(3))
    assert noted == {f"library_{x}": ("core", x) for x in range(3)}
    # and workers of a process that compiles nothing in the background note nothing
    assert execute(_note_a_library, [0, 1], options=ExecutorOptions(workers=2), on_done=seen.__setitem__)
    assert not seen[0].rows[0]["noting"] and compiled.take_noted_compiles() == {}


def test_local_workers_return_every_piece_once():
    seen = {}
    assert execute(_square, list(range(7)), options=ExecutorOptions(workers=2), skip={3}, on_done=seen.__setitem__)
    assert sorted(seen) == [0, 1, 2, 4, 5, 6]
    assert all(seen[i].rows[0]["square"] == i * i for i in seen)


@pytest.mark.slow
def test_two_workers_write_the_same_bytes_as_one(reference, tmp_path):
    """Slow (a second whole study, in two spawned worker processes that import and build everything again): the
    default run checks that local workers return every piece once (above) and that the rows two workers wrote
    before Ctrl-C are rows of the one-process run (below)."""
    config, expected = reference
    assert main(["study", str(config), "--out", str(tmp_path), "--workers", "2", "--quiet"]) == 0
    for name in OUTPUTS:
        assert (tmp_path / name).read_bytes() == (expected / name).read_bytes(), name
    assert (tmp_path / "timings.csv").exists()


@pytest.mark.slow
def test_a_dask_cluster_writes_the_same_bytes_as_one_process(reference, tmp_path):
    """Starting a two-process cluster costs more than the study (two local workers: above; the default run checks
    the rows two local workers write before Ctrl-C, below)."""
    distributed = pytest.importorskip("distributed")
    config, expected = reference
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, host="127.0.0.1",
                                  dashboard_address=None, env={"PYTHONPATH": _env()["PYTHONPATH"],
                                                               "OPENBLAS_NUM_THREADS": "1"}) as cluster:
        status = main(["study", str(config), "--out", str(tmp_path), "--scheduler", cluster.scheduler_address,
                       "--quiet"])
    assert status == 0
    for name in OUTPUTS:
        assert (tmp_path / name).read_bytes() == (expected / name).read_bytes(), name


@pytest.mark.slow
def test_sigkill_then_resume_gives_the_uninterrupted_outputs(long_reference, tmp_path):
    """Slow (a study in a fresh interpreter, killed, then resumed here): the default run checks that Ctrl-C keeps
    the finished pieces in the checkpoint with rows of the uninterrupted run and that --resume refuses another
    configuration's checkpoint (below)."""
    config, expected = long_reference
    proc = _cli("study", str(config), "--out", str(tmp_path), "--workers", "1", "--quiet")
    _wait_for_pieces(proc, tmp_path, 1)
    proc.kill()  # SIGKILL
    proc.communicate()
    finished = _finished_pieces(tmp_path)
    assert 1 <= finished < LONG_STUDY_SCENES  # killed part-way
    assert main(["study", str(config), "--out", str(tmp_path), "--workers", "1", "--resume", "--quiet"]) == 0
    for name in OUTPUTS:
        assert (tmp_path / name).read_bytes() == (expected / name).read_bytes(), name


@pytest.mark.slow  # a whole study in a subprocess; the default run keeps tests/test_faults.py's real SIGINT of solve
def test_ctrl_c_stops_with_exit_130_keeping_the_finished_rows(long_reference, tmp_path):
    config, expected = long_reference
    proc = _cli("study", str(config), "--out", str(tmp_path), "--workers", "2")
    _wait_for_pieces(proc, tmp_path, 1)
    proc.send_signal(signal.SIGINT)
    _, stderr = proc.communicate(timeout=60)
    assert proc.returncode == 130, stderr
    assert "Traceback" not in stderr
    assert "interrupted:" in stderr and "--resume" in stderr and "checkpoint.sqlite" in stderr
    finished = _finished_pieces(tmp_path)
    assert 1 <= finished < LONG_STUDY_SCENES
    assert f"{finished} of {LONG_STUDY_SCENES} pieces finished" in stderr
    partial = (tmp_path / "rows.csv").read_text().splitlines()
    scenes = {line.split(",")[0] for line in partial[1:]}
    assert len(scenes) == finished
    assert not (tmp_path / "summary.json").exists()
    # and the rows kept are rows of the uninterrupted run
    expected_lines = set((expected / "rows.csv").read_text().splitlines())
    assert set(partial) <= expected_lines


def test_bad_execution_options_are_input_errors_with_nothing_written(tmp_path, capsys, monkeypatch):
    # nothing listens on port 9: the refused connection is retried until the timeout (5 s by default; 0.5 s here)
    monkeypatch.setattr(executor, "connect", partial(executor.connect, timeout_s=0.5))
    bad = tmp_path / "bad.yaml"
    bad.write_text(SMALL_STUDY.format(scenes=0))
    out = tmp_path / "out"
    status = main(["study", str(bad), "--out", str(out), "--workers", "0", "--scheduler", "tcp://127.0.0.1:9"])
    assert status == 2
    err = capsys.readouterr().err
    assert "3 problems" in err
    assert "scenes:" in err and "--workers:" in err and "--scheduler:" in err
    assert not out.exists()


def test_a_checkpoint_of_another_config_is_an_input_error(tmp_path, capsys):
    one = tmp_path / "one"
    one.mkdir()
    expected = one / "out"
    assert main(["study", str(_study(one, scenes=1)), "--out", str(expected), "--workers", "1", "--quiet"]) == 0
    other = _study(tmp_path, scenes=3)
    before = {p.name: p.read_bytes() for p in expected.iterdir()}
    assert main(["study", str(other), "--out", str(expected), "--resume", "--quiet"]) == 2
    assert "--resume: expected a checkpoint of this configuration" in capsys.readouterr().err
    assert {p.name: p.read_bytes() for p in expected.iterdir()} == before  # nothing written
    assert main(["study", str(other), "--out", str(tmp_path / "none"), "--resume", "--quiet"]) == 2
    assert "found none" in capsys.readouterr().err


SMALL_SCENE = """name: {name}
robot:
  length_m: 0.1
  n_disks: 4
  backbone: {{diameter_m: 0.7e-3, youngs_modulus_Pa: 53.0e9, poisson_ratio: 0.3}}
  rods: {{radius_m: 4.25e-3, angles_deg: [60, 180, 300], diameter_m: 0.5e-3}}
  tendons:
    - {{angle_deg: 0, radius_m: 4.25e-3, end_disk: 4}}
    - {{angle_deg: 120, radius_m: 4.25e-3, end_disk: 4}}
    - {{angle_deg: 240, radius_m: 4.25e-3, end_disk: 4}}
  lock_disks: [0, 2, 4]
sequence: {sequence}
"""


@pytest.mark.slow
def test_speed_accuracy_scenes_run_as_pieces_with_only_their_times_depending_on_where(tmp_path):
    """Two four-disk scenes with every default variant: the rows do not depend on the worker count, except
    their timing column. (What the rows hold, locked scenes included: test_speed_accuracy; a speed-accuracy study
    through the command line: test_study_pages; pieces on two workers writing one worker's bytes: above. Slow: two
    study runs, one of them in three processes, for what those tests check separately.)"""
    import csv

    scenes = {"bend_3d": "[{locked: [0], tensions_N: [0.5, 0.2, 0.0]}]",
              "bend_tip_load": "[{locked: [0], tensions_N: [0.0, 0.4, 0.0],"
                               " loads: [{disk: 4, force_N: [0.0, 0.0, -0.01]}]}]"}
    for name, sequence in scenes.items():
        (tmp_path / f"{name}.yaml").write_text(SMALL_SCENE.format(name=name, sequence=sequence))
    config = tmp_path / "speed.yaml"
    config.write_text("""kind: speed_accuracy
scenes: [bend_3d.yaml, bend_tip_load.yaml]
solvers: [newton]
reference: {scheme: rk4, intervals_per_subsegment: 2}
cosserat_grids: [{scheme: rk4, intervals_per_subsegment: 1}]
repeats: 1
""")
    tables = []
    for workers in ("1", "2"):
        out = tmp_path / f"out{workers}"
        assert main(["study", str(config), "--out", str(out), "--workers", workers, "--quiet"]) == 0
        with (out / "rows.csv").open() as handle:
            tables.append([{k: v for k, v in row.items() if k != "time_per_step_s"} for row in csv.DictReader(handle)])
        assert (out / "speed_vs_accuracy.png").exists() and (out / "timings.csv").exists()
        assert (out / "speed_vs_accuracy.html").stat().st_size > 1e6  # the interactive twin (tests/test_study_pages.py)
    assert tables[0] == tables[1] and len(tables[0]) > 10
    assert {row["scene"] for row in tables[0]} == set(scenes)
    assert all(row["reference_ok"] == "True" for row in tables[0])
    assert sum(row["success"] == "True" for row in tables[0]) >= len(tables[0]) - 2
