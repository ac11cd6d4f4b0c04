"""Bang-bang on LTI plants without IPOPT: the arc structure from a condensed LP, the switch times by Newton.

The minimum-time command of an LTI plant ``xdot = A x + B u``, ``|u| <= Tm``, from ``x0`` to ``xf``
(robust copies included) is found in three cheap steps (issue 11, item 2):

1. **Structure.** A condensed LP on a coarse grid of ``N`` zero-order-hold intervals at a trial time
   ``T0`` (the rigid-body guess): ``max lambda`` s.t. ``G u = lambda (xf - Phi^N x0) / Tm``,
   ``|u_k| <= 1``, with ``G`` the exact discretisation (``nx`` rows, ``N + 1`` columns, box bounds:
   HiGHS dual simplex, about a millisecond on a coarse grid; interior point and crossover above
   :data:`LP_IPM_ABOVE` intervals). Its vertex is
   bang-bang with at most ``nx`` unsaturated intervals; each one holds a switch
   (:func:`~wb_ocp.front_ends.bang_bang.switching.arcs_from_grid`). ``1 / lambda`` is the smallest
   peak input that makes the move in ``T0``; ``lambda >= 1`` proves the move feasible in ``T0`` (an
   upper bound on the minimum time). Arcs shorter than :data:`SLIVER` of the move are merged (while
   ``nx`` arcs remain). The grid has at least :data:`LP_POINTS_PER_PERIOD` intervals per period of the
   fastest mode (:func:`lp_intervals`): a stiff mode's end correction is shorter than one period.
2. **Exact switch times** (in block-modal coordinates, :class:`ArcModel`: a stiff mode's deflection
   is then states of its own, not the difference of two positions). With ``K`` arcs of signs ``s_j``
   and durations ``d_j``, the end state is ``x_K(d)``, ``x_{j+1} = Phi(d_j) x_j + Gamma(d_j) s_j Tm``
   through ``scipy.linalg.expm`` of the balanced augmented matrix ``[[A, B], [0, 0]] d_j``, and the
   exact Jacobian is ``d x_K / d d_j = Phi_{K-1} ... Phi_{j+1} xdot(end of arc j)``. ``K == nx``: damped Newton on
   ``x_K(d) = xf``; ``K > nx``: Newton on the KKT conditions of ``min sum(d)`` s.t. ``x_K(d) = xf``,
   with the exact Hessian (``Phi`` commutes with ``A``, so ``d^2 x_K / d d_j d d_k = A J_min(j,k)``).
3. **Pontryagin's check, the same as the IPOPT path's.** The costate at the end of the move solves
   ``J^T mu = 1`` (stationarity of ``sum(d)`` in each ``d_j``: the Hamiltonian vanishes), and the
   multiplier of the ``k``-th continuity constraint is ``Phi_after_k^T mu``: exactly what the
   multiple-shooting NLP's ``lam_g`` would be (up to its positive objective scale). The switching
   function ``sigma = B^T lambda`` is then checked by
   :func:`~wb_ocp.front_ends.bang_bang.switching.switching_function_check`; where its sign disagrees
   with ``u`` an arc is inserted (:func:`~wb_ocp.front_ends.bang_bang.switching.insert_missing_arcs`),
   where an arc shrinks to zero it is dropped, and Newton runs again.

The result is accepted only if Newton converged (scaled end residual <= :data:`END_TOL`), every arc
is positive, ``sign(sigma) == sign(u)`` at every sampled arc-interior point, ``|sigma|`` at the switches
is <= :data:`SIGMA_TOL` of its maximum, the interior nodes lie inside the plant's position range (the
IPOPT path's node bounds) and the move is not longer than an LP-proven upper bound. For LTI plants an
extremal steering to a rest state (an equilibrium) is the time-optimal command (normal systems,
Hermes & LaSalle), so these checks certify the minimum. Otherwise :func:`design_lti` returns ``None``
and the front end runs its IPOPT stages, as it did before this path existed.

It covers one LTI scenario ending exactly at a state (at rest, or in steady motion for a
terminal-velocity move), with or without robust copies; several scenarios and vibration budgets
(inequalities) take the IPOPT path.
"""

from __future__ import annotations

import logging
import math
import time
from types import SimpleNamespace
from typing import Any

import numpy as np

from ...command import Command
from ...parallel import native_solver
from ...plants.lti import lam_max
from ..base import FrontEndResult
from .switching import arcs_from_grid, insert_missing_arcs, merge_arcs, switching_function_check

log = logging.getLogger(__name__)

#: Newton's tolerance on the end residual scaled by the states' magnitudes (IPOPT's stage uses 1e-10).
END_TOL = 1e-12
#: Tolerance on the KKT stationarity residual when arcs outnumber end conditions.
KKT_TOL = 1e-10
#: Pontryagin: ``|sigma|`` at a switch, relative to ``max |sigma|``, must be below this.
SIGMA_TOL = 1e-6
#: LP arcs shorter than this fraction of the move are merged into their neighbours before Newton.
SLIVER = 1e-3
#: Refined arcs shorter than this fraction of the move are dropped (as the IPOPT path's ``ZERO_ARC``).
ZERO_ARC = 1e-7
#: Floor of a state's scale relative to the largest (block-modal coordinates: a stiff mode's states
#: are 1e-9 of the rigid body's and must keep their weight).
SCALE_FLOOR = 1e-14
#: Points per period of the plant's fastest mode on the structure LP's grid (its ``intervals`` are a
#: floor): an end correction shorter than a period is seen, not stepped over; at most :data:`LP_MAX_INTERVALS`.
LP_POINTS_PER_PERIOD = 8
LP_MAX_INTERVALS = 100_000
#: Above this many intervals the LP is solved by HiGHS's interior point method and crossover (a vertex,
#: as the dual simplex's: 0.4 s instead of 2.7 s at 50 000 intervals).
LP_IPM_ABOVE = 10_000
#: Rounds of structure repair (dropped zero arcs, arcs inserted from the switching function).
MAX_ROUNDS = 6
#: Newton steps of the square system (from an LP structure it converges in about 5) and of the KKT system.
NEWTON_MAX_ITER = 15
KKT_MAX_ITER = 30
#: Step halvings of the damped Newton, and the steps after which a residual still above 1e-3 of the
#: first one means a wrong structure (give up: the next LP or the IPOPT stages).
HALVINGS = 8
STALL_ITER = 8
#: Trial times of the LP beyond the first (a secant on the peak input) when Newton fails from the first.
MAX_LP = 8
#: A first LP needing a peak input above this (in units of the limit) is too far below the minimum
#: time to trust its arcs first.
FAR_PEAK = 1.05
#: A second LP needing less than this is well above the minimum time: its arcs may lack the minimum's
#: (the robust ascent to clamp at r = 3: 0.57 at 1.24 x the minimum, whose arcs Newton could not refine:
#: 44 ms of failed refinements before the third trial time's arcs converged in 4 ms).
FAR_LOW = 0.8
#: Relative slack of the LP-proven upper bound (the LP is exact; this is round-off room).
BOUND_SLACK = 1e-9


def _modal_basis(A: np.ndarray, B: np.ndarray) -> tuple:
    """``(V, V^-1, A_modal, B_modal, w_max, Mb, |Mb|_1, ratio)`` of :class:`ArcModel`: the block-modal basis,
    the fastest mode (rad/s) and the hold matrix balanced once (omega^2 entries would otherwise cost expm
    digits, as in :func:`wb_ocp.plants.expm.zoh_discretize`) with its 1-norm and the balancing ratios."""
    from ...plants.expm import balanced_for_stack, hold_matrix
    from ...plants.lti import block_modal_transform

    V = block_modal_transform(A)
    V_inv = np.linalg.inv(V)
    Am, Bm = V_inv @ A @ V, V_inv @ B
    return (V, V_inv, Am, Bm, lam_max(A), *balanced_for_stack(hold_matrix(Am, Bm)))


class ArcModel:
    """Exact arcs of one LTI plant: ``x_{j+1} = Phi(d_j) x_j + Gamma(d_j) u_j`` and their derivatives.

    The arcs are computed in block-modal coordinates ``z = V^-1 x``
    (:func:`~wb_ocp.plants.lti.block_modal_transform`): ``A``, ``B``, ``x0``, ``xf``, the node states of
    :meth:`arcs` and the costates of :meth:`end_costate` are in them, so that a stiff mode is states of
    its own, scaled by :meth:`state_scale`, not the difference of two rigid-body positions.
    :meth:`plant_states` and :meth:`plant_costates` map back to the plant's coordinates.

    Parameters
    ----------
    A : (nx, nx) array
    B : (nx,) array
    limit : input magnitude ``Tm`` of every arc
    x0, xf : (nx,) start and end states (the plant's coordinates)
    """

    def __init__(self, A: np.ndarray, B: np.ndarray, limit: float, x0: np.ndarray, xf: np.ndarray) -> None:
        from ...ocp.cache import CACHE

        A, B = np.asarray(A, float), np.asarray(B, float).ravel()
        # the plant's part (modal basis, balanced hold matrix) is made once per (A, B) and shared
        (self.V, self.V_inv, self.A, self.B, self.w_max, self._Mb, self._norm1, self._ratio) = CACHE.get(
            ("arc-model", A.shape, A.tobytes(), B.tobytes()), lambda: _modal_basis(A, B))
        self.n = self.A.shape[0]
        self.limit = float(limit)
        self.x0 = self.V_inv @ np.asarray(x0, float)
        self.xf = self.V_inv @ np.asarray(xf, float)
        self._last: tuple[tuple[bytes, bytes], dict[str, Any]] | None = None  # the last arcs(): Newton's last
        # evaluation is the extremal's point (read-only results)

    def step(self, d: float) -> tuple[np.ndarray, np.ndarray]:
        """``(Phi, Gamma)`` of one zero-order-hold step of length ``d`` (any sign)."""
        from scipy.linalg import expm

        E = expm(self._Mb * d) * self._ratio
        return E[: self.n, : self.n], E[: self.n, self.n]

    def steps(self, d: np.ndarray) -> np.ndarray:
        """``exp(M d_j)`` of every step at once, (K, nx+1, nx+1): :func:`~wb_ocp.plants.expm.expm_stack` of the
        balanced hold matrix (1e-14 relative; on the ten 11 x 11 arcs of a robust order 3 move 121 us instead of
        184 us for the term-by-term Taylor sum), unbalanced."""
        from ...plants.expm import expm_stack

        return expm_stack(self._Mb, d, self._norm1) * self._ratio

    def arcs(self, signs: np.ndarray, d: np.ndarray) -> dict[str, Any]:
        """Node states ``X`` (K+1, nx), ``J = d x_K / d d`` (nx, K) and ``after[j] = Phi_{K-1} ... Phi_{j+1}``
        (K, nx, nx) (the same dict again for the same arguments as the last call: do not modify it)."""
        key = (np.asarray(signs, float).tobytes(), np.asarray(d, float).tobytes())
        if self._last is not None and self._last[0] == key:
            return self._last[1]
        K, n = len(signs), self.n
        u = np.asarray(signs, float) * self.limit
        E = self.steps(d)
        Phi, Gu = E[:, :n, :n], E[:, :n, n] * u[:, None]
        X = np.empty((K + 1, n))
        X[0] = self.x0
        for j in range(K):
            X[j + 1] = Phi[j] @ X[j] + Gu[j]
        xdots = X[1:] @ self.A.T + u[:, None] * self.B  # at the end of each arc
        after = np.empty((K, n, n))
        P = np.eye(n)
        for j in range(K - 1, -1, -1):
            after[j] = P
            P = P @ Phi[j]
        J = np.einsum("kij,kj->ik", after, xdots)
        out = {"X": X, "J": J, "after": after}
        self._last = (key, out)
        return out

    def plant_states(self, Z: np.ndarray) -> np.ndarray:
        """States ``(..., nx)`` of these coordinates in the plant's: ``x = V z``."""
        return np.asarray(Z) @ self.V.T

    def plant_costates(self, M: np.ndarray) -> np.ndarray:
        """Costates ``(..., nx)`` of these coordinates in the plant's: ``lambda = V^-T mu``
        (``B^T lambda`` is the same switching function in both)."""
        return np.asarray(M) @ self.V_inv

    def state_scale(self, signs: Any, d: np.ndarray, extra: Any = ()) -> np.ndarray:
        """Per-state scale of Newton's residual: the largest magnitude along the arcs ``(signs, d)``, at
        the ends and at the plant-coordinate states ``extra`` (floored at :data:`SCALE_FLOOR` of the
        largest, for a state the command leaves at zero)."""
        guess = self.arcs(np.asarray(signs, float), np.asarray(d, float))["X"]
        rows = [guess, self.x0[None], self.xf[None]]
        extra = np.asarray(extra, float)
        if extra.size:
            rows.append(extra.reshape(-1, self.n) @ self.V_inv.T)
        xs = np.abs(np.vstack(rows)).max(axis=0)
        return np.maximum(xs, SCALE_FLOOR * max(float(xs.max()), 1e-12))

    def end_costate(self, J: np.ndarray) -> tuple[np.ndarray, float]:
        """``mu`` with ``J^T mu = 1`` (least squares when ``K > nx``) and the relative stationarity residual."""
        ones = np.ones(J.shape[1])
        mu = np.linalg.lstsq(J.T, ones, rcond=None)[0]
        return mu, float(np.abs(J.T @ mu - ones).max())


def damped_newton(fn: Any, z0: np.ndarray, tol: float, max_iter: int, halvings: int = HALVINGS,
                  stall_iter: int | None = STALL_ITER) -> tuple[np.ndarray, int, float]:
    """Damped Newton on ``fn(z) -> (r, J)``: ``(z, iterations, max |r|)``. Each step is halved (at most
    ``halvings`` times) until ``max |r|`` decreases; it stops when none does, when the step is below 1e-15,
    or -- a wrong structure, given up early -- when the residual is still above 1e-3 of the first after
    ``stall_iter`` steps (``None``: never). The one damped Newton of the bang-bang front end (the LTI fast
    path here, the re-solve of :mod:`.newton`)."""
    z = np.asarray(z0, float).copy()
    with np.errstate(over="ignore", invalid="ignore"):  # a trial step may overflow: it is rejected below
        return _damped_newton(fn, z, tol, max_iter, halvings, stall_iter)


def _damped_newton(fn: Any, z: np.ndarray, tol: float, max_iter: int, halvings: int,
                   stall_iter: int | None) -> tuple[np.ndarray, int, float]:
    r, J = fn(z)
    norm = norm0 = float(np.abs(r).max())
    it = 0
    while norm > tol and it < max_iter and np.isfinite(norm):
        it += 1
        try:
            step = np.linalg.solve(J, r)
        except np.linalg.LinAlgError:
            break
        t = 1.0
        for _ in range(halvings):
            zn = z - t * step
            rn, Jn = fn(zn)
            nn = float(np.abs(rn).max())
            if np.isfinite(nn) and nn < norm:
                break
            t *= 0.5
        else:
            break
        z, r, J, norm = zn, rn, Jn, nn
        if np.abs(t * step).max() < 1e-15:
            break
        if stall_iter is not None and it >= stall_iter and norm > 1e-3 * norm0:
            break
    return z, it, norm


def refine_arcs(model: ArcModel, signs: list[int], d0: np.ndarray,
                x_scale: np.ndarray) -> tuple[np.ndarray, int, float] | None:
    """Exact durations of the arcs ``signs`` from the guess ``d0`` (Newton; KKT Newton if ``K > nx``).

    Returns ``(d, iterations, residual)`` or ``None`` if Newton did not converge or ``K < nx``.
    """
    K, n = len(signs), model.n
    if K < n:
        return None
    s = np.asarray(signs, float)
    # the time unit: a power of two near the move time, so that z = d / t_ref and back are exact and Newton's
    # first evaluation is the guess's own (the arcs of the state scale, reused: one chain less a solve)
    t_ref = 2.0 ** round(math.log2(float(np.sum(d0))))
    inv = 1.0 / x_scale

    def fn(z):
        a = model.arcs(s, z * t_ref)
        return (a["X"][-1] - model.xf) * inv, inv[:, None] * a["J"] * t_ref

    if K == n:
        z, it, res = damped_newton(fn, d0 / t_ref, END_TOL, NEWTON_MAX_ITER)
        return (z * t_ref, it, res) if res <= END_TOL and np.all(np.isfinite(z)) else None

    def kkt(y):
        z, nu = y[:K], y[K:]
        a = model.arcs(s, z * t_ref)
        Jz = inv[:, None] * a["J"] * t_ref
        r = (a["X"][-1] - model.xf) * inv
        # d^2 x_K / d d_j d d_k = A J_min(j,k): Phi(d) commutes with A
        w = (nu * inv) @ model.A @ a["J"] * t_ref**2
        H = w[np.minimum.outer(np.arange(K), np.arange(K))]
        G = np.concatenate([1.0 + Jz.T @ nu, r])
        DG = np.block([[H, Jz.T], [Jz, np.zeros((n, n))]])
        return G, DG

    r0, J0 = fn(d0 / t_ref)
    nu0 = np.linalg.lstsq(J0.T, -np.ones(K), rcond=None)[0]
    y, it, res = damped_newton(kkt, np.concatenate([d0 / t_ref, nu0]), KKT_TOL, KKT_MAX_ITER)
    z = y[:K]
    r_end = float(np.abs(fn(z)[0]).max())
    ok = res <= KKT_TOL and r_end <= END_TOL * 100 and np.all(np.isfinite(z))
    return (z * t_ref, it, max(res, r_end)) if ok else None


def grid_lp(model: ArcModel, T: float, N: int) -> dict[str, Any] | None:
    """The condensed LP at trial time ``T`` on ``N`` intervals: ``max lambda`` s.t. ``G u = lambda b``,
    ``|u| <= 1`` (``u`` in units of the limit). Returns ``u`` (N,), ``peak = 1 / lambda`` (the smallest
    peak input, in units of the limit, that makes the move in ``T``) and HiGHS's iterations."""
    n = model.n
    Phi, Gam = model.step(T / N)
    G = np.empty((n, N))
    v = Gam * model.limit
    for k in range(N - 1, -1, -1):
        G[:, k] = v
        v = Phi @ v
    x = model.x0
    for _ in range(N):  # Phi^N x0 by N steps: the same products as the grid's
        x = Phi @ x
    b = model.xf - x
    scale = np.maximum(np.abs(G).max(axis=1), np.abs(b))
    scale[scale == 0.0] = 1.0
    A_eq = np.hstack([G / scale[:, None], -(b / scale)[:, None]])
    c = np.zeros(N + 1)
    c[-1] = -1.0
    bounds = np.empty((N + 1, 2))
    bounds[:N] = (-1.0, 1.0)
    bounds[N] = (0.0, np.inf)
    try:
        x, it = _highs(c, A_eq, bounds)
    except (ImportError, AttributeError, TypeError):  # another scipy: its public linprog (same HiGHS)
        from scipy.optimize import linprog

        res = linprog(c, A_eq=A_eq, b_eq=np.zeros(n), bounds=bounds, method="highs-ds")
        x, it = (res.x, int(res.nit)) if res.status == 0 else (None, int(res.nit))
    if x is None or not x[-1] > 0:
        return None
    return {"u": x[:N], "peak": 1.0 / float(x[-1]), "iterations": it, "T": T, "N": N}


def _highs(c: np.ndarray, A_eq: np.ndarray, bounds: np.ndarray) -> tuple[np.ndarray | None, int]:
    """``min c x`` s.t. ``A_eq x = 0``, bounds; HiGHS called directly (scipy's bundled binding): the
    same solver as ``linprog(method="highs-ds")`` without its ~3 ms of option checking per call.
    Returns ``(x or None, simplex iterations)``."""
    from scipy.optimize._highspy import _core

    n, m = A_eq.shape
    h = _core._Highs()
    h.setOptionValue("output_flag", False)
    if m > LP_IPM_ABOVE:  # interior point, then crossover to a vertex: dual simplex takes seconds here
        h.setOptionValue("solver", "ipm")
    lp = _core.HighsLp()
    lp.num_col_, lp.num_row_ = m, n
    lp.col_cost_, lp.col_lower_, lp.col_upper_ = c, bounds[:, 0], bounds[:, 1]
    lp.row_lower_ = lp.row_upper_ = np.zeros(n)
    a = lp.a_matrix_
    a.format_ = _core.MatrixFormat.kColwise
    a.start_ = np.arange(0, n * m + 1, n)
    a.index_ = np.tile(np.arange(n), m)
    a.value_ = A_eq.T.ravel()
    a.num_col_, a.num_row_ = m, n
    with native_solver():
        h.passModel(lp)
        h.run()
        it = int(h.getInfo().simplex_iteration_count)
        if h.modelStatusToString(h.getModelStatus()) != "Optimal":
            return None, it
        return np.array(h.getSolution().col_value), it


def _structure(lp: dict[str, Any], nx: int) -> tuple[list[int], np.ndarray]:
    """Arcs of an LP grid input, slivers merged (while at least ``nx`` arcs remain: a stiff mode's end
    correction is arcs far shorter than the move), durations rescaled to the time the full limit needs."""
    signs, d = arcs_from_grid(lp["u"], lp["T"] / lp["N"], 1.0)
    while len(signs) > 1:
        j = int(np.argmin(d))
        if d[j] > SLIVER * d.sum():
            break
        shorter = _without_arc(signs, d, j)
        if len(shorter[0]) < nx:
            break
        signs, d = shorter
    # the LP's vertex makes the move with peak input `peak` in T: with the full limit the move is
    # shorter, about sqrt(peak) (a rigid body's time goes as 1/sqrt of its force)
    return signs, d * np.sqrt(min(lp["peak"], 4.0))


def _without_arc(signs: list[int], d: np.ndarray, j: int) -> tuple[list[int], np.ndarray]:
    """The arcs without arc ``j`` (its neighbours of equal sign merged)."""
    keep = np.ones(len(signs), bool)
    keep[j] = False
    return merge_arcs([s for s, k in zip(signs, keep) if k], d[keep])


def design_lti(ctx: Any, intervals: int) -> FrontEndResult | None:
    """The fast exact path of the bang-bang front end on one LTI scenario, or ``None`` (not applicable,
    or a check failed: then the caller runs the IPOPT stages).

    Parameters
    ----------
    ctx : :class:`~wb_ocp.ocp.context.DesignContext` (its ``seed``, from a warm start, replaces the LP)
    intervals : grid intervals of the structure LP
    """
    if len(ctx.scenarios) != 1 or not ctx.plant.is_lti or ctx.end_mode != "rest":
        return None
    model = ArcModel(ctx.plant.A, ctx.plant.B, ctx.limit, ctx.x_start[0], ctx.x_end[0])
    seed = ctx.seed
    lps: list[dict[str, Any]] = []
    upper = np.inf

    def lp_at(T: float) -> dict[str, Any] | None:
        nonlocal upper
        t0 = time.perf_counter()
        n_lp = lp_intervals(intervals, T, model.w_max)
        lp = grid_lp(model, T, n_lp)
        ctx.solve_log.append({"stage": f"bang-bang LTI structure LP ({n_lp})", "solver": "highs", "solve_time_s":
                              time.perf_counter() - t0, "iterations": 0 if lp is None else lp["iterations"],
                              "return_status": "lp_failed" if lp is None else "optimal", "success": lp is not None})
        if lp is not None:
            lps.append(lp)
            if lp["peak"] <= 1.0:
                upper = min(upper, T)
        return lp

    def attempt(signs: list[int], d0: np.ndarray) -> FrontEndResult | None:
        return None if len(signs) < model.n else _refine_checked(ctx, model, signs, d0, upper)

    out = None
    if seed is not None and "signs" in seed:  # a previous solution's arcs, stretched to this move
        out = attempt(list(seed["signs"]), np.asarray(seed["durations_s"], float))
    T = float(ctx.t_guess)
    while out is None and len(lps) < MAX_LP:
        lp = lp_at(T)
        if lp is None:
            return None
        T = _next_time(lps)
        first = list(_candidates(lp, model.n))
        if len(lps) == 1 and (len(first[0][0]) != model.n or lp["peak"] > FAR_PEAK):
            # the first trial time is well below the minimum (more arcs than end conditions, or a peak
            # input well above the limit): the next trial time, nearer the minimum, usually shows
            # the structure; the first one's arcs are tried after it. If that one is well above the minimum
            # (peak below FAR_LOW), one more trial time first, its arcs tried first
            for _ in range(2):
                lp2 = lp_at(T)
                if lp2 is None:
                    break
                T = _next_time(lps)
                first = list(_candidates(lp2, model.n)) + first
                if lp2["peak"] >= FAR_LOW:
                    break
        for signs, d0 in first:
            out = attempt(signs, d0)
            if out is not None:
                break
    if out is None:
        log.info("LTI fast path: no certified extremal; running the IPOPT stages")
        return None
    out.checks["lti_fast"]["lp"] = [{"T_s": q["T"], "intervals": q["N"], "peak_fraction": q["peak"]} for q in lps]
    return out


def lp_intervals(intervals: int, T: float, w_max: float) -> int:
    """Intervals of the structure LP at trial time ``T``: ``intervals``, or :data:`LP_POINTS_PER_PERIOD`
    per period of the fastest mode (``w_max``, rad/s) if that is more, at most :data:`LP_MAX_INTERVALS`.

    A stiff mode's end correction lasts a fraction of its period (two-mass plant at ``omega_n = 1e4``:
    arcs of 0.05 and 0.13 ms at the end of a 0.4 s move); on a coarser grid the LP's arcs are periods
    away from it and Newton, whose residual oscillates with the mode, cannot reach it.
    """
    need = math.ceil(LP_POINTS_PER_PERIOD * T * w_max / (2.0 * math.pi))
    return int(min(max(intervals, need), max(intervals, LP_MAX_INTERVALS)))


def _candidates(lp: dict[str, Any], nx: int):
    """Arc structures of an LP grid input to refine, most faithful first: its arcs (slivers merged), and,
    if they outnumber the end conditions, the same with the shortest arcs merged away down to ``nx``
    (extra arcs of a coarse grid or of a trial time below the minimum)."""
    signs, d = _structure(lp, nx)
    yield signs, d
    while len(signs) > nx:
        j = int(np.argmin(d[1:-1])) + 1 if len(signs) > 2 else int(np.argmin(d))
        signs, d = _without_arc(signs, d, j)
        if len(signs) <= nx:
            yield signs, d


def _next_time(lps: list[dict[str, Any]]) -> float:
    """The next trial time of the structure LP: where the peak input of the last two LPs, a power law in ``T``
    (``log peak`` linear in ``log T``), reaches the limit; from one LP the rigid body's ``peak ~ T^-2``. A secant
    in ``T`` itself (before) could not follow the steep law of a short robust move with the lag (lagged
    19.09 -> 16.23 deg at r = 2: peaks 106, 0.011, 0.037, 42 at 2.3, 24, 13, 2.6 ms; the minimum is 3.75 ms)."""
    a = lps[-1]
    if len(lps) >= 2 and abs(lps[-2]["peak"] - a["peak"]) > 1e-12:
        b = lps[-2]
        la, lb = np.log(a["peak"]), np.log(b["peak"])
        lt = np.log(a["T"]) - la * (np.log(a["T"]) - np.log(b["T"])) / (la - lb)
        if np.isfinite(lt):
            return float(np.exp(lt))
    return float(a["T"] * np.sqrt(max(a["peak"], 1e-3)))


def _refine_checked(ctx: Any, model: ArcModel, signs: list[int], d0: np.ndarray,
                    upper: float) -> FrontEndResult | None:
    """Newton from ``(signs, d0)``, structure repairs, then every check; ``None`` if any fails."""
    from . import BangBangDecision

    # per-state scale: the largest magnitude along the guess and at the ends (as the NLP's state scale)
    x_scale = model.state_scale(signs, d0)
    t0 = time.perf_counter()
    iters = 0
    checks: dict[str, Any] = {}
    for _ in range(MAX_ROUNDS):
        # no arc starts at zero length (a singular Jacobian): a floor far below the fastest mode's period
        d0 = np.maximum(np.asarray(d0, float), min(1e-3 * float(np.sum(d0)) / len(d0), 1e-2 / model.w_max))
        out = refine_arcs(model, signs, d0, x_scale)
        if out is None:
            break
        d, it, res = out
        iters += it
        keep = d > ZERO_ARC * d.sum()
        if not keep.all():  # a zero (or negative) arc: the structure has fewer arcs
            signs, d0 = merge_arcs([s for s, k in zip(signs, keep) if k], np.abs(d[keep]))
            continue
        ext = extremal(ctx, model, signs, d)
        res_ns, cmd, stat = ext["costates"], ext["command"], ext["stationarity"]
        checks = {"switching_function": ext["switching_function"]}
        sw = checks["switching_function"]
        if sw["sign_agreement"] < 1.0:
            new = insert_missing_arcs([ctx.plant], res_ns, signs, d)
            if new is None:
                break
            signs, d0 = new
            continue
        T = float(d.sum())
        ok = sw["sigma_at_switches"] <= SIGMA_TOL and stat <= 1e-8 and T <= upper * (1.0 + BOUND_SLACK)
        ok = ok and _inside_range(ctx.plant, ext["X"])
        newton_s = time.perf_counter() - t0
        ctx.solve_log.append({"stage": f"bang-bang LTI Newton ({len(signs)} arcs)", "solver": "newton",
                              "iterations": iters, "solve_time_s": newton_s,
                              "return_status": "converged" if ok else "check_failed", "success": bool(ok)})
        if not ok:
            log.info("LTI fast path: checks failed (sigma at switches %.3g, stationarity %.3g, T %.6g vs "
                     "LP bound %.6g)", sw["sigma_at_switches"], stat, T, upper)
            return None
        checks["lti_fast"] = {"newton_iterations": iters, "end_residual": res, "stationarity": stat,
                              "lp_upper_bound_s": None if not np.isfinite(upper) else upper}
        decision = BangBangDecision(signs=tuple(int(v) for v in signs), durations_s=tuple(float(v) for v in d))
        return FrontEndResult("optimal", cmd, decision, res_ns.node_times, ext["X"], checks)
    ctx.solve_log.append({"stage": f"bang-bang LTI Newton ({len(signs)} arcs)", "solver": "newton",
                          "iterations": iters, "solve_time_s": time.perf_counter() - t0,
                          "return_status": "not_converged", "success": False})
    return None


def extremal(ctx: Any, model: ArcModel, signs: list[int], d: np.ndarray) -> dict[str, Any]:
    """Pontryagin's check of arcs ``(signs, d)`` that reach the end state.

    The costate at the end solves ``J^T mu = 1`` (``H = 1`` on every arc, the minimum-time Hamiltonian
    of the IPOPT convention ``L = T + mu^T (x_{k+1} - F(x_k))``); the multiplier of arc ``k``'s
    continuity constraint is ``Phi_after_k^T mu``, as the NLP's ``lam_g`` would be. Returns the arcs
    (:meth:`ArcModel.arcs`, in its coordinates), their node states ``X`` in the plant's, the ``costates``
    (``node_times``, ``lam_dyn`` as an NLP result has them, in the plant's coordinates),
    the ``command``, the ``stationarity`` residual of ``J^T mu = 1`` and the ``switching_function``
    check (:func:`~wb_ocp.front_ends.bang_bang.switching.switching_function_check`).
    """
    a = model.arcs(np.asarray(signs, float), np.asarray(d, float))
    mu, stat = model.end_costate(a["J"])
    costates = SimpleNamespace(node_times=np.concatenate([[0.0], np.cumsum(d)]),
                               lam_dyn=[model.plant_costates(np.einsum("kji,j->ki", a["after"], mu))])
    cmd = Command(costates.node_times, np.asarray(signs, float) * ctx.limit, "zoh", ctx.hold_after,
                  ctx.hold_before, label=f"bang-bang r={ctx.robust}")
    return {"arcs": a, "X": model.plant_states(a["X"]), "costates": costates, "command": cmd, "stationarity": stat,
            "switching_function": switching_function_check([ctx.plant], costates, cmd, 1)}


def _inside_range(plant: Any, X: np.ndarray) -> bool:
    """Interior nodes inside the position range (the IPOPT path's node bounds)."""
    rng = plant.position_range()
    if rng is None or len(X) <= 2:
        return True
    p = X[1:-1, plant.position_index]
    return bool(np.all(p >= rng[0]) and np.all(p <= rng[1]))
