"""Re-solve a nearby move in about a millisecond: Newton steps on the switch times alone.

A bang-bang solution fixes the arc signs ``s_j``; for a nearby move (slightly other plant,
other end angle) the optimum usually keeps them and only the arc durations ``d_j`` move.
With ``K`` arcs and ``nx`` end conditions ``x(T) = x_end`` (robust copies included), the
time-optimal structure of an LTI plant has ``K == nx`` and the durations solve the square system

    F(d) = (x_K(d) - x_end) / x_scale = 0,    x_{j+1} = Phi(d_j) x_j + Gamma(d_j) s_j Tm,

exact for LTI plants through the matrix exponential of ``[[A, B], [0, 0]] d_j`` in plain numpy
(:class:`~wb_ocp.front_ends.bang_bang.lti.ArcModel`: nothing is built, a new plant costs nothing),
and through the transcription's own RK4 steps on the nonlinear plant (there the plant is baked
into a CasADi Function, built once per plant). The system is solved by damped Newton steps on
``F`` and its Jacobian (exact and cheap for LTI: ``dx_K/dd_j`` is the later arcs' ``Phi`` times
``xdot`` at the end of arc ``j``), seeded with the old durations.

With more arcs than end conditions (the nonlinear plant's optima often have ``K > nx``) Newton
runs on the KKT conditions of ``min sum(d) s.t. F(d) = 0`` instead (exact Hessian: by AD on the
nonlinear plant, in closed form for LTI).

The result is the NLP's optimum of the same structure (that optimum is the root of ``F``
when ``K == nx``): ``status`` is ``"newton"``. On an LTI plant the switching function is evaluated
too (the costate comes from the same Jacobian, :func:`~wb_ocp.front_ends.bang_bang.lti.extremal`)
and reported in ``checks["switching_function"]``; the status stays ``"newton"`` either way. On the
nonlinear plant the structure is not re-checked. Use ``solve(..., warm_start=solution)`` when the
move is far from the old one.
"""

from __future__ import annotations

import math
import time
from typing import Any

import casadi as ca
import numpy as np

from ...command import Command
from ...errors import ProblemError, SolveError
from ...ocp.cache import CACHE
from ...ocp.problem import Move, boundary_states, end_input
from ...plants.base import Plant
from ..base import FrontEndResult

#: Newton's tolerance on the scaled end-state residual (the NLP's own tolerance is 1e-10).
NEWTON_TOL = 1e-12
NEWTON_MAX_ITER = 30
#: Tolerance on the KKT residual (stationarity and scaled end residual) when arcs outnumber end conditions.
KKT_TOL = 1e-10
def _build_nonlinear(plant: Plant, signs: tuple[int, ...], m: int, substeps: int, h_max: float) -> ca.Function:
    """Residual and Jacobian ``(z, p) -> (r, J)`` with ``p = [x0, xf, limit, T_ref, x_scale]`` (plant baked in)."""
    nx, K = plant.nx, len(signs)
    F = plant.discretize("zoh", substeps, h_max)
    # MX: the step Function stays a call node, so derivatives do not expand the whole chain
    x0, xf, xs = ca.MX.sym("x0", nx), ca.MX.sym("xf", nx), ca.MX.sym("x_scale", nx)
    limit, t_ref = ca.MX.sym("limit"), ca.MX.sym("T_ref")
    z = ca.MX.sym("z", K)
    x = x0
    for j in range(K):
        u = signs[j] * limit
        for _ in range(m):
            x = F(x, u, u, z[j] * t_ref / m)
    p = ca.vertcat(x0, xf, limit, t_ref, xs)
    r = (x - xf) / xs
    return ca.Function("end_residual", [z, p], [r, ca.jacobian(r, z)], ["z", "p"], ["r", "J"])


def _kkt_function(fn: ca.Function, K: int, nx: int, n_p: int) -> ca.Function:
    """``(y, p) -> (G, dG/dy)``, ``y = [z, nu]``, ``G = [1 + J^T nu, r]``: stationarity of
    ``sum(z) + nu^T r(z)`` and feasibility (the NLP's optimum of this arc structure)."""
    z, nu, p = ca.MX.sym("z", K), ca.MX.sym("nu", nx), ca.MX.sym("p", n_p)
    r, J = fn(z, p)
    G = ca.vertcat(1.0 + ca.mtimes(J.T, nu), r)
    y = ca.vertcat(z, nu)
    return ca.Function("kkt", [y, p], [G, ca.jacobian(G, y)], ["y", "p"], ["r", "J"])


def newton(fn: ca.Function, z0: np.ndarray, par: np.ndarray, tol: float = NEWTON_TOL,
           max_iter: int = NEWTON_MAX_ITER) -> tuple[np.ndarray, int, float]:
    """Damped Newton on ``fn(z, p) -> (r, J)``; returns ``(z, iterations, max |r|)``
    (:func:`~wb_ocp.front_ends.bang_bang.lti.damped_newton`, without its early give-up: a re-solve
    starts from a neighbouring optimum)."""
    from .lti import damped_newton

    def numeric(z: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        r, J = fn(z, par)
        return np.array(r).ravel(), np.array(J)

    return damped_newton(numeric, z0, tol, max_iter, halvings=12, stall_iter=None)


def _cached(key: Any, build: Any) -> tuple[ca.Function, bool]:
    hit = key in CACHE
    return CACHE.get(key, build), hit


def rescaled_durations(durations: Any, plant: Plant, old: Move, new: Move) -> np.ndarray:
    """A previous solution's arc durations for ``old`` stretched to ``new``: times the ratio of the rigid-body
    minimum times of the two moves on ``plant`` (1 for the same move). Measured on the 15 thesis moves at
    r = 0-2 made 1 deg longer (LTI plants): Newton from the stretched arcs converges in 4-6 steps, from the
    old ones in 5-33 (most of them damped; 9 of 15 beyond the fast path's give-up at 8, one not at all)."""
    from ...baselines.rigid_body import time_from_amplitude

    d = np.asarray(durations, float)
    if old == new:
        return d
    rb = plant.rigid_body()
    try:
        t_old, t_new = (time_from_amplitude(m.amplitude, m.design_torque_limit, rb.inertia, rb.damping).move_time_s
                        for m in (old, new))
    except ProblemError:  # e.g. a zero amplitude: no scale
        return d
    return d * (t_new / t_old)


def newton_resolve(solution: Any, design: Plant, move: Move) -> FrontEndResult:
    """Re-solve a bang-bang ``solution`` for a nearby ``plant`` and/or ``move`` by Newton steps
    on the arc durations (same arc signs).

    Parameters
    ----------
    solution : a bang-bang :class:`~wb_ocp.solution.Solution` with arcs (``decision["signs"]``)
    design : the new design plant, robust copies included (the solution's robust order)
    move : the new move (same direction)

    Returns
    -------
    FrontEndResult with ``status = "newton"`` (:func:`wb_ocp.design.resolve` makes it a Solution);
    ``stats["solve_time_s"]`` is the wall time of this call,
    ``stats["newton_time_s"]`` the compiled rootfinder's, ``stats["built"]`` whether its Function
    had to be built.

    Raises
    ------
    SolveError
        if Newton does not converge or an arc shrinks to zero (the structure changed): solve the
        move with ``solve(..., warm_start=solution)`` instead.
    ProblemError
        if the solution has no arcs, uses several scenarios or a vibration budget, or the number
        of arcs differs from the number of end conditions.
    """
    from . import BangBangDecision

    wall = time.perf_counter()
    dec = solution.decision
    if (isinstance(dec, BangBangDecision) and dec.samples is not None) or move.drive_rate_hz is not None:
        # a design at the drive rate is N samples on a fixed grid, not arcs: no switch times to move
        raise ProblemError("newton_resolve: the move has a drive rate (move.drive_rate_hz): its design is a whole "
                           "number of samples, not arcs; re-solve on the grid with solve(..., warm_start=solution)")
    if not isinstance(dec, BangBangDecision) or not dec.has_arcs:
        raise ProblemError("newton_resolve: needs a bang-bang solution with arcs (decision.signs); "
                           f"got front end {solution.front_end!r} with decision keys {sorted(dec.to_dict())}")
    if len(solution.scenario_specs) > 1:
        raise ProblemError("newton_resolve: robust scenarios share one command (more end conditions than arcs); "
                           "use solve(..., warm_start=solution)")
    robust = design.robust_order
    if move.vibration_budget is not None:
        raise ProblemError("newton_resolve: a vibration budget is an inequality; use solve(..., warm_start=solution)")
    design.check_position(move.start, "move.start")
    design.check_position(move.end, "move.end")
    signs = tuple(int(s) for s in dec.signs)
    if np.sign(signs[0]) != np.sign(move.direction):
        raise ProblemError("newton_resolve: the move's direction differs from the solution's")
    d0 = rescaled_durations(dec.durations_s, design, solution.move, move)
    K, nx = len(signs), design.nx
    if K < nx:
        raise ProblemError(f"newton_resolve: {K} arcs but {nx} end conditions; use solve(..., warm_start=solution)")
    x0, xf = boundary_states(design, move)
    t_ref = float(d0.sum())
    h_max = 2.0 ** math.ceil(math.log2(2.0 * t_ref))
    if design.is_lti:
        return _resolve_lti(design, move, signs, d0, x0, xf, solution.node_states, robust, wall)
    else:
        xs = np.abs(np.vstack([x0, xf] + ([solution.node_states] if solution.node_states.size else []))).max(axis=0)
        xs = np.maximum(xs, 1e-6 * max(xs.max(), 1e-12))
        tr = solution.problem.get("transcription", {})
        m, sub = int(tr.get("nodes_per_segment", 1)), int(tr.get("substeps", 4))
        key = ("newton", "nl", repr(sorted(design.spec().items())), signs, m, sub, h_max)
        fn, hit = _cached(key, lambda: _build_nonlinear(design, signs, m, sub, h_max))
        par = np.concatenate([x0, xf, [move.design_torque_limit, t_ref], xs])
    t0 = time.perf_counter()
    if K == nx:
        z, iters, res_norm = newton(fn, d0 / t_ref, par)
        tol = NEWTON_TOL
    else:  # more arcs than end conditions: Newton on the KKT conditions of min sum(d) s.t. F(d) = 0
        kkt, _ = _cached(("kkt", key), lambda: _kkt_function(fn, K, nx, par.size))
        r0, J0 = (np.array(v) for v in fn(d0 / t_ref, par))
        nu0 = np.linalg.lstsq(J0.T, -np.ones(K), rcond=None)[0]
        y, iters, res_norm = newton(kkt, np.concatenate([d0 / t_ref, nu0]), par, KKT_TOL)
        z, tol = y[:K], KKT_TOL
    newton_s = time.perf_counter() - t0
    d = z * t_ref
    if not res_norm <= tol or not np.all(np.isfinite(d)):
        raise SolveError(f"newton_resolve: Newton did not converge (scaled end residual {res_norm:.3g} after "
                         f"{iters} steps); use solve(..., warm_start=solution)", "newton_failed")
    if np.any(d <= 0.0):
        raise SolveError("newton_resolve: an arc shrank to zero (the switch structure changed); "
                         "use solve(..., warm_start=solution)", "structure_changed")
    knots = np.concatenate([[0.0], np.cumsum(d)])
    cmd = Command(knots, np.asarray(signs, float) * move.design_torque_limit, "zoh", end_input(design, move),
                  design.hold_input(move.start), label=f"bang-bang r={robust} (newton)")
    stats = {"iterations": iters, "solve_time_s": time.perf_counter() - wall, "newton_time_s": newton_s,
             "built": not hit, "return_status": "success", "solver": "newton", "end_residual": res_norm,
             "stages": [{"stage": "newton switch times", "iterations": iters, "solve_time_s": newton_s}]}
    decision = BangBangDecision(signs=signs, durations_s=tuple(float(v) for v in d), warm_from_move_time_s=t_ref)
    checks = {"newton": {"switching_function_checked": False}}
    return FrontEndResult("newton", cmd, decision, stats=stats, checks=checks)


def _resolve_lti(design: Plant, move: Move, signs: tuple[int, ...], d0: np.ndarray, x0: np.ndarray,
                 xf: np.ndarray, nodes: np.ndarray, robust: int, wall: float) -> FrontEndResult:
    """:func:`newton_resolve` on an LTI plant: numpy arcs (:mod:`.lti`), the switching function checked (a
    :class:`SolveError` if it asks for other arcs: the structure changed) (``nodes``: the solution's node
    states, part of the residual's scale)."""
    from types import SimpleNamespace

    from . import BangBangDecision
    from .lti import ArcModel, extremal, refine_arcs

    limit = move.design_torque_limit
    model = ArcModel(design.A, design.B, limit, x0, xf)
    t0 = time.perf_counter()
    out = refine_arcs(model, list(signs), d0, model.state_scale(signs, d0, nodes))
    newton_s = time.perf_counter() - t0
    if out is None or not np.all(np.isfinite(out[0])):
        raise SolveError("newton_resolve: Newton did not converge; use solve(..., warm_start=solution)",
                         "newton_failed")
    d, iters, res_norm = out
    if np.any(d <= 0.0):
        raise SolveError("newton_resolve: an arc shrank to zero (the switch structure changed); "
                         "use solve(..., warm_start=solution)", "structure_changed")
    ctx = SimpleNamespace(plant=design, limit=limit, hold_after=end_input(design, move),
                          hold_before=design.hold_input(move.start), robust=robust)
    ext = extremal(ctx, model, list(signs), d)
    if ext["switching_function"]["sign_agreement"] < 1.0:  # these arcs land, but other arcs are shorter
        raise SolveError("newton_resolve: the switching function asks for other arcs (the switch structure "
                         "changed); use solve(..., warm_start=solution)", "structure_changed")
    cmd = Command(ext["command"].knots_s, ext["command"].values, "zoh", ctx.hold_after, ctx.hold_before,
                  label=f"bang-bang r={robust} (newton)")
    stats = {"iterations": iters, "solve_time_s": time.perf_counter() - wall, "newton_time_s": newton_s,
             "built": False, "return_status": "success", "solver": "newton", "end_residual": res_norm,
             "stages": [{"stage": "newton switch times", "iterations": iters, "solve_time_s": newton_s}]}
    decision = BangBangDecision(signs=signs, durations_s=tuple(float(v) for v in d),
                                warm_from_move_time_s=float(d0.sum()))
    checks = {"newton": {"switching_function_checked": True}, "switching_function": ext["switching_function"]}
    return FrontEndResult("newton", cmd, decision, ext["costates"].node_times, ext["X"], checks, stats)
