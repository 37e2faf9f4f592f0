"""YAML text -> Python data for every file kind (layer 5): YAML 1.2 numbers, duplicate keys, NUL bytes and
deep nesting reported as problems (:class:`~tdcr_nlp.errors.ScenarioError`), never as a crash.

PyYAML's composer recurses once per nesting level, so a file nested a few hundred levels deep would exhaust the
stack; the tokens are counted first (without recursion) and more than ``MAX_NESTING`` levels is a problem.
"""

from __future__ import annotations

import os
import re
from pathlib import Path
from typing import Any

import yaml

from tdcr_nlp.errors import ScenarioError

ROOT = "(root)"


class _Loader(yaml.SafeLoader):
    """Safe loader that reads ``1e-3`` as a number (as YAML 1.2 does) and records duplicate keys."""

    def __init__(self, stream: str):
        super().__init__(stream)
        self.duplicates: list[str] = []

    def construct_mapping(self, node: yaml.MappingNode, deep: bool = False) -> dict:
        seen = set()
        for key_node, _ in node.value:
            if isinstance(key_node, yaml.ScalarNode):
                if key_node.value in seen:
                    mark = key_node.start_mark
                    self.duplicates.append(
                        f"line {mark.line + 1}, column {mark.column + 1}: expected each key once per mapping; "
                        f"found '{key_node.value}' again"
                    )
                seen.add(key_node.value)
        return super().construct_mapping(node, deep=deep)


_Loader.add_implicit_resolver(
    "tag:yaml.org,2002:float",
    re.compile(r"^[-+]?(?:[0-9][0-9_]*)(?:\.[0-9_]*)?[eE][-+]?[0-9]+$"),
    list("-+0123456789"),
)


MAX_NESTING = 50  # deeper YAML is no scenario; PyYAML's recursive composer would exhaust the stack


def _nesting_problem(text: str) -> str | None:
    """A problem when the text nests more than MAX_NESTING levels (found by scanning tokens, not recursion)."""
    depth = 0
    try:
        for token in yaml.scan(text, Loader=yaml.SafeLoader):
            if isinstance(token, (yaml.FlowSequenceStartToken, yaml.FlowMappingStartToken,
                                  yaml.BlockSequenceStartToken, yaml.BlockMappingStartToken)):
                depth += 1
                if depth > MAX_NESTING:
                    mark = token.start_mark
                    return (f"line {mark.line + 1}, column {mark.column + 1}: expected at most {MAX_NESTING} "
                            f"levels of nesting; found more")
            elif isinstance(token, (yaml.FlowSequenceEndToken, yaml.FlowMappingEndToken, yaml.BlockEndToken)):
                depth -= 1
    except yaml.YAMLError:
        return None  # the parser below reports it with its line and column
    return None


def read_yaml(text: str, source: str) -> tuple[Any, list[str]]:
    """Parse YAML text; return the data and any duplicate-key problems."""
    loader = None
    try:
        deep = _nesting_problem(text)
        if deep is not None:
            raise ScenarioError(source, [deep])
        loader = _Loader(text)  # reads the stream's first characters: a NUL byte fails here already
        return loader.get_single_data(), loader.duplicates
    except yaml.MarkedYAMLError as exc:
        mark = exc.problem_mark or exc.context_mark
        where = f"line {mark.line + 1}, column {mark.column + 1}" if mark else ROOT
        detail = " ".join(part for part in (exc.context, exc.problem) if part)
        raise ScenarioError(source, [f"{where}: expected valid YAML; found a YAML error ({detail})"]) from None
    except yaml.reader.ReaderError as exc:
        code = ord(exc.character) if isinstance(exc.character, str) else int(exc.character)
        raise ScenarioError(source, [f"character {exc.position}: expected printable text; found the control "
                                     f"character #x{code:04x}"]) from None
    except yaml.YAMLError as exc:
        raise ScenarioError(source, [f"{ROOT}: expected valid YAML; found a YAML error ({exc})"]) from None
    except RecursionError:
        raise ScenarioError(source, [f"{ROOT}: expected at most {MAX_NESTING} levels of nesting; found more"]) from None
    finally:
        if loader is not None:
            loader.dispose()


MAX_INPUT_BYTES = 10 * 2**20  # a scenario, study or inverse file is a few kB; stops /dev/zero or a stray dump


def read_at_most(path: Path, limit: int) -> bytes | None:
    """A file's first bytes, or None when it holds more than ``limit`` (read no further: a device such as
    /dev/zero never ends); raises ``OSError``."""
    with path.open("rb") as handle:
        data = handle.read(limit + 1)
    return None if len(data) > limit else data


def read_text(path: Path) -> str:
    """A file's UTF-8 text (at most :data:`MAX_INPUT_BYTES`), or a ScenarioError saying why it cannot be read."""
    try:
        data = read_at_most(path, MAX_INPUT_BYTES)
        if data is None:
            raise ScenarioError(str(path), [f"(file): expected at most {MAX_INPUT_BYTES // 2**20} MB of YAML text; "
                                            "found more"])
        return data.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise ScenarioError(str(path), [f"(file): expected UTF-8 text; found {exc.reason}"]) from None
    except OSError as exc:
        raise ScenarioError(str(path), [f"(file): expected a readable file; found {exc.strerror or exc}"]) from None


def read_yaml_file(path: str | os.PathLike) -> Any:
    """Read a YAML file with this module's loader (YAML 1.2 numbers, duplicate keys reported).

    Raises
    ------
    ScenarioError
        When the file cannot be read, is not valid YAML or repeats a key.
    """
    path = Path(path)
    text = read_text(path)
    data, duplicates = read_yaml(text, str(path))
    if duplicates:
        raise ScenarioError(str(path), duplicates)
    return data
