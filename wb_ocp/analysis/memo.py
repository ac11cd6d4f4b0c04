"""A small per-process memo of :func:`wb_ocp.analysis.evaluate` for callers that evaluate the same command twice.

A move designed at a drive rate is re-simulated by the orchestrator (:func:`wb_ocp.design.solve`
verifies it on the nominal design plant) and then again by the bond cycle on its evaluation plant,
which is usually the same plant: the same scipy simulation twice (0.2-0.5 s per move of the bond
cycle). :func:`evaluate_memo` keys a call by the command's numbers (knots, values, hold, hold inputs),
the plant's spec and the keyword arguments, and keeps the last :data:`MEMO_SIZE` results. The
result objects are shared between the callers: read them, do not modify them.
"""

from __future__ import annotations

import hashlib
import json
from collections import OrderedDict
from typing import Any

import numpy as np

from ..plants.base import Plant
from .vibration import evaluate

#: Results kept.
MEMO_SIZE = 16
_MEMO: OrderedDict[str, Any] = OrderedDict()
#: Hits and misses (tests, benchmarks).
COUNTS = {"hits": 0, "misses": 0}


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
    if key in _MEMO:
        COUNTS["hits"] += 1
        _MEMO.move_to_end(key)
        return _MEMO[key]
    COUNTS["misses"] += 1
    out = evaluate(command, plant, **kwargs)
    _MEMO[key] = out
    if len(_MEMO) > MEMO_SIZE:
        _MEMO.popitem(last=False)
    return out


def clear() -> None:
    """Forget every memoised result."""
    _MEMO.clear()
