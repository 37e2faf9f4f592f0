"""Any of the project's YAML files checked by its own loader (layer 5, scenario I/O): what ``tdcr-nlp validate``
runs on each file it is given.

A file's ``kind`` key says what it is (docs/scenario.md): none for a scenario
(:func:`tdcr_nlp.scenario.load_scenario`), a study kind (:func:`tdcr_nlp.study_config.load_study`) or an
inverse-problem kind (:func:`tdcr_nlp.inverse_config.load_inverse`); ``same_shape`` is both a study and an inverse
problem, and a file of that kind is checked as either. Each loader reports every problem of its file, and of the
scenario files it names, at once; nothing is solved.
"""

from __future__ import annotations

import os
from pathlib import Path

from tdcr_nlp.errors import ScenarioError
from tdcr_nlp.scenario_schema import show_value
from tdcr_nlp.yaml_reader import read_yaml_file


def check_file(path: str | os.PathLike) -> str:
    """Validate the scenario, study or inverse-problem file at ``path`` with its loader; returns a one-line summary
    (``ok (...)``).

    Raises
    ------
    ScenarioError
        Every problem of the file (and of the scenario files it names), or a ``kind`` that is none of the
        project's.
    """
    path = Path(path)
    data = read_yaml_file(path)  # (a file that cannot be read or parsed raises here, with the reason)
    kind = data.get("kind") if isinstance(data, dict) else None
    if kind is None:  # a scenario (the scenario loader reports a root that is not a mapping)
        from tdcr_nlp.scenario import load_scenario

        scenario = load_scenario(path)
        return f"ok ({scenario.name}, {len(scenario.steps)} steps)"
    from tdcr_nlp.inverse_schema import SCHEMAS as INVERSE_KINDS
    from tdcr_nlp.study_config import SCHEMAS as STUDY_KINDS

    checks = [check for kinds, check in ((STUDY_KINDS, _study_summary), (INVERSE_KINDS, _inverse_summary))
              if isinstance(kind, str) and kind in kinds]
    if not checks:
        raise ScenarioError(str(path), [
            f"kind: expected a study kind ({', '.join(STUDY_KINDS)}), an inverse-problem kind "
            f"({', '.join(INVERSE_KINDS)}) or no kind (a scenario file); found {show_value(kind)}"])
    # a kind of both (same_shape: the study of seed VI-B and the inverse problem) is whichever the file is; when it
    # is neither, the problems of the likelier one (the fewer) are reported
    failures = []
    for check in checks:
        try:
            return check(path)
        except ScenarioError as error:
            failures.append(error)
    raise min(failures, key=lambda error: len(error.problems))


def _study_summary(path: Path) -> str:
    from tdcr_nlp.study_config import load_study

    study = load_study(path)
    return f"ok ({study.name}, a {study.kind} study)"


def _inverse_summary(path: Path) -> str:
    from tdcr_nlp.inverse_config import load_inverse

    config = load_inverse(path)
    return f"ok ({config.name}, a {config.kind} problem on {config.scenario.name})"


def other_file_problem(kind: object, expected: str) -> str | None:
    """The problem of a file whose ``kind`` (None: no ``kind`` key, a scenario) is another file type's than the
    ``expected`` one that a command reads, naming the command that reads it; None where ``kind`` is none of the
    project's (the caller reports it as it would any unknown value)."""
    from tdcr_nlp.inverse_schema import KIND_COMMAND, SCHEMAS as INVERSE_KINDS
    from tdcr_nlp.study_config import SCHEMAS as STUDY_KINDS

    if kind is None:
        found, commands = "a scenario file (no kind)", ["solve"]
    elif not isinstance(kind, str) or not (kind in STUDY_KINDS or kind in INVERSE_KINDS):
        return None
    else:
        kinds = ([f"a {kind} study"] if kind in STUDY_KINDS else []) + (
            [f"a {kind} inverse problem"] if kind in INVERSE_KINDS else [])
        found = f"{' or '.join(kinds)} file"
        commands = (["study"] if kind in STUDY_KINDS else []) + (
            [KIND_COMMAND[kind]] if kind in INVERSE_KINDS else [])
    runs = " or ".join(f"`tdcr-nlp {command} FILE --out DIR`" for command in commands)
    return f"kind: expected {expected}; found {found}, which {runs} reads"
