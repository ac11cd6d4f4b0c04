"""The least peak of a sampled command that lands at rest on a non-LTI plant: sequential linear programming.

For ``N`` samples of ``1 / rate`` (scaled ``v = u / limit``), every scenario's RK4 sample step
(:func:`~.sampled._sample_step`) and rest at both ends, this solves

    min  t   s.t.  |v_k| <= t,   x_N(v) = x_end  (every scenario)

locally: ``N`` is feasible for the drive when ``t <= 1``. The decision the search for the minimal ``N``
needs (:func:`~.sampled._search_nlp`) is this one number, with no smoothing objective, and its optimum is a
vertex (all samples but ``m - 1`` at ``+-t``, ``m`` end conditions), so sequential LP converges like Newton's
method once the LP finds the vertex's active set: 3-5 iterations on the bond-cycle moves (robust order 2,
the amplifier lag, 95-175 samples at 20 kHz), ~0.1 s a move, where IPOPT's smoothing NLP took 30-38
iterations (~1 s) to give up at ``N - 1``. A converged ``t > 1`` is a local certificate (a KKT point of
the min-peak problem above the limit) instead of an iteration cap.

Each iteration:

* simulate every scenario (the sample steps chained, :func:`~.sampled._sample_chain`, through a buffer);
* the end-state Jacobian ``G`` (scaled rows) from the dense per-step blocks of :func:`~.sampled_nlp.step_blocks`
  (``Function.map`` over the samples at the simulated states, then ``G[:, k] = Phi(N, k + 1) B_k`` backwards);
* the LP of the l1 penalty ``t + MU * sum |e|`` linearised, in a trust region on ``v`` (HiGHS through
  ``highspy``, one solver kept across the iterations, each LP started from the previous one's basis:
  :class:`_WarmLP`);
* a second-order correction: the trial point's end error removed by a least-squares step in the LP's active
  set (the free samples and ``t``, the samples at ``+-t`` moving with ``t``), which keeps full steps
  acceptable (without it the same moves took 40-60 iterations: the end map's curvature rejected them);
* accept on the ratio of actual to predicted decrease of the penalty, grow or shrink the region.

Scope: rest at the end (no vibration budget: its amplitude rows are not linearised here) on plants whose
sample step is not exact (:meth:`~wb_ocp.plants.base.Plant.is_lti` plants use the exact LP of
:mod:`.sampled`). The crank's operating range is checked on the result, not imposed: a result outside
it is reported as not converged, and the caller falls back to IPOPT.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import scipy.sparse as sp

from ...numeric import Buffered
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
#: Smoothing SQP: stop when no sample moves by more than this (scaled) and the end errors are below END_TOL.
SQP_STEP_TOL = 1e-9
#: Below this step the smoothing SQP keeps the active set and solves each QP exactly (:func:`_kkt_step`).
KKT_SWITCH = 1e-4
SQP_MAX_ITER = 15
#: A sample within this of ``t`` counts as at the peak (the LP's active set, the second-order correction).
ACTIVE = 1e-9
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
    """One scenario's sample steps: simulation and the scaled end-state Jacobian."""

    def __init__(self, p, x0, xe, N: int, rate: float, substeps: int, limit: float, v_guess: np.ndarray):
        from .sampled import _sample_chain, state_scales

        h = 1.0 / rate
        self.h, self.limit, self.N, self.nx = h, limit, N, p.nx
        self.step = Buffered(_sample_chain(p, substeps, h))
        self.x0, self.xe = np.asarray(x0, float), np.asarray(xe, float)
        self.s = state_scales(self.simulate(v_guess), self.xe)
        _, Jb, _, theta = step_blocks(p, substeps, h)
        self.jac = Buffered(Jb.map(N))  # through its buffer: the (nx x N (nx + 1)) blocks without a DM copy
        self.fixed = [np.repeat(self.s[:, None], N, 1), np.full((1, N), limit)]
        if theta is not None:
            self.fixed.append(np.repeat(np.asarray(theta, float).reshape(-1, 1), N, 1))
        self.range = (p.position_index, p.position_range())

    def simulate(self, v: np.ndarray) -> np.ndarray:
        from .sampled import _propagate

        return _propagate(self.step, self.x0, np.asarray(v, float) * self.limit, self.h)

    def end_error(self, X: np.ndarray) -> np.ndarray:
        return (X[-1] - self.xe) / self.s

    def jacobian(self, X: np.ndarray, v: np.ndarray) -> np.ndarray:
        """``d e / d v`` (``nx x N``) of the scaled end error."""
        nx, N = self.nx, self.N
        Z = np.vstack([(X[:-1] / self.s).T, v[None]])
        # per step k: [A_k | B_k] (nx x (nx + 1)); the buffer is column-major
        J = self.jac(Z, *self.fixed).reshape(N * (nx + 1), nx).T.reshape(nx, N, nx + 1)
        G = np.empty((nx, N))
        P = np.eye(nx)
        for k in range(N - 1, -1, -1):
            G[:, k] = P @ J[:, k, nx]
            P = P @ J[:, k, :nx]
        return G

    def in_range(self, X: np.ndarray) -> bool:
        pi, rng = self.range
        return rng is None or bool(np.all((X[:, pi] >= rng[0]) & (X[:, pi] <= rng[1])))


class _Scenarios:
    """Every scenario's chain of ``N`` sample steps: end errors, their Jacobian, the range check."""

    def __init__(self, ctx, N: int, rate: float, v_scales: np.ndarray) -> None:
        from .sampled import _substeps

        sub = _substeps(rate)
        self.chains = [_Chain(p, x0, xe, N, rate, sub, ctx.limit, v_scales)
                       for p, x0, xe in zip(ctx.scenarios, ctx.x_start, ctx.x_end)]

    def errors(self, v: np.ndarray) -> tuple[np.ndarray, list[np.ndarray]]:
        Xs = [c.simulate(v) for c in self.chains]
        return np.concatenate([c.end_error(X) for c, X in zip(self.chains, Xs)]), Xs

    def jacobian(self, Xs: list[np.ndarray], v: np.ndarray) -> np.ndarray:
        return np.vstack([c.jacobian(X, v) for c, X in zip(self.chains, Xs)])

    def result(self, v: np.ndarray, e: np.ndarray, Xs: list[np.ndarray], iterations: int,
               reason: str) -> SequentialResult:
        """The result at ``v``: converged when ``reason`` says so and every trajectory is in the crank's range."""
        ok = reason == "converged"
        if ok and not all(c.in_range(X) for c, X in zip(self.chains, Xs)):
            ok, reason = False, "outside the crank's operating range"
        return SequentialResult(float(np.abs(v).max()), v, float(np.abs(e).max()), iterations, ok, reason, Xs)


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


def min_peak(ctx, N: int, rate: float, v_guess: np.ndarray, max_iter: int = MAX_ITER) -> SequentialResult:
    """The least peak of ``N`` samples landing every scenario of ``ctx`` at rest, from ``v_guess`` (scaled
    samples; they also set the state scales, :func:`~.sampled.state_scales`). See the module's docstring."""
    v = np.asarray(v_guess, float).copy()
    sc = _Scenarios(ctx, N, rate, v)

    def penalty(v: np.ndarray, e: np.ndarray) -> float:
        return float(np.abs(v).max() + MU * np.abs(e).sum())

    e, Xs = sc.errors(v)
    m = e.size
    phi = penalty(v, e)
    rho = RHO_START
    # the LP over [dv (N), t, r+ (m), r- (m)]: G dv - r+ + r- = -e, +-(v + dv) <= t, |dv| <= rho
    c = np.concatenate([np.zeros(N), [1.0], np.full(2 * m, MU)])
    eye = sp.identity(N, format="csr")
    ones = sp.csr_matrix(np.ones((N, 1)))
    A_ub = sp.vstack([sp.hstack([eye, -ones, sp.csr_matrix((N, 2 * m))]),
                      sp.hstack([-eye, -ones, sp.csr_matrix((N, 2 * m))])], format="csr")
    slack = np.hstack([-np.eye(m), np.eye(m)])
    col_lo, col_hi = np.concatenate([np.full(N, -np.inf), np.zeros(1 + 2 * m)]), np.full(N + 1 + 2 * m, np.inf)
    lp = _WarmLP()
    reason, it = "iteration limit", 0
    G = sc.jacobian(Xs, v)
    while it < max_iter:
        it += 1
        col_lo[:N], col_hi[:N] = -rho, rho
        out = lp.solve(c, sp.vstack([A_ub, sp.csr_matrix(np.hstack([G, np.zeros((m, 1)), slack]))], format="csc"),
                       np.concatenate([np.full(2 * N, -np.inf), -e]), np.concatenate([-v, v, -e]), col_lo, col_hi)
        if isinstance(out, str):
            reason = f"HiGHS: {out}"
            break
        x_lp, f_lp = out
        dv, t_lp = x_lp[:N], x_lp[N]
        pred = phi - f_lp
        if pred <= PRED_TOL and np.abs(e).max() <= END_TOL:
            reason = "converged"
            break
        vn = v + dv
        en, Xn = sc.errors(vn)
        # second-order correction in the LP's active set
        act = np.abs(vn) >= t_lp - ACTIVE
        sg = np.sign(vn)
        M = np.hstack([G[:, ~act], (G[:, act] @ sg[act])[:, None]])
        d = np.linalg.lstsq(M, -en, rcond=None)[0]
        vc = vn.copy()
        vc[~act] += d[:-1]
        vc[act] += sg[act] * d[-1]
        ec, Xc = sc.errors(vc)
        if penalty(vc, ec) < penalty(vn, en):
            vn, en, Xn = vc, ec, Xc
        phin = penalty(vn, en)
        ratio = (phi - phin) / pred if pred > 0 else 0.0
        if ratio > 0.1:
            v, e, Xs, phi = vn, en, Xn, phin
            G = sc.jacobian(Xs, v)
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
    commands of ``N`` samples that land at rest, from a feasible ``v_start`` (the min-peak point):
    Gauss-Newton SQP (the objective's Hessian; the end map linearised at each iterate), each QP by
    :func:`~.sampled.solve_qp` (DAQP). Stops when a step moves no sample by more than :data:`SQP_STEP_TOL`
    and the end errors are below :data:`END_TOL` (4-5 QPs on the bond-cycle moves; the end map's
    conditioning leaves the samples determined to ~1e-7 of the limit, where IPOPT's solution of the same
    NLP agrees)."""
    from .sampled import smoothing_objective, solve_qp

    v = np.clip(np.asarray(v_start, float), -1.0, 1.0)
    sc = _Scenarios(ctx, N, rate, v)
    H, g = smoothing_objective(N, N, ctx.hold_before / ctx.limit, ctx.hold_after / ctx.limit)
    lb, ub = -np.ones(N), np.ones(N)
    e, Xs = sc.errors(v)
    reason, it = "iteration limit", 0
    step = np.inf
    while it < max_iter:
        it += 1
        G = sc.jacobian(Xs, v)
        b = G @ v - e
        w = _kkt_step(H, g, G, b, v) if step <= KKT_SWITCH else None
        if w is None:
            w, _ = solve_qp(H, g, G, b, b, lb, ub, v)
        if w is None:
            reason = "the QP failed"
            break
        w = np.clip(w, -1.0, 1.0)
        step = float(np.abs(w - v).max())
        v = w
        e, Xs = sc.errors(v)
        if step <= SQP_STEP_TOL and np.abs(e).max() <= END_TOL:
            reason = "converged"
            break
    return sc.result(v, e, Xs, it, reason)


def _kkt_step(H: np.ndarray, g: np.ndarray, G: np.ndarray, b: np.ndarray, v: np.ndarray) -> np.ndarray | None:
    """The QP's solution with the active bounds of ``v`` kept (samples at +-1 stay, the others free), by one
    dense KKT solve: exact where DAQP stops at its tolerances (the QPs of the last steps move samples by
    ~1e-7 and DAQP's answer then scatters by as much). ``None`` if the active set does not hold (a free
    sample leaves [-1, 1] or an active bound's multiplier has the wrong sign): the caller solves the QP."""
    at = np.abs(v) >= 1.0 - ACTIVE
    f = ~at
    nf, m = int(f.sum()), G.shape[0]
    K = np.zeros((nf + m, nf + m))
    K[:nf, :nf] = H[np.ix_(f, f)]
    K[:nf, nf:] = G[:, f].T
    K[nf:, :nf] = G[:, f]
    wa = np.sign(v[at])
    rhs = np.concatenate([-g[f] - H[np.ix_(f, at)] @ wa, b - G[:, at] @ wa])
    try:
        sol = np.linalg.solve(K, rhs)
    except np.linalg.LinAlgError:
        return None
    w = v.copy()
    w[at] = wa
    w[f] = sol[:nf]
    lam = sol[nf:]
    # multipliers of the active bounds: the objective's gradient must push each against its bound
    grad = (H @ w + g + G.T @ lam)[at]
    if np.any(np.abs(w[f]) > 1.0) or np.any(grad * wa > 1e-9 * max(1.0, np.abs(grad).max(initial=0.0))):
        return None
    return w
