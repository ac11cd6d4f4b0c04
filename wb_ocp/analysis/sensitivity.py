"""Sensitivity of a command's residual vibration to plant errors (thesis section 7.6, Table 7.5).

The curve is the percentage residual vibration (:func:`~wb_ocp.analysis.vibration.percentage_residual`:
100 x max |tip acceleration| after the move / max |tip acceleration| during it) against the ratio
``omega_actual / omega_model`` (or ``zeta_actual / zeta_model``): the evaluation plant is
``plant.scaled(omega_scale=ratio)`` for each ratio.

Vectorised for LTI plants: the scaled plants are diagonalised in one batched ``numpy.linalg.eig``
and the command is propagated in modal coordinates, all ratios at once, with the exact response of
each mode to a piecewise-linear (first-order hold) or piecewise-constant input,
``z(t + h) = e^{lambda h} z + beta (u_a h phi1(lambda h) + (u_b - u_a) h phi2(lambda h))``,
``phi1(x) = (e^x - 1)/x``, ``phi2(x) = (e^x - 1 - x)/x^2``. The tip acceleration is sampled on the
same grid as :func:`~wb_ocp.analysis.simulate.simulate` (64 samples per period of the fastest mode
of the sweep, every command knot included) during the move, and for three periods of the slowest
mode after it (the free response decays from there on). 1000 points take a few tenths of a second.
Other plants (the nonlinear slider-crank) fall back to one :func:`simulate` per point.

Insensitivity (thesis section 7.6): the width of the band of ratios around 1 where the curve stays at or
below a level (1 % for ``insensitivity_1pct``), the crossings interpolated linearly. The thesis's
Table 7.5 widths (move 4: 0.061 non-robust bang-bang, 0.1655 robust, 0.2431 ramped sinusoid) do
not follow from its stated 1 % definition on its own model, so :attr:`SensitivityCurve.by_level`
reports the widths at 1, 5, 10, 15 and 20 %; ``benchmarks/bench_parameterisations.py`` says which
level matches the thesis.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from ..command import Command
from ..errors import ProblemError
from ..plants.base import Plant
from ..plants.lti import FLEXIBLE_DAMPING_MAX, LTIPlant
from ..validation import integer, positive
from .simulate import SAMPLES_PER_PERIOD

PARAMETERS = {"omega": "omega_scale", "zeta": "zeta_scale"}
#: Levels (percent) of :attr:`SensitivityCurve.by_level`.
LEVELS = (1.0, 5.0, 10.0, 15.0, 20.0)
#: Default sweep ranges of the ratio actual / model.
DEFAULT_RANGES = {"omega": (0.7, 1.3), "zeta": (0.25, 4.0)}
DEFAULT_POINTS = 1000
#: Points of the (slow) fallback for non-LTI plants.
DEFAULT_POINTS_NONLINEAR = 41
#: Periods of the slowest mode sampled after the move.
AFTER_PERIODS = 3
#: Below this |lambda h| the phi functions use their Taylor series.
_TAYLOR = 0.05
#: Condition number of the eigenvector matrix above which the modal method is refused.
_MAX_COND = 1e10


@dataclass
class SensitivityCurve:
    """Percentage residual vibration over a sweep of one plant parameter.

    Attributes
    ----------
    parameter : ``"omega"`` or ``"zeta"``
    ratio : (P,) actual / model values of the parameter
    percentage_residual : (P,) percent
    residual_m_s2 : (P,) max |tip acceleration| after the move
    peak_m_s2 : (P,) max |tip acceleration| during the move
    method : ``"modal"`` (vectorised LTI) or ``"simulate"``
    """

    parameter: str
    ratio: np.ndarray
    percentage_residual: np.ndarray
    residual_m_s2: np.ndarray
    peak_m_s2: np.ndarray
    method: str

    def insensitivity(self, level: float = 1.0) -> float:
        """Width of the band around ratio 1 where the curve is ``<= level`` percent (see :func:`insensitivity`)."""
        return insensitivity(self.ratio, self.percentage_residual, level)

    @property
    def insensitivity_1pct(self) -> float:
        return self.insensitivity(1.0)

    def by_level(self, levels: tuple[float, ...] = LEVELS) -> dict[str, float]:
        """``{"1": width, "5": width, ...}``: insensitivity widths at several levels (percent)."""
        return {f"{lv:g}": self.insensitivity(lv) for lv in levels}

    def at(self, ratio: float) -> float:
        """Percentage residual at ``ratio`` (linear interpolation on the curve)."""
        return float(np.interp(ratio, self.ratio, self.percentage_residual))

    def to_dict(self, curve: bool = True) -> dict[str, Any]:
        d: dict[str, Any] = {
            "parameter": self.parameter,
            "range": [float(self.ratio[0]), float(self.ratio[-1])],
            "points": int(self.ratio.size),
            "method": self.method,
            "nominal_percentage_residual": self.at(1.0) if self.ratio[0] <= 1.0 <= self.ratio[-1] else None,
            "insensitivity_1pct": self.insensitivity_1pct,
            "insensitivity_by_level": self.by_level(),
            "band_truncated": {f"{lv:g}": band_truncated(self.ratio, self.percentage_residual, lv) for lv in LEVELS},
        }
        if curve:
            d["ratio"] = self.ratio.tolist()
            d["percentage_residual"] = self.percentage_residual.tolist()
        return d

    def plot(self, path: Any = None, label: str = "") -> Any:
        """Curve on a log scale with the :data:`LEVELS` lines (:func:`wb_ocp.plotting.plot_curves`)."""
        from ..plotting import plot_curves

        return plot_curves(self.ratio, {label or "command": self.percentage_residual}, path,
                           xlabel=f"{self.parameter} actual / model", ylabel="percentage residual vibration (%)",
                           hlines=LEVELS, logy=True)


def _band(ratio: np.ndarray, pct: np.ndarray, level: float) -> tuple[float, float, bool]:
    """``(lo, hi, truncated)`` of the band around 1 where ``pct <= level``."""
    r = np.asarray(ratio, float)
    y = np.asarray(pct, float)
    if not r[0] <= 1.0 <= r[-1]:
        raise ProblemError(f"range: the sweep [{r[0]:g}, {r[-1]:g}] must contain the nominal ratio 1")
    if np.interp(1.0, r, y) > level:
        return 1.0, 1.0, False
    i = int(np.searchsorted(r, 1.0))
    over = y > level
    left = np.flatnonzero(over[:i])
    right = np.flatnonzero(over[i:]) + i
    truncated = left.size == 0 or right.size == 0

    def cross(a: int, b: int) -> float:  # between an over point and an under point
        return float(r[a] + (level - y[a]) * (r[b] - r[a]) / (y[b] - y[a]))

    lo = float(r[0]) if left.size == 0 else cross(left[-1], left[-1] + 1)
    hi = float(r[-1]) if right.size == 0 else cross(right[0], right[0] - 1)
    return lo, hi, truncated


def insensitivity(ratio: np.ndarray, percentage: np.ndarray, level: float = 1.0) -> float:
    """Width of the contiguous band of ``ratio`` around 1 where ``percentage <= level`` (thesis section 7.6).

    0 if the curve exceeds ``level`` at 1; a band reaching the end of the sweep is cut there
    (see :func:`band_truncated`).
    """
    lo, hi, _ = _band(ratio, percentage, positive("level", level))
    return hi - lo


def band_truncated(ratio: np.ndarray, percentage: np.ndarray, level: float = 1.0) -> bool:
    """True if the band at ``level`` reaches an end of the sweep (its width is then a lower bound)."""
    return _band(ratio, percentage, level)[2]


def _phi(x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``phi1(x) = (e^x - 1)/x`` and ``phi2(x) = (e^x - 1 - x)/x^2`` (complex, elementwise)."""
    small = np.abs(x) < _TAYLOR
    xs = np.where(small, 0.0, x)
    safe = np.where(small, 1.0, xs)
    e = np.exp(xs)
    p1 = np.where(small, 0.0, (e - 1.0) / safe)
    p2 = np.where(small, 0.0, (e - 1.0 - xs) / safe**2)
    t1 = np.zeros_like(x)
    t2 = np.zeros_like(x)
    term = np.ones_like(x)
    for k in range(1, 10):  # x^(k-1)/k! and x^(k-1)/(k+1)!
        t1 = t1 + term / math.factorial(k)
        t2 = t2 + term / math.factorial(k + 1)
        term = term * x
    return np.where(small, t1, p1), np.where(small, t2, p2)


def _grid(cmd: Command, dt: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Sample times during the move (every knot included) and the input at both ends of each step."""
    ts = [np.array([0.0])]
    ua, ub = [], []
    for j, (a, b) in enumerate(zip(cmd.knots_s[:-1], cmd.knots_s[1:])):
        if b <= a:
            continue
        n = max(1, int(math.ceil((b - a) / dt)))
        t = np.linspace(a, b, n + 1)
        if cmd.hold == "zoh":
            v = np.full(n, cmd.values[j])
            ua.append(v)
            ub.append(v)
        else:
            u = cmd.values[j] + (cmd.values[j + 1] - cmd.values[j]) * (t - a) / (b - a)
            ua.append(u[:-1])
            ub.append(u[1:])
        ts.append(t[1:])
    return np.concatenate(ts), np.concatenate(ua), np.concatenate(ub)


def _matrices(plants: list[LTIPlant], start: float) -> list[np.ndarray]:
    return [np.stack([p.A for p in plants]), np.stack([p.B for p in plants]), np.stack([p.tip_row for p in plants]),
            np.array([p.tip_feedthrough for p in plants]), np.stack([p.rest_state(start) for p in plants])]


def _scaled_family(plant: LTIPlant, key: str, ratio: np.ndarray, start: float) -> list[np.ndarray]:
    """``[A, B, tip_row, feedthrough, x0]`` stacked over ``plant.scaled(key=ratio)``.

    The wire-bonder and two-mass matrices are quadratic in the omega scale and linear in the zeta
    scale, so three plants determine the family; it is used when a fourth plant confirms it
    (to 1e-9 relative), else every plant is built.
    """
    nodes = np.array([ratio[0], 0.5 * (ratio[0] + ratio[-1]), ratio[-1]])
    if ratio.size > 8 and nodes[0] < nodes[1] < nodes[2]:
        base = _matrices([plant.scaled(**{key: float(r)}) for r in nodes], start)
        probe_r = nodes[0] + 0.3137 * (nodes[2] - nodes[0])
        probe = _matrices([plant.scaled(**{key: float(probe_r)})], start)

        def lagrange(r: np.ndarray) -> np.ndarray:  # (len(r), 3) weights of the quadratic through the nodes
            r = np.asarray(r, float)[:, None]
            out = np.ones((r.shape[0], 3))
            for i in range(3):
                for j in range(3):
                    if i != j:
                        out[:, i] *= (r[:, 0] - nodes[j]) / (nodes[i] - nodes[j])
            return out

        lp = lagrange(np.array([probe_r]))
        fits = all(np.allclose(np.tensordot(lp, b, axes=(1, 0)), q, rtol=1e-9, atol=1e-12 * max(np.abs(q).max(), 1.0))
                   for b, q in zip(base, probe))
        if fits:
            L = lagrange(ratio)
            return [np.tensordot(L, b, axes=(1, 0)) for b in base]
    return _matrices([plant.scaled(**{key: float(r)}) for r in ratio], start)


def _modal_curve(cmd: Command, family: list[np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    """``(residual, peak)`` (P,) of ``cmd`` on each plant of an LTI family ``[A, B, c, d, x0]``, all at once."""
    A, B, c, d, x0 = family
    lam, V = np.linalg.eig(A)
    if np.max(np.linalg.cond(V)) > _MAX_COND:
        raise ProblemError("plant: its state matrix is (nearly) defective; the modal sensitivity needs distinct modes")
    W = np.linalg.inv(V)
    beta = np.einsum("pij,pj->pi", W, B)
    z = np.einsum("pij,pj->pi", W, x0).astype(complex)
    cV = np.einsum("pi,pij->pj", c, V)
    wn = np.abs(lam)
    flexible = (lam.imag > 1e-9) & (-lam.real < FLEXIBLE_DAMPING_MAX * wn)
    w_fast = float(wn[flexible].max()) if flexible.any() else 2 * math.pi / cmd.duration_s * 20
    w_slow = float(wn[flexible].min()) if flexible.any() else w_fast
    t, ua, ub = _grid(cmd, 2 * math.pi / w_fast / SAMPLES_PER_PERIOD)
    peak = np.abs((cV * z).sum(axis=1).real + d * cmd.values[0])
    steps: dict[float, tuple[np.ndarray, np.ndarray, np.ndarray]] = {}
    for k in range(t.size - 1):
        h = float(t[k + 1] - t[k])
        if h not in steps:  # most steps share a length: one exp/phi per length
            x = lam * h
            p1, p2 = _phi(x)
            steps[h] = (np.exp(x), beta * h * p1, beta * h * p2)
        E, G1, G2 = steps[h]
        z = E * z + G1 * ua[k] + G2 * (ub[k] - ua[k])
        peak = np.maximum(peak, np.abs((cV * z).sum(axis=1).real + d * ub[k]))
    # after the move: constant hold input, free response sampled for a few slow periods
    u_hold = cmd.hold_after
    h = 2 * math.pi / w_fast / SAMPLES_PER_PERIOD
    n_after = int(math.ceil(AFTER_PERIODS * (w_fast / w_slow) * SAMPLES_PER_PERIOD))
    x = lam * h
    p1, _ = _phi(x)
    E, G = np.exp(x), beta * u_hold * h * p1
    residual = np.abs((cV * z).sum(axis=1).real + d * u_hold)
    for _ in range(n_after):
        z = E * z + G
        residual = np.maximum(residual, np.abs((cV * z).sum(axis=1).real + d * u_hold))
    return residual, peak


def sensitivity_curve(
    command: Any,
    plant: Plant,
    parameter: str = "omega",
    ratio_range: tuple[float, float] | None = None,
    points: int | None = None,
    *,
    start: float | None = None,
    end: float | None = None,
) -> SensitivityCurve:
    """Percentage residual vibration of ``command`` on ``plant`` with one parameter scaled.

    Parameters
    ----------
    command : :class:`~wb_ocp.command.Command`, or a solution / anything with ``.command`` (and ``.move``)
    plant : the nominal evaluation plant (e.g. :func:`~wb_ocp.analysis.report.nominal_plant` of a solution)
    parameter : ``"omega"`` (flexible-mode frequency) or ``"zeta"`` (its damping ratio)
    ratio_range : ``(lo, hi)`` of actual / model; default (0.7, 1.3) for omega, (0.25, 4) for zeta
    points : number of ratios, evenly spaced (default 1000 on LTI plants, 41 otherwise)
    start, end : move start / end position (default: the solution's move, else 0 and unused)

    Returns
    -------
    SensitivityCurve
    """
    if parameter not in PARAMETERS:
        raise ProblemError(f"parameter: unknown value {parameter!r}; valid: {', '.join(PARAMETERS)}")
    cmd = command if isinstance(command, Command) else getattr(command, "command", None)
    if not isinstance(cmd, Command):
        raise ProblemError(f"command: expected a Command or a solution, got {type(command).__name__}")
    move = getattr(command, "move", None)
    start = (move.start if move is not None else 0.0) if start is None else float(start)
    end = (move.end if move is not None else start) if end is None else float(end)
    lo, hi = DEFAULT_RANGES[parameter] if ratio_range is None else ratio_range
    lo, hi = positive("range low", lo), positive("range high", hi)
    if not lo < hi:
        raise ProblemError(f"range: low ({lo:g}) must be below high ({hi:g})")
    lti = plant.is_lti
    n = integer("points", DEFAULT_POINTS if lti else DEFAULT_POINTS_NONLINEAR, 2, 10**6) if points is None \
        else integer("points", points, 2, 10**6)
    ratio = np.linspace(lo, hi, n)
    key = PARAMETERS[parameter]
    if lti:
        residual, peak = _modal_curve(cmd, _scaled_family(plant, key, ratio, start))
        method = "modal"
    else:
        from .vibration import evaluate

        out = [evaluate(cmd, plant.scaled(**{key: float(r)}), target=end, start=start)[0] for r in ratio]
        residual = np.array([r.residual_vibration_m_s2 for r in out])
        peak = np.array([r.peak_tip_acceleration_m_s2 for r in out])
        method = "simulate"
    pct = np.where(peak > 0, 100.0 * residual / np.where(peak > 0, peak, 1.0), 0.0)
    return SensitivityCurve(parameter, ratio, pct, residual, peak, method)
