"""Fuzzing the command line with mutated scenarios (hypothesis, derandomized: the same examples every run).

A valid tiny scenario is mutated (a value replaced by another of any type or magnitude, a key removed, an
unknown key added, the text cut short); the CLI must exit 0, 1 or 2 and never print a traceback. ``validate``
takes many examples (it is cheap); ``solve`` takes fewer, with numeric mutations that keep the robot small,
and many more in the ``slow`` run. A fixed example count, not a time budget: every run checks the same cases,
however loaded the machine.
"""

from __future__ import annotations

import json

import pytest
import yaml
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from test_faults import TINY, TRACEBACK, forget_builds, run_cli

SETTINGS = dict(derandomize=True, deadline=None, database=None,
                suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow])

ANY_VALUE = st.one_of(
    st.none(), st.booleans(), st.integers(min_value=-10**30, max_value=10**30),
    st.floats(allow_nan=True, allow_infinity=True), st.sampled_from([0, 1, -1, 1e308, -1e308, 1e-308, 5e-324]),
    st.text(max_size=12), st.lists(st.floats(allow_nan=False, width=32), max_size=5),
    st.dictionaries(st.text(max_size=5), st.integers(), max_size=3),
)


def _paths(value, prefix=()):
    """Every key path of a nested dict/list document."""
    yield prefix
    if isinstance(value, dict):
        for key, item in value.items():
            yield from _paths(item, prefix + (key,))
    elif isinstance(value, list):
        for index, item in enumerate(value):
            yield from _paths(item, prefix + (index,))


def _get(document, path):
    for part in path:
        document = document[part]
    return document


PATHS = [p for p in _paths(TINY) if p]
NUMERIC_PATHS = [p for p in PATHS if isinstance(_get(TINY, p), float)]


def _mutated(path, action, value) -> dict:
    document = json.loads(json.dumps(TINY))
    parent = _get(document, path[:-1])
    key = path[-1]
    if action == "replace":
        parent[key] = value
    elif action == "delete":
        del parent[key]
    elif action == "unknown-key" and isinstance(parent, dict):
        parent[f"{key}_x"] = value
    elif action == "duplicate" and isinstance(parent, list):
        parent.append(parent[key])
    return document


@settings(max_examples=150, **SETTINGS)
@given(path=st.sampled_from(PATHS),
       action=st.sampled_from(["replace", "replace", "delete", "unknown-key", "duplicate"]),
       value=ANY_VALUE, cut=st.one_of(st.none(), st.integers(min_value=0, max_value=2000)))
def test_validate_never_crashes_on_mutated_scenarios(tmp_path_factory, path, action, value, cut):
    text = yaml.safe_dump(_mutated(path, action, value), allow_unicode=True)
    if cut is not None:
        text = text[:cut]
    file = tmp_path_factory.mktemp("fuzz") / "s.yaml"
    file.write_text(text)
    code, out, err = run_cli(["validate", str(file)])
    assert code in (0, 2), out + err
    assert TRACEBACK not in out + err


MAGNITUDES = st.one_of(st.floats(min_value=-1e6, max_value=1e6, allow_nan=False),
                       st.sampled_from([0.0, 1e-9, 1e-6, 1e3, 1e6, -1e-9]))


def _solve_never_crashes(tmp_path_factory, path, value) -> None:
    folder = tmp_path_factory.mktemp("fuzzsolve")
    file = folder / "s.yaml"
    file.write_text(yaml.safe_dump(_mutated(path, "replace", value)))
    forget_builds()
    code, out, err = run_cli(["solve", str(file), "--out", str(folder / "out"), "--no-plots", "--no-cache", "--quiet"])
    assert code in (0, 1, 2), out + err
    assert TRACEBACK not in out + err
    assert (code == 2) == (not (folder / "out").exists())  # exit 2: nothing written; otherwise a result file
    if code != 2:
        assert json.loads((folder / "out" / "result.json").read_text())["success"] == (code == 0)


@pytest.mark.slow  # ten solves; the default run keeps the validation fuzz below and the fault corpus
@settings(max_examples=10, **SETTINGS)
@given(path=st.sampled_from(NUMERIC_PATHS), value=MAGNITUDES)
def test_solve_never_crashes_on_mutated_values(tmp_path_factory, path, value):
    _solve_never_crashes(tmp_path_factory, path, value)


@pytest.mark.slow
@settings(max_examples=80, **SETTINGS)
@given(path=st.sampled_from(NUMERIC_PATHS), value=MAGNITUDES)
def test_solve_never_crashes_on_many_mutated_values(tmp_path_factory, path, value):
    _solve_never_crashes(tmp_path_factory, path, value)


def teardown_module(module) -> None:
    from tdcr_nlp.solve.disk_cache import set_build_cache

    set_build_cache(None)
    forget_builds()
