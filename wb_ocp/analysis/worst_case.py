"""The worst residual vibration of a command over a box of plant-parameter errors (README: "Robust over a box").

:func:`box_residuals` evaluates the residual at many points of the box (scale dicts for the plant's
:meth:`~wb_ocp.plants.base.Plant.scaled`); :func:`worst_in_box` searches the box for its maximum:

1. a coarse tensor grid (:meth:`~wb_ocp.ocp.box.Box.grid`);
2. from the ``starts`` worst grid points, a bounded pattern search (compass search): try a step up
   and down along every axis, move to the best point that raises the residual, halve the steps when
   none does, stop after ``halvings`` halvings. The neighbours of one iterate are evaluated together.

Evaluation. On LTI plants all points at once, by the modal propagation of
:mod:`wb_ocp.analysis.sensitivity` (one batched eigendecomposition; exact for piecewise-constant
and piecewise-linear inputs), sampled during the move and for three periods after it. On other plants
(the nonlinear slider-crank) by fixed-step RK4, :data:`RK4_STEPS_PER_PERIOD` steps per period of the
fastest mode of any point: all points in one CasADi call when the plant has a parameter family (the
family's step Function, each point's parameters and scales an input, ``mapaccum`` over the steps and ``map`` over the
points: 63 points in 0.2-0.3 s, 4-5x faster than a Function per point), else one ``mapaccum`` call per
point; about 100 times faster than scipy's DOP853 through Python callbacks, which
``method="simulate"`` still offers. The window is the move
and :data:`SEARCH_AFTER_PERIODS` periods of the slowest flexible mode after it: the free response of a
damped mode is largest right after the move, so the full settling window (tens of periods) is left to
the final, independent check. The search finds a local maximum near the grid's
worst points; a design is judged on a denser grid it never saw (tests, ``benchmarks/bench_robustness.py``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ..command import Command
from ..errors import ProblemError
from ..ocp.box import Box
from ..ocp.cache import Cache
from ..plants.base import Plant
from .sensitivity import _matrices, _modal_curve
from .simulate import simulate
from .vibration import residual_vibration

#: Periods of the slowest flexible mode simulated after the move by the non-LTI search.
SEARCH_AFTER_PERIODS = 3
#: RK4 steps per period of the fastest flexible mode in the non-LTI search (error of the sampled
#: peak 1 - cos(pi/48) = 0.2 %; the step's own error is ~(omega h)^5/120 = 1e-6 per step).
RK4_STEPS_PER_PERIOD = 48
#: The box search's remembered command grids and mapped Functions (apart from the design's cache: many small ones).
_SEARCH = Cache(32)
#: Worst grid points a local search starts from, and step halvings of each search.
DEFAULT_STARTS = 3
DEFAULT_HALVINGS = 3


@dataclass
class WorstCase:
    """Result of :func:`worst_in_box`.

    Attributes
    ----------
    point : the worst scales found, ``{key: scale}``
    residual_m_s2 : residual vibration there
    grid_worst_point, grid_worst_m_s2 : the worst point of the coarse grid and its residual
    evaluations : residual evaluations spent (grid + local search)
    method : ``"modal"`` (vectorised LTI) or ``"simulate"``
    """

    point: dict[str, float]
    residual_m_s2: float
    grid_worst_point: dict[str, float]
    grid_worst_m_s2: float
    evaluations: int
    method: str
    grid: list[tuple[dict[str, float], float]] = field(default_factory=list, repr=False)
    #: the end point of every local search, ``(point, residual)``, worst first
    local_maxima: list[tuple[dict[str, float], float]] = field(default_factory=list)

    def to_dict(self) -> dict[str, Any]:
        return {"point": dict(self.point), "residual_m_s2": self.residual_m_s2,
                "grid_worst_point": dict(self.grid_worst_point), "grid_worst_m_s2": self.grid_worst_m_s2,
                "evaluations": self.evaluations, "method": self.method}


def _command(command: Any) -> Command:
    cmd = command if isinstance(command, Command) else getattr(command, "command", None)
    if not isinstance(cmd, Command):
        raise ProblemError(f"command: expected a Command or a solution, got {type(command).__name__}")
    return cmd


def box_residuals(command: Any, plant: Plant, points: list[dict[str, float]], *, start: float | None = None,
                  after_s: float | None = None, method: str = "rk4") -> np.ndarray:
    """Residual vibration (m/s^2) of ``command`` on ``plant.scaled(**p)`` for every ``p`` in ``points``.

    ``start``: the move's start position (default: the solution's move start, else 0); ``after_s``:
    time simulated after the move on non-LTI plants (default :data:`SEARCH_AFTER_PERIODS` periods of
    the slowest flexible mode); ``method`` on non-LTI plants: ``"rk4"`` (fixed-step RK4, fast) or
    ``"simulate"`` (scipy DOP853). Returns ``(len(points),)``.
    """
    cmd = _command(command)
    move = getattr(command, "move", None)
    start = (move.start if move is not None else 0.0) if start is None else float(start)
    if not points:
        return np.zeros(0)
    plants = [plant.scaled(**p) for p in points]
    if plant.is_lti:
        residual, _ = _modal_curve(cmd, _matrices(plants, start))
        return np.asarray(residual, float)
    if method == "rk4" and plant.parameter_family() is not None:  # every point in one CasADi call
        return _rk4_residuals(cmd, plants, start, after_s)
    out = np.empty(len(plants))
    for i, pl in enumerate(plants):
        out[i] = _rk4_residuals(cmd, [pl], start, after_s)[0] if method == "rk4" else \
            residual_vibration(simulate(cmd, pl, start=start, after_s=_after(pl, cmd, after_s)))
    return out


def _after(plant: Plant, cmd: Command, after_s: float | None) -> float:
    """The time simulated after the move: ``after_s``, else :data:`SEARCH_AFTER_PERIODS` periods of the
    plant's slowest flexible mode."""
    if after_s is not None:
        return float(after_s)
    w = [m[0] for m in plant.flexible_modes() if m[0] > 0]
    return SEARCH_AFTER_PERIODS * 2 * math.pi / min(w) if w else cmd.duration_s


def _search_step(plant: Plant, hold: str) -> tuple[Any, Any, bool, str]:
    """``(step Function, tip Function, family, structure key)`` of the search's RK4 (one substep): the plant's
    parameter family's (:meth:`~wb_ocp.plants.base.Plant.parameter_family`: the values a last input), else the plant's
    own; cached by structure (compiled where enabled: :func:`~wb_ocp.ocp.cache.compiled_function`)."""
    from ..ocp.cache import CACHE, compiled_function, structure_key

    fam = plant.parameter_family()
    runs = plant if fam is None else fam[1]
    key = structure_key(plant.spec() if fam is None else fam[0], hold, fam is not None, "search-step")
    # compiled to C and kept on disk where compiling is enabled (the demo's box cycle), else CasADi's SX VM
    F = CACHE.get(("search-step", key), lambda: compiled_function(runs.discretize(hold, 1), key, "-O2"))
    return F, runs.tip_acceleration, fam is not None, key


def _move_steps(cmd: Command, dt: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(h, ua, ub)`` of the move's RK4 steps: every knot interval in equal steps of at most ``dt`` (zero-length
    intervals skipped), the input at each step's ends. Remembered for the last commands (:data:`_SEARCH`): a box
    search evaluates one command at many batches of points."""
    def build() -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        from .simulate import _within

        k = np.asarray(cmd.knots_s, float)
        j = np.nonzero(k[1:] > k[:-1])[0]  # the knot intervals of positive length
        a, b = k[j], k[j + 1]
        n = np.maximum(1, np.ceil((b - a) / dt).astype(int))
        piece = np.repeat(np.arange(j.size), n)
        i = _within(n)
        # np.linspace(a, b, n + 1) per interval (i * ((b - a) / n) + a, its last point b itself): the same numbers
        step = ((b - a) / n)[piece]
        lo = i * step + a[piece]
        hi = np.where(i + 1 == n[piece], b[piece], (i + 1) * step + a[piece])
        v = np.asarray(cmd.values, float)
        if cmd.hold == "zoh":
            ua = ub = v[j][piece]
        else:
            va, dv, w = v[j][piece], (v[j + 1] - v[j])[piece], (b - a)[piece]
            ua, ub = va + dv * (lo - a[piece]) / w, va + dv * (hi - a[piece]) / w
        return hi - lo, ua, ub

    key = ("move-steps", np.asarray(cmd.knots_s, float).tobytes(), np.asarray(cmd.values, float).tobytes(),
           cmd.hold, float(dt))
    return _SEARCH.get(key, build)


def _padded(n: int) -> int:
    """``n`` rounded up to a multiple of ``2^(floor(log2 n) - 4)`` (at most 1/16 more): the step counts of one
    box search fall on a few sizes, each one mapped Function (:func:`_search_function`)."""
    q = 1 << max(0, n.bit_length() - 5)
    return -(-n // q) * q


def _search_function(plant: Plant, hold: str, n: int, points: int) -> Any:
    """``(x0, ua, ub, h[, scales]) -> tip`` of ``n`` search steps from each of ``points`` start states (point-major
    columns), the tip acceleration after every step under the held input; dense, through buffers. Cached per
    structure, ``n`` and ``points``."""
    import casadi as ca

    from ..numeric import Buffered

    step, tip_fn, family, key = _search_step(plant, hold)

    def build() -> Any:
        ins = [ca.MX.sym("x0", plant.nx, points)] + [ca.MX.sym(nm, 1, n * points) for nm in ("ua", "ub", "h")]
        if family:
            ins.append(ca.MX.sym("params", step.size1_in(4), n * points))
        X = step.mapaccum(n).map(points)(*ins)
        hold_u = ca.MX.sym("hold")
        tip = tip_fn.map(n * points)(X, ca.repmat(hold_u, 1, n * points), *ins[4:])
        return Buffered(ca.Function("box_search", [*ins, hold_u], [ca.densify(tip)]))

    return _SEARCH.get(("search-function", key, n, points), build)


def _rk4_residuals(cmd: Command, plants: list[Plant], start: float, after_s: float | None) -> np.ndarray:
    """Residuals of ``cmd`` on the non-LTI ``plants`` by fixed-step RK4, all in one CasADi call: the plants
    are one parameter family (the family's step, each plant's values an input) or a single plant.
    Steps of at most 1 / :data:`RK4_STEPS_PER_PERIOD` of a period of the fastest mode of any plant, every
    command knot a step boundary; after the move each plant's own window (:func:`_after`) in as many
    steps, then steps of zero length up to a padded count (:func:`_padded`: an RK4 step of length 0 leaves the
    state as it is, bit for bit). The residual is the max |tip acceleration| at the steps after the move."""
    w = max((m[0] for pl in plants for m in pl.flexible_modes() if m[0] > 0),
            default=2 * math.pi / cmd.duration_s * 20)
    dt = 2 * math.pi / w / RK4_STEPS_PER_PERIOD
    h_move, ua, ub = _move_steps(cmd, dt)
    n_move = h_move.size
    afters = np.array([_after(pl, cmd, after_s) for pl in plants])
    n_after = max(1, int(math.ceil(afters.max() / dt)))
    n, P = n_move + n_after, len(plants)
    nb = _padded(n)
    h = np.concatenate([np.tile(h_move, (P, 1)), np.repeat(afters[:, None] / n_after, n_after, axis=1),
                        np.zeros((P, nb - n))], axis=1).reshape(1, -1)  # point-major
    ua, ub = (np.tile(np.concatenate([v, np.full(nb - n_move, cmd.hold_after)]), P) for v in (ua, ub))
    x0 = np.column_stack([pl.rest_state(start) for pl in plants])
    family = plants[0].parameter_family() is not None
    extra = [np.repeat(np.column_stack([pl.parameter_family()[2] for pl in plants]), nb, axis=1)] if family else []
    args = [x0, ua, ub, h, *extra]  # column-major, as the Function's buffers (points' columns side by side)
    tip = _search_function(plants[0], cmd.hold, nb, P)(*(a.ravel(order="F") for a in args), cmd.hold_after)
    # from the end of the move (step n_move - 1 of each point: after the move's last step) on
    return np.abs(tip.reshape(P, nb)[:, n_move - 1:n]).max(axis=1)


def worst_in_box(command: Any, plant: Plant, box: Box, *, start: float | None = None,
                 grid: list[dict[str, float]] | None = None, starts: int = DEFAULT_STARTS,
                 halvings: int = DEFAULT_HALVINGS) -> WorstCase:
    """Search ``box`` for the largest residual vibration of ``command`` on ``plant`` (see the module doc).

    ``grid``: the coarse points (default ``box.grid()``); ``starts`` local searches from the worst
    grid points, each ending after ``halvings`` step halvings.
    """
    pts = box.grid() if grid is None else [box.clip(p) for p in grid]
    res = box_residuals(command, plant, pts, start=start)
    n_eval = len(pts)
    order = np.argsort(-res)
    axes = box.axes
    free = [k for k, (lo, hi) in axes.items() if hi > lo]
    # initial step: one grid spacing's half along each axis
    spacing = {k: (axes[k][1] - axes[k][0]) / max(1, len({p[k] for p in pts}) - 1) for k in free}
    seen: dict[tuple[float, ...], float] = {tuple(round(p[k], 12) for k in axes): float(r) for p, r in zip(pts, res)}
    best_pt, best_r = dict(pts[int(order[0])]), float(res[order[0]])
    maxima: list[tuple[dict[str, float], float]] = []
    for idx in order[:max(0, starts)]:
        x, rx = dict(pts[int(idx)]), float(res[idx])
        step = {k: 0.5 * spacing[k] for k in free}
        for _ in range(max(0, halvings) + 1):
            while True:
                cand = []
                for k in free:
                    for sgn in (-1.0, 1.0):
                        c = box.clip({**x, k: x[k] + sgn * step[k]})
                        key = tuple(round(c[j], 12) for j in axes)
                        if c != x and key not in seen:
                            cand.append((key, c))
                if cand:
                    r = box_residuals(command, plant, [c for _, c in cand], start=start)
                    n_eval += len(cand)
                    for (key, _), ri in zip(cand, r):
                        seen[key] = float(ri)
                # the best neighbour (seen before or new) that raises the residual
                nbrs = [box.clip({**x, k: x[k] + sgn * step[k]}) for k in free for sgn in (-1.0, 1.0)]
                vals = [seen[tuple(round(c[j], 12) for j in axes)] for c in nbrs if c != x]
                nb = [c for c in nbrs if c != x]
                if not vals or max(vals) <= rx:
                    break
                j = int(np.argmax(vals))
                x, rx = nb[j], vals[j]
            step = {k: 0.5 * s for k, s in step.items()}
        maxima.append((x, rx))
        if rx > best_r:
            best_pt, best_r = x, rx
    gi = int(order[0])
    return WorstCase(point=best_pt, residual_m_s2=best_r, grid_worst_point=dict(pts[gi]),
                     grid_worst_m_s2=float(res[gi]), evaluations=n_eval,
                     method="modal" if plant.is_lti else "rk4",
                     grid=[(p, float(r)) for p, r in zip(pts, res)],
                     local_maxima=sorted(maxima, key=lambda m: -m[1]))
