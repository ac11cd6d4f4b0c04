"""Evaluable commands: "a torque you can evaluate at t".

Every front end's result, every baseline and every solution carries a :class:`Command`, so
simulation, plots and export take any of them. A command is piecewise: zero-order hold
(``"zoh"``, a constant per piece) or first-order hold (``"foh"``, linear between knots).
Before ``t = 0`` it is ``values[0]`` (start hold), after ``duration_s`` it is ``hold_after``
(the gravity hold torque on the nonlinear plant, 0 on the linear one).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from .errors import ProblemError


@dataclass(frozen=True)
class Command:
    """Piecewise command.

    Attributes
    ----------
    knots_s : (K+1,) increasing times, ``knots_s[0] == 0``, ``knots_s[-1] == duration``
    values : (K,) piece values for ``"zoh"``, (K+1,) knot values for ``"foh"`` (input units)
    hold : ``"zoh"`` or ``"foh"``
    hold_after : input applied after the end (and ``hold_before`` before the start)
    """

    knots_s: np.ndarray
    values: np.ndarray
    hold: str = "zoh"
    hold_after: float = 0.0
    hold_before: float = 0.0
    label: str = ""
    meta: dict[str, Any] = field(default_factory=dict, compare=False)

    def __post_init__(self) -> None:
        k = np.asarray(self.knots_s, dtype=float)
        v = np.asarray(self.values, dtype=float)
        object.__setattr__(self, "knots_s", k)
        object.__setattr__(self, "values", v)
        if self.hold not in ("zoh", "foh"):
            raise ProblemError(f"hold: unknown value {self.hold!r}; valid: zoh, foh")
        if k.ndim != 1 or k.size < 2 or abs(k[0]) > 1e-15 or np.any(np.diff(k) < 0):
            raise ProblemError("knots_s: must start at 0 and not decrease")
        expected = k.size - 1 if self.hold == "zoh" else k.size
        if v.shape != (expected,):
            raise ProblemError(f"values: expected {expected} values for hold={self.hold}, got {v.shape}")
        if not (np.all(np.isfinite(k)) and np.all(np.isfinite(v))):
            raise ProblemError("command: knots and values must be finite")

    @property
    def duration_s(self) -> float:
        return float(self.knots_s[-1])

    @property
    def breakpoints_s(self) -> np.ndarray:
        """Times where the command is not smooth (integrators restart there)."""
        return np.unique(self.knots_s)

    def __call__(self, t: Any) -> np.ndarray:
        return self.torque(t)

    def torque(self, t: Any) -> np.ndarray:
        """Input at times ``t`` (s); same shape as ``t``."""
        t = np.asarray(t, dtype=float)
        k = self.knots_s
        if self.hold == "zoh":
            idx = np.clip(np.searchsorted(k, t, side="right") - 1, 0, len(self.values) - 1)
            u = self.values[idx]
        else:
            u = np.interp(t, k, self.values)
        u = np.where(t < 0, self.hold_before, u)
        return np.where(t >= k[-1], self.hold_after, u)

    def peak(self) -> float:
        return float(np.max(np.abs(self.values)))

    def switch_times(self) -> np.ndarray:
        """Interior knots where a zero-order-hold command changes value (s)."""
        if self.hold != "zoh":
            return np.array([])
        change = np.abs(np.diff(self.values)) > 1e-9 * max(self.peak(), 1e-300)
        return self.knots_s[1:-1][change]

    def to_dict(self) -> dict[str, Any]:
        return {
            "knots_s": self.knots_s.tolist(),
            "values": self.values.tolist(),
            "hold": self.hold,
            "hold_after": self.hold_after,
            "hold_before": self.hold_before,
            "label": self.label,
        }

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> "Command":
        return cls(
            np.asarray(d["knots_s"], float), np.asarray(d["values"], float), d.get("hold", "zoh"),
            float(d.get("hold_after", 0.0)), float(d.get("hold_before", 0.0)), d.get("label", ""),
        )
