"""A bounded in-process cache keyed by value (layer 0: used by every layer that keeps built objects).

The built CasADi objects a process keeps (IPOPT solvers, Gauss-Newton Functions, curvature-only Functions of
loaded cores) are large, and a long-lived process (the explorer, a study worker placing locks over hundreds of
layouts) may ask for many different ones. :class:`BoundedCache` keeps at most ``maxsize`` of them and forgets
the least recently used one first. Keys are values (frozen dataclasses, tuples), never ``id()``, so a key
cannot be reused by an unrelated object.
"""

from __future__ import annotations

from collections import OrderedDict
from collections.abc import Hashable
from typing import Generic, TypeVar

from tdcr_nlp.errors import OptionsError

V = TypeVar("V")


class BoundedCache(Generic[V]):
    """A mapping of at most ``maxsize`` entries with least-recently-used eviction.

    ``get`` and ``in`` count as a use of the entry; ``put`` inserts (or refreshes) it and evicts the least
    recently used entries beyond ``maxsize``.
    """

    def __init__(self, maxsize: int) -> None:
        if maxsize < 1:
            raise OptionsError(f"maxsize must be >= 1; got {maxsize}")
        self.maxsize = maxsize
        self._entries: OrderedDict[Hashable, V] = OrderedDict()

    def get(self, key: Hashable) -> V | None:
        """The value stored under ``key`` (now the most recently used), or None."""
        if key not in self._entries:
            return None
        self._entries.move_to_end(key)
        return self._entries[key]

    def put(self, key: Hashable, value: V) -> None:
        """Store ``value`` under ``key``; forget the least recently used entries beyond ``maxsize``."""
        self._entries[key] = value
        self._entries.move_to_end(key)
        while len(self._entries) > self.maxsize:
            self._entries.popitem(last=False)

    def __contains__(self, key: Hashable) -> bool:
        return key in self._entries

    def __len__(self) -> int:
        return len(self._entries)

    def keys(self) -> list[Hashable]:
        """The keys, least recently used first."""
        return list(self._entries)

    def clear(self) -> None:
        self._entries.clear()
