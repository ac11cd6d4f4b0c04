"""A small per-process memo of :func:`wb_ocp.analysis.evaluate` for callers that evaluate the same command twice.

A move designed at a drive rate is re-simulated by the orchestrator (:func:`wb_ocp.design.solve`
verifies it on the nominal design plant) and then again by the bond cycle on its evaluation plant,
which is usually the same plant: the same scipy simulation twice (0.2-0.5 s per move of the bond
cycle). :func:`evaluate_memo` keys a call by the command's numbers (knots, values, hold, hold inputs),
the plant's spec and the keyword arguments, and keeps the last :data:`MEMO_SIZE` results (an LRU
:class:`~wb_ocp.ocp.cache.Cache`, safe between threads). The result objects are shared between the callers:
read them, do not modify them.
"""

from __future__ import annotations

import hashlib
import json
from typing import Any

import numpy as np

from ..ocp.cache import Cache
from ..plants.base import Plant
from .vibration import evaluate

#: Results kept.
MEMO_SIZE = 16
#: The memo (its ``hits`` and ``misses`` count the calls: tests, benchmarks).
MEMO = Cache(MEMO_SIZE)


def _command_key(command: Any) -> str | None:
    """A digest of a :class:`~wb_ocp.command.Command`'s numbers, or None for anything else."""
    from ..command import Command

    if not isinstance(command, Command):
        return None
    h = hashlib.sha1()
    h.update(np.ascontiguousarray(command.knots_s, float).tobytes())
    h.update(np.ascontiguousarray(command.values, float).tobytes())
    h.update(json.dumps([command.hold, float(command.hold_after), float(command.hold_before)]).encode())
    return h.hexdigest()


def evaluate_memo(command: Any, plant: Plant, **kwargs: Any) -> Any:
    """:func:`~wb_ocp.analysis.evaluate` ``(command, plant, **kwargs)``, memoised (see the module's docstring)."""
    ck = _command_key(command)
    if ck is None or not isinstance(plant, Plant):
        return evaluate(command, plant, **kwargs)
    given = {k: v for k, v in kwargs.items() if v is not None}  # None is evaluate's default
    key = hashlib.sha1(json.dumps([ck, plant.spec(), given], sort_keys=True, default=str).encode()).hexdigest()
    return MEMO.get(key, lambda: evaluate(command, plant, **kwargs))


def clear() -> None:
    """Forget every memoised result."""
    MEMO.clear()
