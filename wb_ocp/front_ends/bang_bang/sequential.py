"""The least peak of a sampled command that meets its end conditions on a non-LTI plant: sequential linear
programming.

For ``N`` samples of ``1 / rate`` (scaled ``v = u / limit``), every scenario's RK4 sample step
(:func:`~.sampled._sample_step`), rest at the start and the end rows ``c(x_N)`` of the end mode, this solves

    min  t   s.t.  |v_k| <= t,   lo <= c(x_N(v)) <= hi  (every scenario)

At rest ``c = (x_N - x_end) / s`` and ``lo = hi = 0``; with a vibration budget ``c`` are the rows of the sampled
NLP's :func:`~.sampled_nlp.end_rows` (:class:`~wb_ocp.ocp.constraints.EndWithinBudget` linearised at the target:
the non-oscillatory modes at zero, each scenario's summed modal amplitude -- or, for an inertia or damping
scenario, its sampled free response -- within the budget), the same functions as IPOPT's NLP, equality rows
scaled to a largest coefficient of 1 in the scaled states.

locally: ``N`` is feasible for the drive when ``t <= 1``. The decision the search for the minimal ``N``
needs (:func:`~.sampled._search_nlp`) is this one number, with no smoothing objective, and its optimum is a
vertex (all samples but ``m - 1`` at ``+-t``, ``m`` end conditions), so sequential LP converges like Newton's
method once the LP finds the vertex's active set: 3-5 iterations on the bond-cycle moves (robust order 2,
the amplifier lag, 95-175 samples at 20 kHz), ~0.1 s a move, where IPOPT's smoothing NLP took 30-38
iterations (~1 s) to give up at ``N - 1``. A converged ``t > 1`` is a local certificate (a KKT point of
the min-peak problem above the limit) instead of an iteration cap.

Each iteration:

* simulate every scenario (the sample steps chained, :func:`~.sampled._sample_chain`, through a buffer);
* the end-state Jacobian (scaled rows) from the dense per-step blocks of :func:`~.sampled_nlp.step_blocks`
  (``Function.map`` over the samples at the simulated states, then ``G[:, k] = Phi(N, k + 1) B_k`` backwards),
  times the end rows' Jacobian;
* the LP of the l1 penalty ``t + MU * sum(violations of the rows)`` linearised, in a trust region on ``v`` (HiGHS
  through ``highspy``, one solver kept across the iterations, each LP started from the previous one's basis:
  :class:`_WarmLP`);
* a second-order correction: the trial point's end error removed by a least-squares step in the LP's active
  set (the free samples and ``t``, the samples at ``+-t`` moving with ``t``; the equality rows and the inequality
  rows the LP holds at their bound or the trial point violates), which keeps full steps
  acceptable (without it the same moves took 40-60 iterations: the end map's curvature rejected them);
* accept on the ratio of actual to predicted decrease of the penalty, grow or shrink the region.

Scope: rest or a vibration budget at the end (:func:`applies`), on plants whose sample step is not exact
(:meth:`~wb_ocp.plants.base.Plant.is_lti` plants use the exact LP of :mod:`.sampled`). The crank's operating
range is checked on the result, not imposed: a result outside it is reported as not converged, and the caller
falls back to IPOPT.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import scipy.sparse as sp

from ...numeric import Buffered, suffix_products
from ...parallel import native_solver
from .sampled_nlp import step_blocks

#: Weight of the scaled end errors in the l1 penalty (rows are O(1) after scaling; the multipliers of the
#: min-peak problem stay far below it on the bond cycle). If an iteration ends infeasible, the result is
#: "not converged" and the caller falls back to IPOPT.
MU = 100.0
#: Stop when the LP predicts less than this decrease of the penalty and the end errors are below END_TOL.
PRED_TOL = 1e-9
END_TOL = 1e-9
#: First trust-region radius and its largest (scaled samples; the limit is 1).
RHO_START = 0.5
RHO_MAX = 2.0
MAX_ITER = 40
#: Smoothing SQP: stop when no sample moves by more than this (scaled) and the end errors are below END_TOL, or by
#: at most SQP_NOISE with an exact step of the same active set as the last (:func:`smoothest`).
SQP_STEP_TOL = 1e-9
SQP_NOISE = 1e-6
#: Below this step the smoothing SQP keeps the active set and solves each QP exactly (:func:`_kkt_step`).
KKT_SWITCH = 1e-4
SQP_MAX_ITER = 15
#: A sample within this of ``t`` counts as at the peak (the LP's active set, the second-order correction).
ACTIVE = 1e-9
#: With a vibration budget, each scenario's amplitude circle is its inscribed polygon of this many sides
#: (:meth:`~wb_ocp.ocp.constraints.EndWithinBudget.polygon_expressions`, conservative by at most
#: ``1 - cos(pi / 64) = 0.12 %`` of the budget): rows linear in the end error, so that the least peak is a
#: vertex again. With the circle itself (its tangent in each LP) the least peak of the box cycle's descent
#: (3 scenarios, 175 samples) kept ~60 samples off the peak and the LPs crawled along the circle: 40
#: iterations, not converged. 32 sides gave the same box cycle (194.90 ms).
BUDGET_POLYGON = 64
#: A QP's sample within this of +-1, or an inequality end row within this of its bound (scaled), counts as active
#: where the smoothing SQP polishes a QP's answer by the exact KKT step of that active set, and for its next exact
#: step (:func:`smoothest`).
POLISH = 1e-7
#: Changes of the active set (inequality rows and sample bounds let go or taken up) within one exact step of the
#: smoothing SQP (:func:`_kkt_step`).
KKT_SWAPS = 4
#: Relative singular-value cut of the exact step's KKT solve (least squares): the rest rows of scenarios that differ
#: only in the flexible mode are nearly the same rows (the KKT matrix's condition number 1e19 on the box cycle's
#: descent, nominal and omega +-5 %), which leaves the step determined and the multipliers not.
KKT_RCOND = 1e-12
#: Relative singular-value cut of the smoothing QP's equality rows (:func:`_independent_rows`).
QP_RCOND = 1e-9
HIGHS_OPTIONS = {"primal_feasibility_tolerance": 1e-10, "dual_feasibility_tolerance": 1e-10}


@dataclass
class SequentialResult:
    """``v``: the samples (scaled by the limit) and ``peak`` their largest magnitude (of :func:`min_peak`: the
    least found, ``<= 1`` when the limit holds); ``converged``: a KKT point (of the min-peak problem, or of the
    smoothing one) with end errors below :data:`END_TOL` and the trajectory in the crank's range; ``states``:
    node states per scenario (physical units)."""

    peak: float
    v: np.ndarray
    end_error: float
    iterations: int
    converged: bool
    reason: str
    states: list[np.ndarray] = field(default_factory=list)


class _Chain:
    """One scenario's sample steps: simulation, its end rows and their Jacobian in the samples."""

    def __init__(self, p, x0, xe, N: int, rate: float, substeps: int, limit: float, v_guess: np.ndarray,
                 budget: float | None = None, free_rigid: bool = False):
        from .sampled import _sample_chain, state_scales
        from .sampled_nlp import end_rows

        h = 1.0 / rate
        self.h, self.limit, self.N, self.nx = h, limit, N, p.nx
        self.step = Buffered(_sample_chain(p, substeps, h))
        self.x0, self.xe = np.asarray(x0, float), np.asarray(xe, float)
        X = self.simulate(v_guess)
        self.s = state_scales(X, self.xe)
        _, Jb, _, theta = step_blocks(p, substeps, h)
        self.jac = Buffered(Jb.map(N))  # through its buffer: the (nx x N (nx + 1)) blocks without a DM copy
        self.fixed = [np.repeat(self.s[:, None], N, 1), np.full((1, N), limit)]
        if theta is not None:
            self.fixed.append(np.repeat(np.asarray(theta, float).reshape(-1, 1), N, 1))
        self.range = (p.position_index, p.position_range())
        if budget is None:  # rest: the rows are the scaled end error itself
            self.E = None
            self.lo = self.hi = np.zeros(p.nx)
            return
        self.E, self.EJ, _, lb, ub = end_rows(p, self.xe, free_rigid, budget, BUDGET_POLYGON)
        lb, ub = np.asarray(lb, float), np.asarray(ub, float)
        self.eq = lb == ub
        # equality rows to a largest coefficient of 1 in the scaled states (the amplitude rows are per budget)
        D = np.abs(np.asarray(self.EJ(X[-1] / self.s, self.s)))
        self.w = np.where(self.eq, 1.0 / np.maximum(D.max(axis=1, initial=0.0), 1e-300), 1.0)
        self.lo, self.hi = lb * self.w, ub * self.w

    def simulate(self, v: np.ndarray) -> np.ndarray:
        from .sampled import _propagate

        return _propagate(self.step, self.x0, np.asarray(v, float) * self.limit, self.h)

    def end_rows(self, X: np.ndarray) -> np.ndarray:
        """The end rows at the trajectory ``X`` (scaled; within ``[lo, hi]`` where the end mode holds)."""
        if self.E is None:
            return (X[-1] - self.xe) / self.s
        return self.w * np.asarray(self.E(X[-1] / self.s, self.s)).ravel()

    def state_jacobian(self, X: np.ndarray, v: np.ndarray) -> np.ndarray:
        """``d (x_N / s) / d v`` (``nx x N``): the scaled end state's Jacobian in the samples."""
        nx, N = self.nx, self.N
        Z = np.vstack([(X[:-1] / self.s).T, v[None]])
        # per step k: [A_k | B_k] (nx x (nx + 1)); the buffer is column-major
        J = self.jac(Z, *self.fixed).reshape(N, nx + 1, nx)  # [k, column, row]
        # G[:, k] = A_{N-1} ... A_{k+1} B_k
        return np.einsum("kij,kj->ik", suffix_products(J[:, :nx].transpose(0, 2, 1)), J[:, nx])

    def row_jacobian(self, X: np.ndarray) -> np.ndarray | None:
        """``d c / d (x_N / s)`` (``rows x nx``) of the end rows; None at rest (the rows are the scaled end state)."""
        if self.E is None:
            return None
        return self.w[:, None] * np.asarray(self.EJ(X[-1] / self.s, self.s))

    def in_range(self, X: np.ndarray) -> bool:
        pi, rng = self.range
        return rng is None or bool(np.all((X[:, pi] >= rng[0]) & (X[:, pi] <= rng[1])))


class _Scenarios:
    """Every scenario's chain of ``N`` sample steps: end rows, their bounds ``lo, hi`` and Jacobian, the range
    check."""

    def __init__(self, ctx, N: int, rate: float, v_scales: np.ndarray) -> None:
        from .sampled import _substeps

        sub = _substeps(rate)
        budget = ctx.move.vibration_budget if ctx.end_mode == "budget" else None
        self.chains = [_Chain(p, x0, xe, N, rate, sub, ctx.limit, v_scales, budget, f)
                       for p, x0, xe, f in zip(ctx.scenarios, ctx.x_start, ctx.x_end, _free_rigid(ctx))]
        self.lo = np.concatenate([c.lo for c in self.chains])
        self.hi = np.concatenate([c.hi for c in self.chains])
        self.eq = self.lo == self.hi

    def errors(self, v: np.ndarray) -> tuple[np.ndarray, list[np.ndarray]]:
        """The end rows at ``v`` and every scenario's trajectory."""
        Xs = [c.simulate(v) for c in self.chains]
        return np.concatenate([c.end_rows(X) for c, X in zip(self.chains, Xs)]), Xs

    def violation(self, e: np.ndarray) -> np.ndarray:
        """How far each row is outside ``[lo, hi]`` (0 inside)."""
        return np.maximum(self.lo - e, 0.0) + np.maximum(e - self.hi, 0.0)

    def jacobian(self, Xs: list[np.ndarray], v: np.ndarray) -> np.ndarray:
        """``d c / d v`` (``rows x N``) of every scenario's end rows."""
        return _rows_jacobian(self.jacobian_parts(Xs, v))

    def jacobian_parts(self, Xs: list[np.ndarray], v: np.ndarray) -> list[tuple[np.ndarray, np.ndarray | None]]:
        """Per scenario ``(d (x_N / s) / d v, d c / d (x_N / s))`` (:meth:`_Chain.state_jacobian`,
        :meth:`_Chain.row_jacobian`): the rows' Jacobian is their product (:func:`_rows_jacobian`)."""
        return [(c.state_jacobian(X, v), c.row_jacobian(X)) for c, X in zip(self.chains, Xs)]

    def result(self, v: np.ndarray, e: np.ndarray, Xs: list[np.ndarray], iterations: int,
               reason: str) -> SequentialResult:
        """The result at ``v``: converged when ``reason`` says so and every trajectory is in the crank's range."""
        ok = reason == "converged"
        if ok and not all(c.in_range(X) for c, X in zip(self.chains, Xs)):
            ok, reason = False, "outside the crank's operating range"
        return SequentialResult(float(np.abs(v).max()), v, float(self.violation(e).max()), iterations, ok, reason,
                                Xs)


def _rows_jacobian(parts: list[tuple[np.ndarray, np.ndarray | None]]) -> np.ndarray:
    """The end rows' Jacobian in the samples from :meth:`_Scenarios.jacobian_parts` (a rest scenario's rows are
    its scaled end state)."""
    return np.vstack([G if W is None else W @ G for G, W in parts])


class _LPMatrix:
    """The constraint matrix of :func:`min_peak`'s LPs, its sparsity fixed and its values filled per iteration.

    Columns ``[dv (N), t, r+ (m), r- (m), y]``, rows ``+-dv - t`` (the peak), the ``m`` end rows ``G dv - r+ + r-``
    and, for every scenario with more end rows than states (a vibration budget's polygon: up to 66 rows on 9
    states), ``y_s = d (x_N / s) / d v  dv`` as ``nx`` rows of their own, its end rows then ``W_s y_s - r+ + r-``
    with ``W_s`` their Jacobian in the scaled end state: the same LP (``y`` eliminated), with ``nx`` dense rows
    of ``N`` entries instead of one per polygon side. On the box cycle's descent (9 scenarios, 175 samples) a
    polygon LP had ~100,000 entries in its dense rows, ~16,000 so. A rest scenario's ``nx`` rows are its state
    already (``W = I``): no ``y``. The CSC order of the entries is found once (:meth:`matrix` only permutes
    the values)."""

    def __init__(self, sc: "_Scenarios", N: int) -> None:
        m = sc.lo.size
        rows, cols = [], []
        # the peak rows: dv_k - t <= -v_k, -dv_k - t <= v_k
        k = np.arange(N)
        rows += [k, k, N + k, N + k]
        cols += [k, np.full(N, N), k, np.full(N, N)]
        static = [np.ones(N), -np.ones(N), -np.ones(N), -np.ones(N)]
        i = np.arange(m)  # the end rows' slacks
        rows += [2 * N + i, 2 * N + i]
        cols += [N + 1 + i, N + 1 + m + i]
        static += [-np.ones(m), np.ones(m)]
        self.factored, self.blocks = [], []  # the dense blocks, in the order of matrix()'s values
        off, ny = 0, 0
        for c in sc.chains:
            m_s, nx = c.lo.size, c.nx
            f = c.E is not None and m_s > nx
            self.factored.append(f)
            if f:
                r0, c0 = 2 * N + m + ny, N + 1 + 2 * m + ny  # the definition rows of y_s, its columns
                rows.append(np.full(nx, r0) + np.arange(nx))  # -y_s
                cols.append(c0 + np.arange(nx))
                static.append(-np.ones(nx))
                self.blocks.append((2 * N + off, c0, m_s, nx))  # W_s in y_s's columns
                self.blocks.append((r0, 0, nx, N))  # d (x_N / s) / d v in dv's columns
                ny += nx
            else:
                self.blocks.append((2 * N + off, 0, m_s, N))  # G_s in dv's columns
            off += m_s
        self.ny = ny
        self.shape = (2 * N + m + ny, N + 1 + 2 * m + ny)
        self._static = np.concatenate(static)
        for r0, c0, nr, nc in self.blocks:  # row-major within a block, as ndarray.ravel()
            rows.append(np.repeat(r0 + np.arange(nr), nc))
            cols.append(np.tile(c0 + np.arange(nc), nr))
        rows, cols = np.concatenate(rows), np.concatenate(cols)
        order = np.lexsort((rows, cols))  # column-major: by column, then row
        self._order = order
        self.indices = rows[order].astype(np.int32)
        self.indptr = np.searchsorted(cols[order], np.arange(self.shape[1] + 1)).astype(np.int32)

    def matrix(self, parts: list[tuple[np.ndarray, np.ndarray | None]]) -> sp.csc_matrix:
        """The matrix at the scenarios' Jacobian parts (:meth:`_Scenarios.jacobian_parts`)."""
        vals = [self._static]
        for (G, W), f in zip(parts, self.factored):
            vals += [W.ravel(), G.ravel()] if f else [(G if W is None else W @ G).ravel()]
        data = np.concatenate(vals)[self._order]
        return sp.csc_matrix((data, self.indices, self.indptr), shape=self.shape)


class _WarmLP:
    """HiGHS (``highspy``) kept across the iterations of one :func:`min_peak`: each LP (the same shape, other
    ``G``, ``e``, ``v`` and trust region) starts from the previous one's optimal basis. On the bond cycle's 36 LPs
    (359 rows, 194 columns) the simplex took 200-400 iterations from scratch and 0-16 from the last basis: 2.4 ms a
    solve instead of 11 ms through ``scipy.optimize.linprog`` (the same HiGHS, a new model and no basis each call),
    the same optima (objectives within 2e-10)."""

    def __init__(self) -> None:
        import highspy

        self._hs = highspy
        self.h = highspy.Highs()
        self.h.setOptionValue("output_flag", False)
        for k, v in HIGHS_OPTIONS.items():
            self.h.setOptionValue(k, v)
        self.basis = None

    def solve(self, c: np.ndarray, A: sp.csc_matrix, row_lo: np.ndarray, row_hi: np.ndarray, col_lo: np.ndarray,
              col_hi: np.ndarray) -> tuple[np.ndarray, float] | str:
        """``min c x  s.t.  row_lo <= A x <= row_hi,  col_lo <= x <= col_hi``: ``(x, c x)``, or HiGHS's model
        status as text when it is not optimal."""
        hs = self._hs
        lp = hs.HighsLp()
        lp.num_col_, lp.num_row_ = A.shape[1], A.shape[0]
        lp.col_cost_, lp.col_lower_, lp.col_upper_ = c, col_lo, col_hi
        lp.row_lower_, lp.row_upper_ = row_lo, row_hi
        lp.a_matrix_.format_ = hs.MatrixFormat.kColwise
        lp.a_matrix_.start_, lp.a_matrix_.index_, lp.a_matrix_.value_ = A.indptr, A.indices, A.data
        with native_solver():
            self.h.passModel(lp)
            if self.basis is not None:
                self.h.setBasis(self.basis)
            self.h.run()
            status = self.h.getModelStatus()
            if status != hs.HighsModelStatus.kOptimal:
                self.basis = None
                return self.h.modelStatusToString(status)
            self.basis = self.h.getBasis()
            return np.array(self.h.getSolution().col_value), float(self.h.getInfo().objective_function_value)


def applies(ctx) -> bool:
    """Whether :func:`min_peak` and :func:`smoothest` cover ``ctx``'s end condition: rest, or a vibration budget
    where every scenario's amplitude is one term (its polygon rows exist: :func:`~.sampled_nlp.end_rows`)."""
    if ctx.end_mode == "rest":
        return True
    from .sampled_nlp import end_rows

    return all(end_rows(p, xe, f, ctx.move.vibration_budget, BUDGET_POLYGON) is not None
               for p, xe, f in zip(ctx.scenarios, ctx.x_end, _free_rigid(ctx)))


def _free_rigid(ctx) -> list[bool]:
    """Per scenario of ``ctx``: whether its rigid body is free to end off the target (``ctx.free_rigid_end``,
    empty when none is)."""
    return [bool(f) for f in ctx.free_rigid_end] + [False] * (len(ctx.scenarios) - len(ctx.free_rigid_end))


def min_peak(ctx, N: int, rate: float, v_guess: np.ndarray, max_iter: int = MAX_ITER) -> SequentialResult:
    """The least peak of ``N`` samples meeting every scenario's end rows in ``ctx`` (rest, or the vibration
    budget), from ``v_guess`` (scaled samples; they also set the state scales, :func:`~.sampled.state_scales`).
    See the module's docstring."""
    v = np.asarray(v_guess, float).copy()
    sc = _Scenarios(ctx, N, rate, v)

    def penalty(v: np.ndarray, e: np.ndarray) -> float:
        return float(np.abs(v).max() + MU * sc.violation(e).sum())

    e, Xs = sc.errors(v)
    m = e.size
    phi = penalty(v, e)
    rho = RHO_START
    # the LP over [dv (N), t, r+ (m), r- (m), y]: lo - e <= G dv - r+ + r- <= hi - e, +-(v + dv) <= t, |dv| <= rho
    # (G dv through y where a scenario has more rows than states: _LPMatrix)
    A = _LPMatrix(sc, N)
    ny = A.ny
    c = np.concatenate([np.zeros(N), [1.0], np.full(2 * m, MU), np.zeros(ny)])
    col_lo = np.concatenate([np.full(N, -np.inf), np.zeros(1 + 2 * m), np.full(ny, -np.inf)])
    col_hi = np.full(N + 1 + 2 * m + ny, np.inf)
    lp = _WarmLP()
    reason, it = "iteration limit", 0
    parts = sc.jacobian_parts(Xs, v)
    G = _rows_jacobian(parts)
    while it < max_iter:
        it += 1
        col_lo[:N], col_hi[:N] = -rho, rho
        out = lp.solve(c, A.matrix(parts), np.concatenate([np.full(2 * N, -np.inf), sc.lo - e, np.zeros(ny)]),
                       np.concatenate([-v, v, sc.hi - e, np.zeros(ny)]), col_lo, col_hi)
        if isinstance(out, str):
            reason = f"HiGHS: {out}"
            break
        x_lp, f_lp = out
        dv, t_lp = x_lp[:N], x_lp[N]
        pred = phi - f_lp
        viol = sc.violation(e)
        # converged: within the tolerances, and the LP predicts no decrease beyond removing what is left of them
        # (HiGHS's own tolerances keep the last ~1e-11 of a row's violation from going: MU times it over the
        # rows stayed above PRED_TOL on the budget's polygon rows)
        if viol.max() <= END_TOL and pred <= PRED_TOL + MU * viol.sum():
            reason = "converged"
            break
        vn = v + dv
        en, Xn = sc.errors(vn)
        # second-order correction in the LP's active set: the equality rows, and the inequality rows the LP
        # holds at their bound or the trial point violates, brought to that bound
        act = np.abs(vn) >= t_lp - ACTIVE
        sg = np.sign(vn)
        q = G @ dv - x_lp[N + 1:N + 1 + m] + x_lp[N + 1 + m:N + 1 + 2 * m]
        rows = sc.eq | (en > sc.hi) | (np.isfinite(sc.hi) & (q >= sc.hi - e - ACTIVE))
        target = np.where(en < sc.lo, sc.lo, sc.hi)  # an equality row's lo = hi; an inequality row's lo = -inf
        M = np.hstack([G[rows][:, ~act], (G[rows][:, act] @ sg[act])[:, None]])
        d = np.linalg.lstsq(M, target[rows] - en[rows], rcond=None)[0]
        vc = vn.copy()
        vc[~act] += d[:-1]
        vc[act] += sg[act] * d[-1]
        if np.abs(vc - vn).max() <= rho:  # within the trust region (near-dependent rows made it 10x the limit)
            ec, Xc = sc.errors(vc)
            if penalty(vc, ec) < penalty(vn, en):
                vn, en, Xn = vc, ec, Xc
        phin = penalty(vn, en)
        ratio = (phi - phin) / pred if pred > 0 else 0.0
        if ratio > 0.1:
            v, e, Xs, phi = vn, en, Xn, phin
            parts = sc.jacobian_parts(Xs, v)
            G = _rows_jacobian(parts)
            if ratio > 0.75 and np.abs(dv).max() > 0.99 * rho:
                rho = min(2.0 * rho, RHO_MAX)
        else:
            rho = 0.25 * float(np.abs(dv).max())
            if rho < 1e-13:
                reason = "trust region collapsed"
                break
    return sc.result(v, e, Xs, it, reason)


def smoothest(ctx, N: int, rate: float, v_start: np.ndarray, max_iter: int = SQP_MAX_ITER) -> SequentialResult:
    """The secondary objective of the sampled design (:data:`~.sampled.SECONDARY_OBJECTIVE`) among the
    commands of ``N`` samples that meet the end rows (rest, or the vibration budget), from a feasible ``v_start``
    (the min-peak point): Gauss-Newton SQP (the objective's Hessian; the end rows linearised at each iterate),
    each QP by :func:`~.sampled.solve_qp` (DAQP), below :data:`KKT_SWITCH` by the exact step of the active set
    (:func:`_kkt_step`). Stops with the end rows within :data:`END_TOL` of their bounds when a step moves no
    sample by more than :data:`SQP_STEP_TOL`, or by at most :data:`SQP_NOISE` with the exact step of the same
    active set as the step before: the end map's conditioning leaves the samples determined to ~1e-7 of the
    limit (where IPOPT's solution of the same NLP agrees), and each re-linearisation moves them by as much
    (4-5 QPs on the bond-cycle moves)."""
    from .sampled import smoothing_objective, solve_qp

    v = np.clip(np.asarray(v_start, float), -1.0, 1.0)
    sc = _Scenarios(ctx, N, rate, v)
    H, g = smoothing_objective(N, N, ctx.hold_before / ctx.limit, ctx.hold_after / ctx.limit)
    lb, ub = -np.ones(N), np.ones(N)
    e, Xs = sc.errors(v)
    reason, it = "iteration limit", 0
    step = np.inf
    held = sc.eq | (e >= sc.hi - POLISH)  # the rows the exact steps hold at their bound
    active = None  # the active set of the last exact step
    while it < max_iter:
        it += 1
        G = sc.jacobian(Xs, v)
        b = G @ v - e
        lo, hi = b + sc.lo, b + sc.hi  # the rows linearised at v: lo <= G w <= hi
        w = _kkt_step(H, g, G, lo, hi, held, v) if step <= KKT_SWITCH else None
        exact = w is not None
        if w is None:
            w, _ = solve_qp(H, g, *_independent_rows(G, lo, hi, sc.eq), lb, ub, v)
            if w is None:
                reason = "the QP failed"
                break
            if step <= KKT_SWITCH:  # polished: the QP's own active set, solved exactly
                wp = _kkt_step(H, g, G, lo, hi, sc.eq | (G @ w >= hi - POLISH), w, POLISH)
                w, exact = (w, False) if wp is None else (wp, True)
        held = sc.eq | (G @ w >= hi - POLISH)
        w = np.clip(w, -1.0, 1.0)
        step = float(np.abs(w - v).max())
        last, active = active, (held.tobytes(), (np.abs(w) >= 1.0 - ACTIVE).tobytes()) if exact else None
        v = w
        e, Xs = sc.errors(v)
        if sc.violation(e).max() <= END_TOL and (
                step <= SQP_STEP_TOL or (step <= SQP_NOISE and active is not None and active == last)):
            reason = "converged"
            break
    return sc.result(v, e, Xs, it, reason)


def _independent_rows(G: np.ndarray, lo: np.ndarray, hi: np.ndarray, eq: np.ndarray) -> tuple[np.ndarray, ...]:
    """``(A, lo, hi)`` of the QP: the equality rows of ``lo <= G w <= hi`` replaced by an orthonormal basis of their
    row space (singular values above :data:`QP_RCOND` of the largest) where they are dependent, the inequality rows
    as they are. The rest rows of scenarios that differ only in the flexible mode are nearly the same rows (rank 2
    of 6 on the linear model with the omega edges, exactly): DAQP then fails on every QP of the box cycle and
    HiGHS's QP (~90 ms each, 7 of the box cycle's 35 s) took over; the polish restores the dropped directions to
    the exact KKT step."""
    m = int(eq.sum())
    if m < 2:
        return G, lo, hi
    U, sv, Vt = np.linalg.svd(G[eq], full_matrices=False)
    k = int(np.count_nonzero(sv > QP_RCOND * sv[0]))
    if k == m:
        return G, lo, hi
    r = (U[:, :k].T @ lo[eq]) / sv[:k]
    return np.vstack([Vt[:k], G[~eq]]), np.concatenate([r, lo[~eq]]), np.concatenate([r, hi[~eq]])


def _kkt_step(H: np.ndarray, g: np.ndarray, G: np.ndarray, lo: np.ndarray, hi: np.ndarray, rows: np.ndarray,
              v: np.ndarray, at_bound: float = ACTIVE) -> np.ndarray | None:
    """The QP's solution with the active bounds of ``v`` kept (samples within ``at_bound`` of +-1 go there, the
    others are free) and the ``rows`` of ``lo <= G w <= hi`` held at their bound (equality rows at ``lo = hi``,
    inequality rows at ``hi``), by a dense KKT solve (least squares where the held rows are dependent: the rest
    rows of scenarios that differ only in the flexible mode nearly are): exact where the QP solvers stop at
    their tolerances (the QPs of the last steps move samples by ~1e-7 and DAQP's answer then scatters by as
    much). An inequality row or sample bound whose multiplier comes out with the wrong sign is let go and a row or
    sample that the solution takes past its bound is held there, up to :data:`KKT_SWAPS` times; ``None`` if the
    active set still does not hold (the caller solves the QP)."""
    at = np.abs(v) >= 1.0 - at_bound
    sign = np.sign(v)
    eq = lo == hi
    bound = np.where(eq, lo, hi)
    rows = rows | eq
    for _ in range(KKT_SWAPS + 1):
        f = ~at
        wa = sign[at]
        nf = int(f.sum())
        Ga = G[rows]
        m = Ga.shape[0]
        K = np.zeros((nf + m, nf + m))
        K[:nf, :nf] = H[np.ix_(f, f)]
        K[:nf, nf:] = Ga[:, f].T
        K[nf:, :nf] = Ga[:, f]
        rhs = np.concatenate([-g[f] - H[np.ix_(f, at)] @ wa, bound[rows] - Ga[:, at] @ wa])
        sol = np.linalg.lstsq(K, rhs, rcond=KKT_RCOND)[0]
        w = v.copy()
        w[at] = wa
        w[f] = sol[:nf]
        lam = np.zeros(G.shape[0])
        lam[rows] = sol[nf:]
        Gw = G @ w
        # an upper bound held: its multiplier is >= 0; a row let go: within its bounds; a sample at its bound: the
        # objective's gradient pushes it there; a free sample: within [-1, 1]
        neg = rows & ~eq & (lam < -1e-9 * max(1.0, np.abs(lam).max(initial=0.0)))
        over = ~rows & ((Gw > hi + END_TOL) | (Gw < lo - END_TOL))
        grad = H @ w + g + G.T @ lam
        push = at & (grad * sign > 1e-9 * max(1.0, np.abs(grad[at]).max(initial=0.0)))
        out = f & (np.abs(w) > 1.0)
        if not (neg.any() or over.any() or push.any() or out.any()):
            return w
        rows = (rows & ~neg) | over
        at = (at & ~push) | out
        sign = np.where(out, np.sign(w), sign)
    return None
