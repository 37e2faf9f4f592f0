"""The repository documents its own model and file contract (docs/model.md, docs/scenario.md).

These tests fail when a key is added to a file schema, a field to ``ModelOptions``, a formulation, a solver
method or a result key without the documentation saying what it is.
"""

from __future__ import annotations

import dataclasses
import re
import types
from pathlib import Path
from typing import Annotated, Union, get_args, get_origin

import pytest
from pydantic import BaseModel

from tdcr_nlp import inverse_config, study_config
from tdcr_nlp.model.problem import LOCKING_FORMULATIONS, ModelOptions
from tdcr_nlp.scenario import ScenarioFile
from tdcr_nlp.solve.backends import METHODS

DOCS = Path(__file__).resolve().parent.parent / "docs"


def _text(name: str) -> str:
    return (DOCS / name).read_text(encoding="utf-8")


def _models_in(annotation) -> list[tuple[str, type[BaseModel]]]:
    """The pydantic models reachable from a field annotation, each with its path suffix
    (``[]`` for list items, ``.<id>`` for mapping values)."""
    origin = get_origin(annotation)
    if isinstance(annotation, type) and issubclass(annotation, BaseModel):
        return [("", annotation)]
    if origin is Annotated:
        return _models_in(get_args(annotation)[0])
    if origin in (Union, types.UnionType):
        return [m for arg in get_args(annotation) for m in _models_in(arg)]
    if origin is list:
        return [("[]" + suffix, model) for suffix, model in _models_in(get_args(annotation)[0])]
    if origin is dict:
        return [(".<id>" + suffix, model) for suffix, model in _models_in(get_args(annotation)[1])]
    return []


def key_paths(model: type[BaseModel], prefix: str = "", aliases: dict | None = None) -> list[str]:
    """Every key of a file schema as a dotted path: ``robot.tendons[].end_disk``, ``configurations.<id>.group``.

    ``aliases`` maps a nested schema that appears under several keys to the placeholder the documentation
    describes it under once (``<step>.locked``); every key of it is then listed under the placeholder.
    """
    aliases = aliases or {}
    paths = []
    for name, info in model.model_fields.items():
        path = prefix + name
        paths.append(path)
        for suffix, inner in _models_in(info.annotation):
            inner_prefix = aliases[inner] + "." if inner in aliases else path + suffix + "."
            paths += [p for p in key_paths(inner, inner_prefix, aliases) if p not in paths]
    return paths


ALIASES = {inverse_config.InverseStepFile: "<step>", study_config.CosseratGridFile: "<grid>"}


def _section(text: str, heading: str) -> str:
    """The text under ``heading`` up to the next third-level heading (the heading must exist)."""
    parts = text.split(heading, 1)
    assert len(parts) == 2, f"docs/scenario.md has no section {heading!r}"
    return parts[1].split("\n### ", 1)[0]


def _documented(path: str, text: str) -> bool:
    return f"`{path}`" in text


def test_key_paths_walk_the_schema():
    paths = key_paths(ScenarioFile)
    assert "robot.tendons[].end_disk" in paths
    assert "sequence[].loads[].force_N" in paths
    assert "model.tolerance_m" in paths
    assert len(paths) == len(set(paths)) > 40


def test_every_scenario_key_is_documented():
    text = _text("scenario.md")
    missing = [p for p in key_paths(ScenarioFile) if not _documented(p, text)]
    assert not missing, f"docs/scenario.md does not document the scenario keys {missing}"


@pytest.mark.parametrize("kind", sorted(study_config.SCHEMAS))
def test_every_study_key_is_documented(kind):
    body = _section(_text("scenario.md"), f"### Study `kind: {kind}`")
    missing = [p for p in key_paths(study_config.SCHEMAS[kind], aliases=ALIASES) if not _documented(p, body)]
    assert not missing, f"docs/scenario.md, study kind {kind}: undocumented keys {missing}"


@pytest.mark.parametrize("kind", sorted(inverse_config.SCHEMAS))
def test_every_inverse_key_is_documented(kind):
    text = _text("scenario.md")
    body = _section(text, f"### Inverse problem `kind: {kind}`")
    common = "".join(_section(text, heading)
                     for heading in ("### Keys of every inverse-problem file", "### An inverse-problem step `<step>`"))
    missing = [p for p in key_paths(inverse_config.SCHEMAS[kind], aliases=ALIASES) if not _documented(p, body + common)]
    assert not missing, f"docs/scenario.md, inverse kind {kind}: undocumented keys {missing}"


def test_choices_are_documented():
    text = _text("scenario.md")
    for name in (*LOCKING_FORMULATIONS, *METHODS):
        assert f"`{name}`" in text, f"docs/scenario.md does not name {name}"


def test_result_keys_are_documented():
    """Every key the writers put into result.json (steps, settings, compliance record) is listed."""
    package = Path(__file__).resolve().parent.parent / "tdcr_nlp"
    keys = set()
    for module in ("results_io.py", "cli.py", "analysis/compliance.py"):
        source = (package / module).read_text(encoding="utf-8")
        keys |= set(re.findall(r'^\s+"([a-z_0-9]+)":', source, flags=re.MULTILINE))
    assert {"success", "disk_frames", "tip_position_m", "residual_norm", "cmi", "residual_norm_units"} <= keys
    text = _text("scenario.md")
    missing = sorted(k for k in keys if f"`{k}`" not in text)
    assert not missing, f"docs/scenario.md does not document the result.json keys {missing}"


def test_model_options_and_formulations_are_documented():
    text = _text("model.md")
    for field in dataclasses.fields(ModelOptions):
        assert f"`{field.name}`" in text, f"docs/model.md does not document ModelOptions.{field.name}"
    for name in (*LOCKING_FORMULATIONS, *METHODS):
        assert f"`{name}`" in text, f"docs/model.md does not describe {name}"


def test_model_defaults_match_the_code():
    """The defaults table of docs/model.md states ModelOptions' defaults."""
    text = _text("model.md")
    rows = dict(re.findall(r"^\| `([a-z_]+)` \| ([^|]+) \|", text, flags=re.MULTILINE))
    defaults = ModelOptions()
    for field in dataclasses.fields(ModelOptions):
        value = getattr(defaults, field.name)
        shown = rows[field.name].strip()
        if isinstance(value, bool):
            assert shown == str(value).lower(), field.name
        elif isinstance(value, str):
            assert shown == f"`{value}`", field.name
        else:
            assert float(shown.split()[0]) == value, field.name


def test_docs_do_not_depend_on_the_spec():
    """The repository's documentation stands alone: it does not send the reader to the shared spec."""
    for name in ("model.md", "scenario.md"):
        assert "MODEL.md" not in _text(name) and "SCENARIO.md" not in _text(name), name


def test_readme_links_the_docs():
    readme = (DOCS.parent / "README.md").read_text(encoding="utf-8")
    assert "docs/model.md" in readme and "docs/scenario.md" in readme
