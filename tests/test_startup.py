"""Start-up of ``tdcr-nlp solve`` (issue 10, item 7): the command line imports no plotting package; result.html
is written without plotly's Python package; the shape figures are drawn in a child process beside the solve,
byte for byte the figures drawn in-process, and in-process when that child fails.

Timings are not asserted here: ``scripts/bench_startup.py`` measures them (docs/benchmarks.md)."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

from helpers import child_pids, default_sigint, long_case1, tiny_scenario

ROOT = Path(__file__).resolve().parents[1]
PLOTTING = {"matplotlib", "mpl_toolkits", "plotly", "_plotly_utils", "PIL"}
REPORT_MODULES = "import sys, json; print(json.dumps(sorted(sys.modules)))"


def _python(code: str, env: dict | None = None) -> subprocess.CompletedProcess:
    environment = dict(os.environ, PYTHONPATH=str(ROOT), **(env or {}))
    return subprocess.run([sys.executable, "-c", code], cwd=ROOT, env=environment, capture_output=True, text=True,
                          timeout=300)


def _loaded(code: str, env: dict | None = None) -> set[str]:
    """The modules in ``sys.modules`` after running ``code`` in a fresh interpreter, and their top-level
    packages."""
    done = _python(code + "\n" + REPORT_MODULES, env)
    assert done.returncode == 0, done.stderr
    modules = set(json.loads(done.stdout.splitlines()[-1]))
    return modules | {name.split(".")[0] for name in modules}


def test_the_command_line_results_io_and_the_report_import_no_plotting_package():
    loaded = _loaded("import tdcr_nlp.cli, tdcr_nlp.entry, tdcr_nlp.results_io, tdcr_nlp.figure_files, "
                     "tdcr_nlp.report, tdcr_nlp.scene_geometry")
    assert "casadi" in loaded and "tdcr_nlp.results_io" in loaded  # the scan sees what is imported
    assert not loaded & PLOTTING
    assert not {name for name in loaded if name.startswith("tdcr_nlp.analysis.inverse")}  # on first use only


def _solve(tmp_path: Path, out: str, *flags: str, env: dict | None = None) -> set[str]:
    scenario = tmp_path / "tiny.yaml"
    if not scenario.exists():
        scenario.write_text(yaml.safe_dump(tiny_scenario(sequence=[
            {"locked": [0], "tensions_N": [0.5, 0.0, 0.0]}, {"locked": [0, 2], "tensions_N": [0.0, 0.5, 0.0]}])))
    run = (f"from tdcr_nlp.cli import main\ncode = main(['solve', {str(scenario)!r}, '--out', {str(tmp_path / out)!r},"
           f" '--quiet', '--no-cache', *{list(flags)!r}])\nassert code == 0, code")
    return _loaded(run, env)


@pytest.mark.slow
def test_solve_draws_its_figures_beside_the_solve_and_never_imports_plotly(tmp_path):
    """Slow (three solves, each in a fresh interpreter): the default run checks that the command line imports no
    plotting package (above), that the figure process's figures are the bytes drawn in-process and are drawn
    here when it fails (below), and a real solve with the figure process under Ctrl-C (below)."""
    beside = _solve(tmp_path, "beside")
    here = _solve(tmp_path, "here", env={"TDCR_NLP_FIGURE_PROCESS": "0"})
    bare = _solve(tmp_path, "bare", "--no-plots")
    assert not beside & PLOTTING  # matplotlib was imported in the figure process only
    assert "matplotlib" in here and not here & {"plotly", "_plotly_utils"}
    assert not bare & PLOTTING
    for name in ("shape_step1.png", "shape_step2.png"):
        drawn = (tmp_path / "beside" / name).read_bytes()
        assert drawn[:8] == b"\x89PNG\r\n\x1a\n" and drawn == (tmp_path / "here" / name).read_bytes()
    assert not list((tmp_path / "bare").glob("*.png"))
    for out in ("beside", "here", "bare"):
        assert "Plotly.newPlot" in (tmp_path / out / "result.html").read_text()


def test_figures_the_child_process_did_not_deliver_are_drawn_here(tmp_path):
    """The figure process killed before it drew anything: every figure is still written, the same bytes."""
    scenario = tmp_path / "tiny.yaml"
    scenario.write_text(yaml.safe_dump(tiny_scenario()))
    code = f"""
import os, signal
from pathlib import Path
from tdcr_nlp.analysis.sequence import SequenceRunner
from tdcr_nlp.plotting import plot_step
from tdcr_nlp.figure_files import ShapeFigures
from tdcr_nlp.results_io import save_figure
from tdcr_nlp.scenario import load_scenario

scenario = load_scenario({str(scenario)!r})
figures = ShapeFigures()
assert figures.child_pid is not None
os.kill(figures.child_pid, signal.{signal.SIGKILL.name})
result = SequenceRunner(scenario.robot, scenario.model, scenario.solver).run(scenario.steps, scenario.environment)
figures.add("shape_step1.png", result.steps[0], "tiny")
written = figures.write(Path({str(tmp_path)!r}))
save_figure(Path({str(tmp_path)!r}) / "reference.png", plot_step(result.steps[0], title="tiny"))
print([str(p) for p in written])
"""
    done = _python(code)
    assert done.returncode == 0, done.stderr
    assert (tmp_path / "shape_step1.png").read_bytes() == (tmp_path / "reference.png").read_bytes()


def test_cores_loaded_from_the_store_share_the_functions_of_the_curvatures_alone(tmp_path):
    """The Functions of the curvatures alone (``rod_lengths``, ``backbone_curves``, the disk frames and the tip
    pose) are stored once per robot and model, in an entry of their own, and loaded once: the cores' entries do
    not hold them, a second core takes them from the first, and they are the Functions a fresh build makes."""
    import numpy as np

    from tdcr_nlp.model.problem import (PORTION_FREE_FUNCTIONS, ModelOptions, build_core, build_core_uncached,
                                        geometry_key, set_core_store)
    from tdcr_nlp.robot import seed_robot
    from tdcr_nlp.solve.disk_cache import FunctionStore, build_cache_directory, cache_at, set_build_cache

    class Spy(FunctionStore):
        asked: list = []

        def load(self, robot, options, n_portions, names):
            self.asked.append((n_portions, set(names)))
            return super().load(robot, options, n_portions, names)

    robot, options = geometry_key(seed_robot(n_disks=4, lock_disks=(0, 2, 4))), ModelOptions(rod_points=2)
    previous = build_cache_directory()
    try:
        set_core_store(Spy(cache_at(tmp_path)))
        build_core(robot, options, 0), build_core(robot, options, 1)  # built and stored
        build_core.cache_clear()
        Spy.asked.clear()
        zero, one = build_core(robot, options, 0), build_core(robot, options, 1)  # loaded
        assert [n for n, _ in Spy.asked] == [None, 0, 1]
        assert Spy.asked[0][1] == set(PORTION_FREE_FUNCTIONS)
        assert not set(PORTION_FREE_FUNCTIONS) & (Spy.asked[1][1] | Spy.asked[2][1])
        stored = sorted(path.name for path in tmp_path.rglob("*.casadi.z"))
        for name in PORTION_FREE_FUNCTIONS:
            assert stored.count(f"{name}.casadi.z") == 1, stored
        fresh = build_core_uncached(robot, options, 1)
        q = np.random.default_rng(3).normal(scale=2.0, size=fresh.functions["rod_lengths"].size1_in(0))
        for name in PORTION_FREE_FUNCTIONS:
            assert one.functions[name] is zero.functions[name]
            for ours, built in zip(one.functions[name].call([q]), fresh.functions[name].call([q]), strict=True):
                np.testing.assert_array_equal(ours.full(), built.full())
    finally:
        set_build_cache(previous)


def test_a_core_loaded_from_the_store_deserialises_a_function_only_when_it_is_first_asked_for(tmp_path):
    """The store reads a core's entry, but each Function is deserialised when first asked for (a compiled run
    asks for none of the VM's), once, and equals the freshly built one; ``disk_frames`` and ``tip_pose_jacobian``
    are made on first use too, each loading only its own Function of the curvatures."""
    import numpy as np

    from tdcr_nlp.model.problem import ModelOptions, build_core, build_core_uncached, geometry_key, set_core_store
    from tdcr_nlp.model.statics_build import DeferredFunction
    from tdcr_nlp.robot import seed_robot
    from tdcr_nlp.solve import disk_cache

    robot, options = geometry_key(seed_robot(n_disks=4, lock_disks=(0, 2, 4))), ModelOptions(rod_points=2)
    previous = disk_cache.build_cache_directory()
    made: list[str] = []
    original = disk_cache.function_from_bytes

    def counted(data):
        function = original(data)
        made.append(function.name())
        return function

    try:
        set_core_store(disk_cache.FunctionStore(disk_cache.cache_at(tmp_path)))
        build_core(robot, options, 1)  # built and stored
        build_core.cache_clear()
        disk_cache.function_from_bytes = counted
        core = build_core(robot, options, 1)  # loaded
        assert made == [] and core.build_key == (robot, options, 1)
        entries = core.functions.entries(("residual", "rod_lengths"))
        assert all(isinstance(f, DeferredFunction) for f in entries.values())
        assert "residual_jacobian" in core.functions and not dict.__contains__(core.functions, "residual_jacobian")
        first = core.functions["residual_jacobian"]
        assert made == ["residual_jacobian"] and core.functions["residual_jacobian"] is first
        frames = core.functions["disk_frames"]  # a wrapper over its own deferred Function of the curvatures only
        assert made == ["residual_jacobian", "disk_frames_of_curvatures"]
        pose = core.functions["tip_pose_jacobian"]  # (a run without a compliance never loads this one)
        assert made == ["residual_jacobian", "disk_frames_of_curvatures", "tip_pose_jacobian_of_curvatures"]
        assert core.functions["disk_frames"] is frames and core.functions["tip_pose_jacobian"] is pose
        fresh = build_core_uncached(robot, options, 1)
        rng = np.random.default_rng(4)
        x, p = rng.normal(scale=2.0, size=core.n_x), rng.normal(size=core.parameter_blocks.size)
        for ours, built in zip(first.call([x, p]), fresh.functions["residual_jacobian"].call([x, p]), strict=True):
            np.testing.assert_array_equal(ours.full(), built.full())
        np.testing.assert_array_equal(frames(x).full(), fresh.functions["disk_frames"](x).full())
        for ours, built in zip(pose.call([x]), fresh.functions["tip_pose_jacobian"].call([x]), strict=True):
            np.testing.assert_array_equal(ours.full(), built.full())
    finally:
        disk_cache.function_from_bytes = original
        disk_cache.set_build_cache(previous)


def test_ctrl_c_with_the_figure_process_running_exits_130_and_leaves_no_process(tmp_path):
    """A real Ctrl-C (SIGINT to the whole process group, as a terminal sends it) while the models are built and
    the figure process is up (sent when that child process appears; seed case 1 with three more steps, so three
    models are still to be built): exit 130 with one line, and no process of the group is left behind."""
    import time

    env = {**os.environ, "PYTHONPATH": str(ROOT), "OPENBLAS_NUM_THREADS": "1", "TDCR_NLP_CACHE": str(tmp_path / "c")}
    process = subprocess.Popen([sys.executable, "-m", "tdcr_nlp", "solve", str(long_case1(tmp_path)),
                                "--out", str(tmp_path / "out"), "--no-cache"], cwd=ROOT, env=env,
                               stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True,
                               preexec_fn=default_sigint)
    deadline = time.monotonic() + 120.0
    while not child_pids(process.pid) and process.poll() is None and time.monotonic() < deadline:
        time.sleep(0.005)
    time.sleep(0.05)  # the child's first lines (its own SIGINT handling) run
    os.killpg(process.pid, signal.SIGINT)
    _, err = process.communicate(timeout=120)
    if process.returncode == 0:
        pytest.skip("the run finished before the signal arrived")
    assert process.returncode == 130, err
    assert "Traceback" not in err and len(err.strip().splitlines()) == 1 and err.startswith("interrupted while")
    deadline = time.monotonic() + 10.0
    while time.monotonic() < deadline:
        try:
            os.killpg(process.pid, 0)  # is any process of the group (the figure process) still there?
        except ProcessLookupError:
            return
        time.sleep(0.1)
    raise AssertionError("a process of the command's group outlived it")


@pytest.mark.parametrize("arguments, draws", [
    (["solve", "case.yaml", "--out", "o"], True),
    (["--debug", "solve", "case.yaml", "--out", "o", "--quiet"], True),
    (["solve", "case.yaml", "--out", "o", "--no-plots"], False),
    (["solve", "--help"], False),
    (["study", "s.yaml", "--out", "o"], False),
    ([], False),
])
def test_the_entry_point_starts_the_figure_process_early_only_for_a_solve_with_figures(arguments, draws):
    from tdcr_nlp.entry import draws_shape_figures

    assert draws_shape_figures(arguments) is draws


def test_a_figure_process_started_before_the_heavy_imports_is_taken_over_and_imports_no_model(tmp_path):
    """``start_early`` (what the entry point calls for ``solve``) forks before numpy and CasADi are imported; the
    next ShapeFigures takes that child over. Once the child has loaded matplotlib's libraries, its memory map still
    names no CasADi library (it imports no model), and it draws the figure it is sent."""
    if not Path("/proc/self/maps").exists():
        pytest.skip("needs /proc to see the child's libraries")
    scenario = tmp_path / "tiny.yaml"
    scenario.write_text(yaml.safe_dump(tiny_scenario()))
    code = f"""
import sys, time
from pathlib import Path
from tdcr_nlp import figure_files
assert "casadi" not in sys.modules and "numpy" not in sys.modules
figure_files.start_early()
early = figure_files._EARLY[0][0].pid
from tdcr_nlp.analysis.sequence import SequenceRunner
from tdcr_nlp.scenario import load_scenario
figures = figure_files.ShapeFigures()
assert figures.child_pid == early and not figure_files._EARLY
deadline = time.monotonic() + 120.0
while "matplotlib" not in Path(f"/proc/{{early}}/maps").read_text() and time.monotonic() < deadline:
    time.sleep(0.05)
maps = Path(f"/proc/{{early}}/maps").read_text()
scenario = load_scenario({str(scenario)!r})
result = SequenceRunner(scenario.robot, scenario.model, scenario.solver).run(scenario.steps, scenario.environment)
figures.add("shape_step1.png", result.steps[0], "tiny")
drawn = figures._collect()
print("matplotlib" in maps, "casadi" in maps, drawn["shape_step1.png"][:4] == b"\\x89PNG")
"""
    done = _python(code, env={"TDCR_NLP_CACHE": str(tmp_path / "c")})
    assert done.returncode == 0, done.stderr
    assert done.stdout.split() == ["True", "False", "True"]


def test_solve_through_the_entry_point_writes_the_figures_drawn_in_process(tmp_path):
    """``python -m tdcr_nlp solve`` (the figure process started early) writes the PNG bytes that the same solve
    draws in-process (``TDCR_NLP_FIGURE_PROCESS=0``)."""
    scenario = tmp_path / "tiny.yaml"
    scenario.write_text(yaml.safe_dump(tiny_scenario()))
    env = dict(os.environ, PYTHONPATH=str(ROOT), TDCR_NLP_CACHE=str(tmp_path / "c"))
    for out, extra in (("early", {}), ("here", {"TDCR_NLP_FIGURE_PROCESS": "0"})):
        done = subprocess.run([sys.executable, "-m", "tdcr_nlp", "solve", str(scenario), "--out", str(tmp_path / out),
                               "--quiet"], cwd=ROOT, env={**env, **extra}, capture_output=True, text=True, timeout=300)
        assert done.returncode == 0, done.stderr
    drawn = sorted((tmp_path / "early").glob("*.png"))
    assert drawn and all(path.read_bytes() == (tmp_path / "here" / path.name).read_bytes() for path in drawn)


def test_a_large_robot_s_entries_are_stored_beside_the_build_and_written_when_the_process_ends(tmp_path):
    """A robot with more than STORE_BESIDE_DISKS disks: ``build_core`` returns while a forked child writes its
    entries; loading the same core waits for that child and gets the stored Functions (the same values bit for
    bit). A process that builds one and exits has written its entries when it has ended (it waits at exit)."""
    code = f"""
import numpy as np
from tdcr_nlp.model.problem import STORE_BESIDE_DISKS, ModelOptions, build_core, geometry_key
from tdcr_nlp.robot import seed_robot
from tdcr_nlp.solve import disk_cache, store_beside
disk_cache.set_build_cache({str(tmp_path / "a")!r})
n = STORE_BESIDE_DISKS + 1
robot = geometry_key(seed_robot(n_disks=n, lock_disks=(0, n)))
built = build_core(robot, ModelOptions(rod_points=2), 0)
assert store_beside.pending() == 2, "both entries stored by children"
build_core.cache_clear()
loaded = build_core(robot, ModelOptions(rod_points=2), 0)  # waits for the child, then loads
assert store_beside.pending() == 0
x, p = np.full(built.n_x, 0.3), np.zeros(built.parameter_blocks.size)
p[built.parameter_blocks.slices["tensions"]] = 1.0
for name in ("residual", "residual_jacobian"):
    assert loaded.functions[name] is not built.functions[name]
    np.testing.assert_array_equal(loaded.functions[name](x, p)[0].full(), built.functions[name](x, p)[0].full())
disk_cache.set_build_cache({str(tmp_path / "b")!r})
build_core(robot, ModelOptions(rod_points=2), 0)
assert store_beside.pending() >= 1  # left to the exit handler
print("ok")
"""
    done = _python(code)
    assert done.returncode == 0 and done.stdout.split() == ["ok"], done.stderr
    for folder in ("a", "b"):  # both entries (the core's and its curvatures' Functions) complete, no .tmp left
        entries = sorted(path.parent.name.split("_")[0] for path in (tmp_path / folder).rglob("MANIFEST.json"))
        assert entries == ["core", "curvatures"], entries
        assert not list((tmp_path / folder).rglob("*.tmp"))


# the entry point with a stand-in command: it registers an exit handler, writes to (buffered) stdout, keeps an
# object whose finaliser speaks at the interpreter's teardown, and returns 7 or raises SystemExit(5)
ENDING = """
import atexit, os, sys
import tdcr_nlp.entry as entry


class Loud:
    def __del__(self, write=os.write):  # (bound now: the teardown may have cleared the module's names)
        write(1, b"torn down\\n")


def command():
    atexit.register(lambda: sys.stdout.write("handler ran\\n"))
    sys.stdout.write("written\\n")  # buffered (a pipe): written by the flush at the end
    globals()["kept"] = Loud()
    if sys.argv[1] == "raise":
        raise SystemExit(5)
    return 7


entry.console_main = command
if sys.argv[1] == "traced":
    sys.settrace(lambda frame, event, argument: None)  # as a debugger or coverage does
sys.exit(entry.main())
"""


@pytest.mark.parametrize("how, code, torn_down", [("return", 7, False), ("raise", 5, True), ("traced", 7, True)])
def test_the_entry_point_ends_after_every_exit_handler_without_the_teardown(how, code, torn_down):
    """A command that returned: its exit code, everything it wrote to a pipe, the exit handlers it registered run,
    and no interpreter teardown (the finaliser of an object still referenced does not run). A command that left by
    an exception or SystemExit, or one run under a tracer, ends as Python ends it, teardown included."""
    environment = dict(os.environ, PYTHONPATH=str(ROOT))
    done = subprocess.run([sys.executable, "-c", ENDING, how], cwd=ROOT, env=environment, capture_output=True,
                          text=True, timeout=120)
    assert done.returncode == code, done.stderr
    assert done.stdout.splitlines() == ["written", "handler ran"] + (["torn down"] if torn_down else [])
    assert done.stderr == ""
