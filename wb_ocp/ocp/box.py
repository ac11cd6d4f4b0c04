"""A box of plant-parameter errors as a robustness specification (README: "Robust over a box").

:class:`Box` is pure data: an interval of scales for some of ``omega_scale``, ``zeta_scale``,
``inertia_scale``, ``damping_scale`` (the keys of a plant's :meth:`~wb_ocp.plants.base.Plant.scaled`)
and the residual-vibration budget that must hold at *every* point of the box. The design by
scenario exchange that meets it lives in :mod:`wb_ocp.robustness`; the worst-residual search in
:mod:`wb_ocp.analysis.worst_case`. It lives in the OCP layer so that problem files
(:mod:`wb_ocp.io`) and :class:`~wb_ocp.ocp.problem.Problem` can hold one.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass
from typing import Any

from ..errors import ProblemError
from ..validation import finite, integer, positive
from .problem import SCENARIO_KEYS

#: Widest omega spacing of the search grid (:meth:`Box.grid`). On the nonlinear box cycle at omega +-10 %
#: the 7 omega points (3.3 % apart) and the local searches from the 3 worst missed a peak at omega x1.05
#: (11.0 m/s^2, found by benchmarks/bench_robustness.py's independent 9 x 4 x 4 grid).
OMEGA_SPACING = 0.0125
#: Valid range of a box bound (the same as a scenario scale in a problem file).
SCALE_RANGE = (0.5, 2.0)
#: Keys of a ``[robustness]`` table with a ``box`` (besides ``box`` itself): the :class:`Box` options.
OPTION_KEYS = ("vibration_budget", "design_fraction", "tol", "max_exchanges", "grid_points", "seed_robust_order",
               "points_per_exchange")


def _interval(key: str, v: Any) -> tuple[float, float] | None:
    if v is None:
        return None
    if isinstance(v, (str, bytes, dict)) or not hasattr(v, "__len__") or len(v) != 2:
        raise ProblemError(f"robustness.box.{key}: expected [lower, upper], two scales in "
                           f"[{SCALE_RANGE[0]:g}, {SCALE_RANGE[1]:g}], got {v!r}")
    lo, hi = (finite(f"robustness.box.{key}", x) for x in v)
    for x in (lo, hi):
        if not SCALE_RANGE[0] <= x <= SCALE_RANGE[1]:
            raise ProblemError(f"robustness.box.{key}: bound {x:g} outside the valid range "
                               f"[{SCALE_RANGE[0]:g}, {SCALE_RANGE[1]:g}] (a scale must be > 0)")
    if lo > hi:
        raise ProblemError(f"robustness.box.{key}: lower bound {lo:g} above the upper bound {hi:g} "
                           "(give [lower, upper])")
    return (lo, hi)


@dataclass(frozen=True)
class Box:
    """Intervals of plant-parameter scales over which the residual must stay within a budget.

    Attributes
    ----------
    omega_scale, zeta_scale, inertia_scale, damping_scale : ``(lower, upper)`` scale intervals
        (each in [0.5, 2]; ``None``: that parameter is nominal), e.g. ``omega_scale=(0.95, 1.05)``
    vibration_budget : residual tip acceleration (m/s^2) allowed at every point of the box;
        ``None``: the move's ``vibration_limit``
    design_fraction : the scenarios of the exchange are designed to end within this fraction of the
        budget (the end constraint is linearised; the margin keeps the points between them inside)
    tol : the exchange stops when the worst residual over the box is ``<= budget * (1 + tol)``
    max_exchanges : at most this many worst points are added; then the design is a ``SolveError``
    grid_points : points per axis of the coarse search grid (``omega_scale``: twice as many plus one)
    points_per_exchange : an exchange adds the worst point and up to this many minus one other local
        maxima above the budget (distinct local searches), which saves re-solves
    seed_robust_order : without a warm start the first scenario design is seeded by the design of this
        robust order (thesis eq. 6.26; insensitive to omega errors, so near the box design); 0: solved cold
    """

    omega_scale: tuple[float, float] | None = None
    zeta_scale: tuple[float, float] | None = None
    inertia_scale: tuple[float, float] | None = None
    damping_scale: tuple[float, float] | None = None
    vibration_budget: float | None = None
    design_fraction: float = 0.9
    tol: float = 0.0
    max_exchanges: int = 6
    grid_points: int = 3
    seed_robust_order: int = 2
    points_per_exchange: int = 2

    def __post_init__(self) -> None:
        for k in SCENARIO_KEYS:
            object.__setattr__(self, k, _interval(k, getattr(self, k)))
        if not self.axes:
            raise ProblemError(f"robustness.box: empty box; give at least one of {', '.join(SCENARIO_KEYS)} "
                               "as [lower, upper]")
        if all(lo == hi == 1.0 for lo, hi in self.axes.values()):
            raise ProblemError("robustness.box: every interval is [1, 1] (the nominal plant only); widen one")
        if self.vibration_budget is not None:
            positive("robustness.vibration_budget", self.vibration_budget)
        f = positive("robustness.design_fraction", self.design_fraction)
        if not f <= 1.0:
            raise ProblemError(f"robustness.design_fraction: must be in (0, 1], got {self.design_fraction!r}")
        if isinstance(self.tol, bool) or not isinstance(self.tol, (int, float)) or not 0 <= self.tol <= 1 \
                or not math.isfinite(self.tol):
            raise ProblemError(f"robustness.tol: must be a number in [0, 1], got {self.tol!r}")
        integer("robustness.max_exchanges", self.max_exchanges, 0, 50)
        integer("robustness.grid_points", self.grid_points, 2, 15)
        integer("robustness.seed_robust_order", self.seed_robust_order, 0, 4)
        integer("robustness.points_per_exchange", self.points_per_exchange, 1, 10)

    @property
    def axes(self) -> dict[str, tuple[float, float]]:
        """``{key: (lower, upper)}`` of the parameters the box spans, in :data:`SCENARIO_KEYS` order."""
        return {k: getattr(self, k) for k in SCENARIO_KEYS if getattr(self, k) is not None}

    def budget_for(self, move: Any) -> float:
        """The budget that must hold over the box (``vibration_budget``, else ``move.vibration_limit``)."""
        return float(self.vibration_budget if self.vibration_budget is not None else move.vibration_limit)

    def nominal(self) -> dict[str, float]:
        """The point nearest to the nominal plant: 1 on each axis, clipped into the box."""
        return {k: min(max(1.0, lo), hi) for k, (lo, hi) in self.axes.items()}

    def clip(self, point: dict[str, float]) -> dict[str, float]:
        """``point`` clipped into the box (axes outside it dropped)."""
        return {k: float(min(max(point.get(k, 1.0), lo), hi)) for k, (lo, hi) in self.axes.items()}

    def initial_scenarios(self) -> list[dict[str, float]]:
        """First scenario set of the exchange: both edges of ``omega_scale`` (else of the first axis),
        the other parameters nominal; the nominal plant is always a scenario (the design plant)."""
        key = "omega_scale" if self.omega_scale is not None else next(iter(self.axes))
        lo, hi = self.axes[key]
        out = []
        for edge in (lo, hi):
            pt = {**self.nominal(), key: edge}
            if pt != self.nominal() and pt not in out:
                out.append(pt)
        return out

    def grid(self, points: int | None = None, omega_points: int | None = None) -> list[dict[str, float]]:
        """Tensor grid over the box: ``points`` per axis (default :attr:`grid_points`), ``omega_points``
        on ``omega_scale`` (default ``2 * points + 1``, and no coarser than :data:`OMEGA_SPACING`: the
        residual varies fastest along omega)."""
        n = self.grid_points if points is None else integer("points", points, 1, 1000)
        if omega_points is None:
            lo, hi = self.axes.get("omega_scale", (1.0, 1.0))
            n_w = max(2 * n + 1, math.ceil((hi - lo) / OMEGA_SPACING - 1e-9) + 1)
        else:
            n_w = integer("omega_points", omega_points, 1, 1000)
        values = []
        for k, (lo, hi) in self.axes.items():
            m = n_w if k == "omega_scale" else n
            values.append([lo] if lo == hi or m == 1 else [lo + (hi - lo) * i / (m - 1) for i in range(m)])
        return [dict(zip(self.axes, combo)) for combo in itertools.product(*values)]

    def to_dict(self) -> dict[str, Any]:
        d: dict[str, Any] = {k: list(v) for k, v in self.axes.items()}
        d.update({k: getattr(self, k) for k in OPTION_KEYS})
        return d

    @classmethod
    def from_table(cls, t: dict[str, Any]) -> "Box":
        """A ``[robustness]`` table with ``box = {omega_scale = [lo, hi], ...}`` and the options
        (:data:`OPTION_KEYS`); unknown keys name themselves and the valid ones."""
        box_t = t.get("box")
        if not isinstance(box_t, dict):
            raise ProblemError(f"robustness.box: expected a table of [lower, upper] scales "
                               f"({', '.join(SCENARIO_KEYS)}), got {box_t!r}")
        for k in box_t:
            if k not in SCENARIO_KEYS:
                raise ProblemError(f"robustness.box: unknown key {k!r}; valid: {', '.join(SCENARIO_KEYS)}")
        for k in t:
            if k != "box" and k not in OPTION_KEYS:
                raise ProblemError(f"robustness: unknown key {k!r} beside a box; valid: box, {', '.join(OPTION_KEYS)}")
        return cls(**box_t, **{k: t[k] for k in OPTION_KEYS if k in t})

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> "Box":
        """Inverse of :meth:`to_dict`."""
        return cls.from_table({"box": {k: d[k] for k in SCENARIO_KEYS if k in d},
                               **{k: d[k] for k in OPTION_KEYS if k in d}})
