"""tdcr_nlp.bounded_cache: the bounded, value-keyed caches of built objects (issue 12: "Bounded caches, keyed by
value, not by id()")."""

from __future__ import annotations

import pytest

from tdcr_nlp.analysis.inverse import driver
from tdcr_nlp.bounded_cache import BoundedCache
from tdcr_nlp.errors import OptionsError
from tdcr_nlp.model import problem


def test_least_recently_used_entry_goes_first():
    cache: BoundedCache[str] = BoundedCache(2)
    cache.put(("a", 1), "A")
    cache.put(("b", 2), "B")
    assert cache.get(("a", 1)) == "A"  # a use: "b" is now the least recently used
    cache.put(("c", 3), "C")
    assert len(cache) == 2
    assert ("b", 2) not in cache and cache.get(("b", 2)) is None
    assert cache.keys() == [("a", 1), ("c", 3)]
    cache.put(("a", 1), "A2")  # refresh replaces the value and makes it the most recent
    cache.put(("d", 4), "D")
    assert cache.keys() == [("a", 1), ("d", 4)] and cache.get(("a", 1)) == "A2"
    cache.clear()
    assert len(cache) == 0


def test_keys_are_values_not_identities():
    cache: BoundedCache[int] = BoundedCache(4)
    cache.put(("spec", (1, 2)), 7)
    assert cache.get(("spec", (1, 2))) == 7  # an equal key built anew finds the entry


def test_a_cache_holds_at_least_one_entry():
    with pytest.raises(OptionsError, match="maxsize"):
        BoundedCache(0)


def test_the_process_caches_of_built_objects_are_bounded():
    for cache in (driver._SOLVERS, driver._CONSTRAINT_JACOBIANS, driver._STORED, problem._PORTION_FREE):
        assert isinstance(cache, BoundedCache) and cache.maxsize <= 32
