"""The pipeline's import rule: each layer imports only from earlier ones; only tdcr_nlp.model creates
CasADi symbols; no star imports."""

from __future__ import annotations

import ast
import re
from pathlib import Path

PACKAGE = Path(__file__).resolve().parents[1] / "tdcr_nlp"
LAYERS = {
    "errors": 0,
    "cache": 0,
    "robot": 1,
    "loading": 1,
    "model": 2,
    "solve": 3,
    "analysis": 4,
    "scenario": 5,
    "yaml_reader": 5,
    "study_config": 5,
    "inverse_config": 5,
    "results_io": 5,
    "plotting": 5,
    "report": 5,
    "study_report": 5,
    "explorer": 5,
    "cli": 5,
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
