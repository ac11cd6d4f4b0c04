"""The one cache of built solvers and compiled CasADi Functions.

Building an NLP solver or a Newton Function costs 10-1000x its solve, so everything built for a
*structure* (plant spec, front-end schedule, grid, end condition, solver settings; never the move's
numbers, which enter as parameters and bounds) is kept here, least recently used first out.
Keys are tuples ``(namespace, structure key)``: ``"nlp"`` for multiple-shooting transcriptions,
``"stepper"`` for numeric plant steps, ``"newton"`` for the bang-bang re-solve Functions.
Per-object memos (a plant's own exact-step Function) live on the object instead.
The cache is per process: worker processes of a cycle or sweep build their own
(see :mod:`wb_ocp.parallel`).
"""

from __future__ import annotations

import hashlib
import json
from collections import OrderedDict
from collections.abc import Callable, Hashable
from typing import Any

#: Entries kept (a transcription of the robust nonlinear descent holds ~10 MB).
CACHE_SIZE = 64


class Cache:
    """LRU cache ``key -> built object``, with hit and miss counts."""

    def __init__(self, size: int = CACHE_SIZE) -> None:
        self.size = size
        self._d: OrderedDict[Hashable, Any] = OrderedDict()
        self.hits = 0
        self.misses = 0

    def get(self, key: Hashable, build: Callable[[], Any]) -> Any:
        """The object under ``key``, built by ``build()`` on first use."""
        if key in self._d:
            self._d.move_to_end(key)
            self.hits += 1
            return self._d[key]
        self.misses += 1
        obj = build()
        self._d[key] = obj
        if len(self._d) > self.size:
            self._d.popitem(last=False)
        return obj

    def __contains__(self, key: Hashable) -> bool:
        return key in self._d

    def __len__(self) -> int:
        return len(self._d)

    def clear(self) -> None:
        self._d.clear()


#: The process-wide cache.
CACHE = Cache()


def structure_key(*parts: Any) -> str:
    """A stable digest of JSON-able ``parts`` (plant specs, names, sizes, settings)."""
    return hashlib.sha1(json.dumps(parts, sort_keys=True, default=str).encode()).hexdigest()
