"""The pipeline's import rule: each layer imports only from earlier ones; only tdcr_nlp.model creates
CasADi symbols; no star imports."""

from __future__ import annotations

import ast
import re
from pathlib import Path

PACKAGE = Path(__file__).resolve().parents[1] / "tdcr_nlp"
LAYERS = {
    "errors": 0,
    "bounded_cache": 0,
    "forking": 0,
    "robot": 1,
    "loading": 1,
    "model": 2,
    "solve": 3,
    "analysis": 4,
    "scenario": 5,
    "scenario_schema": 5,
    "config_files": 5,
    "yaml_reader": 5,
    "study_config": 5,
    "inverse_config": 5,
    "inverse_report": 5,
    "inverse_schema": 5,
    "results_io": 5,
    "plotting": 5,
    "scene_geometry": 5,
    "figure_files": 5,
    "report": 5,
    "study_report": 5,
    "explorer": 5,
    "cli": 5,
    "entry": 5,
    "__main__": 5,
    "checkpoint": 5,
    "progress": 5,
}


def layer_of(module: str) -> int | None:
    parts = module.split(".")
    if parts[0] != "tdcr_nlp" or len(parts) == 1:
        return None
    return LAYERS[parts[1]]


def modules():
    for path in sorted(PACKAGE.rglob("*.py")):
        relative = path.relative_to(PACKAGE.parent).with_suffix("")
        name = ".".join(relative.parts).removesuffix(".__init__")
        yield name, path


def test_every_module_has_a_layer():
    for name, _ in modules():
        if name != "tdcr_nlp":
            assert layer_of(name) is not None, name


def test_imports_only_go_down_the_pipeline():
    violations = []
    for name, path in modules():
        own = layer_of(name)
        if own is None:
            continue
        for node in ast.walk(ast.parse(path.read_text())):
            targets = []
            if isinstance(node, ast.ImportFrom) and node.module and node.module.startswith("tdcr_nlp"):
                targets = [node.module]
            elif isinstance(node, ast.Import):
                targets = [a.name for a in node.names if a.name.startswith("tdcr_nlp")]
            for target in targets:
                other = layer_of(target)
                if other is not None and other > own:
                    violations.append(f"{name} (layer {own}) imports {target} (layer {other})")
    assert violations == []


def test_only_the_model_layer_creates_casadi_symbols():
    pattern = re.compile(r"\b(SX|MX)\.sym\(")
    offenders = [name for name, path in modules()
                 if pattern.search(path.read_text()) and not name.startswith("tdcr_nlp.model")]
    assert offenders == []


def test_no_star_imports():
    for name, path in modules():
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.ImportFrom):
                assert all(alias.name != "*" for alias in node.names), name


def _is_private(name: str) -> bool:
    return name.startswith("_") and not (name.startswith("__") and name.endswith("__"))


def private_imports(source: str) -> list[str]:
    """Names with a leading underscore that ``source`` takes from another module: ``from m import _x`` and
    ``m._x`` on a module bound by ``import m`` (dunders such as ``__version__`` are public)."""
    tree = ast.parse(source)
    modules_bound = {alias.asname or alias.name.split(".")[0]
                     for node in ast.walk(tree) if isinstance(node, ast.Import) for alias in node.names}
    found = []
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom):
            found += [f"from {node.module} import {a.name}" for a in node.names if _is_private(a.name)]
        elif (isinstance(node, ast.Attribute) and _is_private(node.attr) and isinstance(node.value, ast.Name)
              and node.value.id in modules_bound):
            found.append(f"{node.value.id}.{node.attr}")
    return found


def test_the_private_import_scan_finds_what_it_should():
    assert private_imports("from tdcr_nlp.scenario import Rule, _path\nimport os\nos._exit(0)\n") == [
        "from tdcr_nlp.scenario import _path", "os._exit"]
    assert private_imports("from tdcr_nlp import __version__\nself._x = 1\n") == []


# public despite the underscore: the standard library documents os._exit as the way to end a process without its
# cleanup (https://docs.python.org/3/library/os.html#os._exit); the entry point ends with it, after every exit handler
DOCUMENTED_PUBLIC = {"tdcr_nlp/entry.py: os._exit"}


def test_no_private_name_is_imported_from_another_module():
    """A name with a leading underscore is its module's own business: the package, its scripts and its tests use
    only public names of other modules (a shared helper is made public instead)."""
    root = PACKAGE.parent
    paths = [*sorted(PACKAGE.rglob("*.py")), *sorted((root / "scripts").glob("*.py")),
             *sorted((root / "tests").glob("*.py"))]
    found = {f"{path.relative_to(root)}: {name}" for path in paths for name in private_imports(path.read_text())}
    assert found - DOCUMENTED_PUBLIC == set()


def test_errors_raised_on_purpose_are_one_family():
    """tdcr_nlp raises its own errors (tdcr_nlp.errors, all under TdcrError), not bare ValueError, TypeError or
    RuntimeError; an exception class of the package derives from one of them or is module-private control flow."""
    from tdcr_nlp import errors

    bare = ("ValueError", "TypeError", "RuntimeError", "Exception")
    offenders = []
    for name, path in modules():
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.Raise) and isinstance(node.exc, ast.Call) and isinstance(node.exc.func, ast.Name):
                if node.exc.func.id in bare:
                    offenders.append(f"{name}:{node.lineno}: raise {node.exc.func.id}")
    assert offenders == []
    family = [getattr(errors, n) for n in dir(errors) if n.endswith("Error")]
    assert family and all(issubclass(e, errors.TdcrError) for e in family)
    assert issubclass(errors.ModelError, ValueError) and issubclass(errors.OptionsError, errors.InputError)


# Modules that read or write files (issue 12): results (with solve's shape figures, drawn beside the solve),
# scenario and config files, the command line, and the one disk cache (which also keeps the compiled libraries:
# the generated C source, the compiler's output).
FILE_MODULES = {
    "tdcr_nlp.results_io", "tdcr_nlp.figure_files", "tdcr_nlp.scenario", "tdcr_nlp.yaml_reader",
    "tdcr_nlp.study_config", "tdcr_nlp.inverse_config", "tdcr_nlp.cli", "tdcr_nlp.solve.disk_cache",
    "tdcr_nlp.solve.library_cache", "tdcr_nlp.entry",  # (the entry point: os.devnull for a stream whose reader left)
}
FILE_METHODS = {"open", "read_text", "write_text", "read_bytes", "write_bytes", "savefig", "write_html", "write_image",
                "to_csv", "mkdir", "makedirs", "unlink", "rmdir", "rmtree", "touch", "rename", "fdopen", "mkstemp",
                "mkdtemp", "TemporaryDirectory", "NamedTemporaryFile", "generate"}
FILE_FUNCTIONS = {("json", "dump"), ("json", "load"), ("pickle", "dump"), ("pickle", "load"), ("np", "save"),
                  ("np", "savez"), ("np", "savetxt"), ("np", "load"), ("np", "loadtxt"), ("numpy", "save"),
                  ("numpy", "load"), ("sqlite3", "connect"), ("os", "replace"), ("os", "remove"), ("shutil", "copy"),
                  ("shutil", "copyfile"), ("shutil", "move"), ("Function", "load")}


def file_calls(tree: ast.AST) -> list[tuple[int, str]]:
    """``(line, call)`` of every call in ``tree`` that opens, writes, reads or removes a file."""
    found = []
    for node in ast.walk(tree):
        if not isinstance(node, ast.Call):
            continue
        function = node.func
        if isinstance(function, ast.Name) and function.id == "open":
            found.append((node.lineno, "open"))
        elif isinstance(function, ast.Attribute):
            owner = function.value.id if isinstance(function.value, ast.Name) else (
                function.value.attr if isinstance(function.value, ast.Attribute) else None)
            if function.attr in FILE_METHODS or (owner, function.attr) in FILE_FUNCTIONS:
                found.append((node.lineno, f"{owner or '...'}.{function.attr}"))
    return found


def test_file_calls_are_recognised():
    """The scan finds what it looks for (so the rule below can fail)."""
    source = ("open('a')\nPath('b').write_text('x')\nfig.savefig(p)\njson.dump(d, h)\nsqlite3.connect(p)\n"
              "np.save(p, a)\nca.Function.load(p)\nout.mkdir()\nx.replace('a', 'b')\njson.dumps(d)\n")
    assert [call for _, call in file_calls(ast.parse(source))] == [
        "open", "....write_text", "fig.savefig", "json.dump", "sqlite3.connect", "np.save", "Function.load",
        "out.mkdir"]


def test_only_io_modules_read_or_write_files():
    """No module outside results_io, the scenario and config loaders, the CLI, its entry point and the disk cache
    touches files: figures, pages and checkpoints are returned or handed to results_io."""
    offenders = [f"{name}:{line} {call}" for name, path in modules() if name not in FILE_MODULES
                 for line, call in file_calls(ast.parse(path.read_text()))]
    assert offenders == []


# Functions whose positional signature is fixed by a caller outside the package.
POSITIONAL_SIGNATURES = {"tdcr_nlp.cli._show_warning"}  # warnings.showwarning's signature
MAX_POSITIONAL = 5


def long_positional(tree: ast.AST) -> list[tuple[str, int]]:
    """``(name, count)`` of every function taking more than MAX_POSITIONAL positional parameters (self aside)."""
    found = []
    for node in ast.walk(tree):
        if isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef):
            names = [a.arg for a in (*node.args.posonlyargs, *node.args.args) if a.arg not in ("self", "cls")]
            if len(names) > MAX_POSITIONAL:
                found.append((node.name, len(names)))
    return found


def test_the_positional_scan_finds_what_it_should():
    source = ("def f(a, b, c, d, e, g): pass\ndef h(a, b, c, d, e, *, g): pass\n"
              "class C:\n def m(self, a, b, c, d, e): pass\n")
    assert long_positional(ast.parse(source)) == [("f", 6)]


def test_functions_of_many_parameters_take_them_by_keyword():
    """A call with many positional arguments breaks silently when a signature changes: past five parameters the
    rest are keyword-only (``*``)."""
    offenders = [f"{name}.{function} ({count})" for name, path in modules()
                 for function, count in long_positional(ast.parse(path.read_text()))
                 if f"{name}.{function}" not in POSITIONAL_SIGNATURES]
    assert offenders == []
