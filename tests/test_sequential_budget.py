"""The sequential LP and SQP of the drive-rate search with a vibration budget (``sequential.py``, issue 11: the box
cycle's scenario designs).

With a budget the end rows are the rest rows of the non-oscillatory modes (at zero) and each scenario's
flexible-mode amplitude within the budget, its circle replaced by the inscribed polygon of
``BUDGET_POLYGON`` sides. Sources of the expected numbers:

* on an LTI plant the RK4 sample step is affine, so the min-peak problem with the polygon rows is one LP and
  the smoothing problem one convex QP: solved here directly (HiGHS through ``scipy.optimize.linprog``, DAQP
  through CasADi) on the step's own matrices read off by unit inputs and the plant's eigenvectors computed
  here with numpy -- global optima the iterative methods must reach;
* on the nonlinear plant: an independent IPOPT solve (CasADi ``Opti``, its own derivatives of the mapped RK4
  graph) of the same min-peak problem, and the command re-simulated on every scenario plant by the box
  search's RK4 and by scipy (:func:`wb_ocp.analysis.evaluate`).
"""

from __future__ import annotations

import math
from pathlib import Path

import casadi as ca
import numpy as np
import pytest
from scipy.optimize import linprog

import wb_ocp
from wb_ocp.analysis import evaluate
from wb_ocp.analysis.worst_case import box_residuals
from wb_ocp.front_ends.bang_bang import sampled as S
from wb_ocp.front_ends.bang_bang.sequential import BUDGET_POLYGON, applies, min_peak, smoothest
from wb_ocp.io import load_problem
from wb_ocp.ocp.constraints import EndWithinBudget, inscribed_polygon
from wb_ocp.ocp.context import make_context

PROBLEMS = Path(__file__).resolve().parent.parent / "problems"
RATE = 10000.0
BUDGET = 10.0
#: omega edges of the box cycle's first exchange (SPEC 9): the same rigid body, other flexible modes
EDGES = [{"omega_scale": 0.95}, {"omega_scale": 1.05}]


@pytest.fixture(scope="module")
def linear():
    """The thesis descent (robust order 0) on the linear model with the omega edges as scenarios and the
    budget; each scenario's RK4 step as ``x+ = A x + B u`` read off by unit inputs; the continuous design's
    averaged samples as the guess."""
    prob = load_problem(PROBLEMS / "thesis" / "descent_first_bond.toml")
    move = prob.move.replace(drive_rate_hz=RATE, vibration_budget=BUDGET)
    ctx = make_context(prob.plant, move, robust=0, scenarios=EDGES)
    h = 1.0 / RATE
    steps = []
    for p in ctx.scenarios:
        F = S._sample_step(p, S._substeps(RATE), h)
        step = lambda x, u, F=F: np.asarray(F(x, u, u, h)).ravel()  # noqa: E731
        B = step(np.zeros(p.nx), 1.0)
        steps.append((np.column_stack([step(e, 0.0) for e in np.eye(p.nx)]), B))
    cont = wb_ocp.solve(prob.plant, prob.move, "bang-bang", robust=1).command
    return ctx, steps, lambda N: S.averaged_samples(cont, RATE, N) / ctx.limit


def _budget_rows(ctx, steps, N):
    """``(Aeq, beq, Aub, bub)`` of the end conditions over the scaled samples: per scenario ``x_N = M v + f``;
    the real modes of its continuous ``A`` at zero, the flexible pair's tip amplitude ``|c_k z_k|`` (``z = V^-1 d``,
    both of the conjugate pair: ``2 |c_k z_k|``) within the inscribed polygon of the budget -- from numpy's
    eigenvectors, not the package's modal rows."""
    Aeq, beq, Aub, bub = [], [], [], []
    M_sides = BUDGET_POLYGON
    for p, (A, B), x0, xe in zip(ctx.scenarios, steps, ctx.x_start, ctx.x_end):
        cols, P = [], np.eye(p.nx)
        for _ in range(N):
            cols.append(P @ B)
            P = A @ P
        M = np.column_stack(cols[::-1]) * ctx.limit
        f = P @ x0 - xe
        lam, V = np.linalg.eig(np.asarray(p.A, float))
        W = np.linalg.inv(V)
        tip = np.asarray(p.tip_row, float).ravel()
        for k in range(p.nx):
            if abs(lam[k].imag) < 1e-9:  # a non-oscillatory mode: its coordinate at zero
                r = np.real(W[k])
                Aeq.append(r @ M / np.abs(r).max())
                beq.append(-(r @ f) / np.abs(r).max())
            elif lam[k].imag > 0:  # one of the pair: amplitude 2 |(tip V_k) (W_k d)|
                co = 2 * (tip @ V[:, k]) * W[k]
                for ph in 2 * np.pi * np.arange(M_sides) / M_sides:
                    row = np.cos(ph) * np.real(co) + np.sin(ph) * np.imag(co)
                    Aub.append(row @ M)
                    bub.append(math.cos(math.pi / M_sides) * BUDGET - row @ f)
    return np.array(Aeq), np.array(beq), np.array(Aub), np.array(bub)


@pytest.mark.parametrize("sides", [3, 16, 64])
def test_the_budget_polygon_is_inscribed_in_the_circle(sides):
    # the half-planes D_k . (Re z, Im z) <= c of every budget polygon row: on the unit circle the largest D_k . z is
    # cos of the angle to the nearest side's normal, so 1 on a normal and c = cos(pi / M) between two normals, where
    # the polygon's vertices then lie on the circle (inscribed). Source: the regular M-gon's geometry.
    D, c = inscribed_polygon(sides)
    assert D.shape == (sides, 2) and c == pytest.approx(math.cos(math.pi / sides), abs=1e-16)
    theta = np.linspace(0.0, 2 * np.pi, 7919)
    reach = (D @ np.vstack([np.cos(theta), np.sin(theta)])).max(axis=0)
    assert reach.min() >= c - 1e-15 and reach.max() <= 1 + 1e-15
    normals, vertices = 2 * np.pi * np.arange(sides) / sides, (2 * np.arange(sides) + 1) * np.pi / sides
    np.testing.assert_allclose((D @ np.vstack([np.cos(normals), np.sin(normals)])).max(axis=0), 1.0, atol=1e-15)
    np.testing.assert_allclose((D @ np.vstack([np.cos(vertices), np.sin(vertices)])).max(axis=0), c, atol=1e-15)


def test_modal_rows_of_the_reference_are_the_constraints(linear):
    # the reference's amplitude is the package's: EndWithinBudget's circle row at a random end error
    ctx, steps, _ = linear
    p, xe = ctx.scenarios[0], ctx.x_end[0]
    d = np.random.default_rng(0).normal(size=p.nx) * 1e-4
    g, lb, ub = EndWithinBudget([xe]).expressions(p, 0, ca.DM(xe + d).reshape((-1, 1)), ca.DM(xe), BUDGET)
    lam, V = np.linalg.eig(np.asarray(p.A, float))
    z = np.linalg.solve(V, d)
    amp = sum(2 * abs((np.asarray(p.tip_row, float).ravel() @ V[:, k]) * z[k]) for k in range(p.nx) if lam[k].imag > 0)
    assert float(g[-1]) + BUDGET == pytest.approx(amp, rel=1e-6)


def test_min_peak_with_a_budget_reaches_the_lp_optimum_on_an_affine_step(linear):
    ctx, steps, guess = linear
    assert ctx.end_mode == "budget" and applies(ctx)
    for N in (66, 70, 74):  # least peaks 1.18, 1.07 (above the limit), 0.96 (measured)
        Aeq, beq, Aub, bub = _budget_rows(ctx, steps, N)
        s = np.abs(Aeq).max(axis=1)
        # variables [v (N), t]: min t, |v_k| <= t, the rows
        A_ub = np.vstack([np.hstack([np.eye(N), -np.ones((N, 1))]), np.hstack([-np.eye(N), -np.ones((N, 1))]),
                          np.hstack([Aub, np.zeros((Aub.shape[0], 1))])])
        b_ub = np.concatenate([np.zeros(2 * N), bub])
        ref = linprog(np.r_[np.zeros(N), 1.0], A_ub=A_ub, b_ub=b_ub, A_eq=np.hstack([Aeq / s[:, None],
                      np.zeros((Aeq.shape[0], 1))]), b_eq=beq / s, bounds=[(None, None)] * N + [(0, None)],
                      method="highs", options={"primal_feasibility_tolerance": 1e-10,
                                               "dual_feasibility_tolerance": 1e-10})
        assert ref.status == 0
        res = min_peak(ctx, N, RATE, guess(N))
        assert res.converged and res.end_error <= 1e-9, res.reason
        assert res.peak == pytest.approx(ref.x[-1], rel=1e-8)
        # the point meets the reference's rows (its own polygon: within the circle of the budget)
        assert np.max(Aub @ res.v - bub) <= 1e-7 and np.abs(Aeq @ res.v - beq).max() <= 1e-7 * s.max()


def test_lp_matrix_through_end_states_is_the_direct_lp(linear):
    # min_peak's LP writes a scenario's polygon rows as W_s y_s with y_s = dx_N/dv dv as rows of their own
    # (_LPMatrix). Source: the direct rows, assembled densely here: for any dv, t, r+, r- and y_s = (d x_N / d v) dv
    # the matrix gives the peak rows dv - t and -dv - t, the end rows (W_s dx_N/dv) dv - r+ + r- of every scenario,
    # and 0 on the rows that define y (to rounding: 1e-12 of the largest entry). Random numbers for the Jacobian
    # parts (the matrix is linear in them), the polygon's own W.
    from wb_ocp.front_ends.bang_bang.sequential import _LPMatrix, _Scenarios

    ctx, _, guess = linear
    N = 66
    sc = _Scenarios(ctx, N, RATE, guess(N))
    _, Xs = sc.errors(guess(N))
    rng = np.random.default_rng(3)
    parts = [(rng.standard_normal((c.nx, N)), c.row_jacobian(X)) for c, X in zip(sc.chains, Xs)]
    A = _LPMatrix(sc, N)
    m = sc.lo.size
    assert A.factored == [True] * len(sc.chains) and A.ny == sum(c.nx for c in sc.chains)
    dv, t, rp, rm = rng.standard_normal(N), 0.7, rng.standard_normal(m), rng.standard_normal(m)
    y = np.concatenate([G @ dv for G, _ in parts])
    got = A.matrix(parts) @ np.concatenate([dv, [t], rp, rm, y])
    G = np.vstack([W @ G for G, W in parts])
    want = np.concatenate([dv - t, -dv - t, G @ dv - rp + rm, np.zeros(A.ny)])
    np.testing.assert_allclose(got, want, rtol=0, atol=1e-12 * np.abs(G).max() * np.abs(dv).sum())
    # the dense rows: nx of N entries per scenario, not one per polygon side
    assert A.matrix(parts).nnz < 2 * N * A.ny + 20 * m + 4 * N


def test_smoothest_with_a_budget_reaches_the_qp_optimum_on_an_affine_step(linear):
    ctx, steps, guess = linear
    N = 74  # the least N within the limit (above)
    start = min_peak(ctx, N, RATE, guess(N))
    res = smoothest(ctx, N, RATE, start.v)
    assert res.converged and res.end_error <= 1e-9, res.reason
    Aeq, beq, Aub, bub = _budget_rows(ctx, steps, N)
    # the linear model's rigid body does not see omega: the three scenarios' rest rows are one pair, repeated
    # (rank 2 of 6); DAQP takes their independent part (the row space by SVD, the same feasible set)
    U, sv, Vt = np.linalg.svd(Aeq, full_matrices=False)
    k = int(np.count_nonzero(sv > 1e-10 * sv[0]))
    assert k == 2
    Aeq, beq = Vt[:k], (U[:, :k].T @ beq) / sv[:k]
    A = np.vstack([Aeq, Aub])
    H, g = S.smoothing_objective(N, N, ctx.hold_before / ctx.limit, ctx.hold_after / ctx.limit)
    qp = ca.conic("qp", "daqp", {"h": ca.DM(H).sparsity(), "a": ca.DM(A).sparsity()})
    out = qp(h=H, g=g, a=A, lba=np.r_[beq, np.full(len(bub), -np.inf)], uba=np.r_[beq, bub],
             lbx=-np.ones(N), ubx=np.ones(N))
    assert qp.stats()["success"]
    ref = np.array(out["x"]).ravel()
    np.testing.assert_allclose(res.v, ref, rtol=0, atol=1e-6)  # DAQP's own tolerance on the reference
    obj = lambda v: 0.5 * v @ H @ v + g @ v  # noqa: E731
    assert obj(res.v) <= obj(ref) + 1e-8 * abs(obj(ref))


@pytest.fixture(scope="module")
def clamp_box():
    """ascent_clamp (SPEC 4.2) on the nonlinear plant with the lag at 5 kHz, the nominal plant and a box corner
    with an inertia error (its rigid body free to land elsewhere), budget 9 m/s^2; the robust-order-1 design's
    samples as the guess."""
    prob = load_problem(PROBLEMS / "nonlinear" / "ascent_clamp.toml")
    plant = wb_ocp.NonlinearWireBonder(amplifier_lag=True)
    rate = 5000.0
    seed = wb_ocp.solve(plant, prob.move, "bang-bang", robust=1, transcription=prob.transcription, drive_rate_hz=rate)
    point = {"omega_scale": 0.95, "inertia_scale": 0.9}
    ctx = make_context(plant, seed.move.replace(vibration_budget=9.0), robust=0, scenarios=[point],
                       transcription=prob.transcription)
    return prob, plant, rate, seed, point, ctx


def test_sampled_nlp_leaves_an_inertia_scenario_free_to_land_elsewhere(clamp_box):
    # (moved from test_box_robustness.py) A box point with an inertia error cannot land at the target under the
    # nominal plant's command (the crank ends ~0.05 rad off, still turning): its rigid body must be left free, as
    # in the Opti reference formulation, and its end error read relative to the curved rest manifold of the
    # slider crank (x_P(theta)), else the linearised budget sees 10-200 m/s^2 that is not there and every N looks
    # infeasible (issue 13: the box cycle walked up from 175 samples to 244 and never ended). IPOPT's NLP (the
    # exact circle, the path of min_peak = false) against the same NLP in Opti.
    prob, plant, rate, seed, point, ctx = clamp_box
    assert ctx.free_rigid_end == (False, True)
    N = len(seed.decision.samples)
    guess = S.averaged_samples(seed.command, rate, N)
    ok_a, u_a, _, st_a = S._nlp_solve(ctx, N, rate, guess)
    ok_b, u_b, _, st_b = S._nlp_solve_opti(ctx, N, rate, guess)
    assert ok_a and ok_b, (st_a["return_status"], st_b["return_status"])
    np.testing.assert_allclose(u_a, u_b, rtol=0, atol=1e-6)  # the same NLP (IPOPT tol 1e-10)
    cmd = wb_ocp.Command(np.arange(N + 1) / rate, u_a, "zoh", ctx.hold_after, ctx.hold_before)
    res = box_residuals(cmd, plant, [{}, point], start=ctx.move.start)
    # both plants within the design budget when simulated (RK4, 3 mode periods after the move)
    assert res.max() <= 9.0 * (1 + 1e-3), res


def _min_peak_opti(ctx, N, rate, guess):
    """min t s.t. |v_k| <= t, RK4 continuity of every scenario, EndWithinBudget's polygon rows: IPOPT on Opti."""
    h = 1.0 / rate
    opti = ca.Opti()
    V, t = opti.variable(1, N), opti.variable()
    U = ctx.limit * V
    free = list(ctx.free_rigid_end) + [False] * len(ctx.scenarios)
    for p, x0, xe, fr in zip(ctx.scenarios, ctx.x_start, ctx.x_end, free):
        F = p.discretize("zoh", S._substeps(rate), h)
        Xg = S._propagate(S._sample_chain(p, S._substeps(rate), h), x0, guess, h)
        s = S.state_scales(Xg, xe)
        Xs = opti.variable(p.nx, N + 1)
        X = ca.diag(ca.DM(s)) @ Xs
        opti.subject_to(((F.map(N)(X[:, :-1], U, U, h) - X[:, 1:]) / ca.repmat(ca.DM(s), 1, N)) == 0)
        opti.subject_to(Xs[:, 0] == x0 / s)
        g, lb, ub = EndWithinBudget([xe], (fr,)).polygon_expressions(p, 0, X, ca.DM(xe), ctx.move.vibration_budget,
                                                                      BUDGET_POLYGON)
        for i in range(g.shape[0]):
            opti.subject_to(g[i] == 0 if lb[i] == ub[i] else g[i] / ctx.move.vibration_budget <= 0)
        opti.set_initial(Xs, (Xg / s).T)
    opti.minimize(t)
    opti.subject_to(opti.bounded(-t, V, t))
    opti.set_initial(V, guess[None] / ctx.limit)
    opti.set_initial(t, float(np.abs(guess).max() / ctx.limit))
    opti.solver("ipopt", {"print_time": False}, {"print_level": 0, "tol": 1e-12, "sb": "yes"})
    return float(opti.solve().value(t))


def test_min_peak_with_a_budget_matches_ipopt_on_the_nonlinear_plant(clamp_box):
    prob, plant, rate, seed, point, ctx = clamp_box
    assert ctx.free_rigid_end == (False, True) and applies(ctx)
    N = len(seed.decision.samples)
    guess = S.averaged_samples(seed.command, rate, N)
    res = min_peak(ctx, N, rate, guess / ctx.limit)
    assert res.converged and res.end_error <= 1e-9, res.reason
    assert res.peak == pytest.approx(_min_peak_opti(ctx, N, rate, guess), rel=1e-6)
    # the min-peak point re-simulated on both plants (the box search's RK4, 3 mode periods): within the budget
    cmd = wb_ocp.Command(np.arange(N + 1) / rate, res.v * ctx.limit, "zoh", ctx.hold_after, ctx.hold_before)
    assert box_residuals(cmd, plant, [{}, point], start=ctx.move.start).max() <= 9.0 * (1 + 1e-3)


def test_budget_design_by_min_peak_lp_is_no_longer_than_ipopts_and_within_the_budget(clamp_box):
    # the drive-rate search of a scenario design with a budget: each N by the min-peak LP (no IPOPT), the minimal
    # N no longer than the IPOPT search's (min_peak = false), the result within the budget on both plants by scipy
    prob, plant, rate, seed, point, ctx = clamp_box
    kw = dict(robust=0, scenarios=[point], transcription=prob.transcription, drive_rate_hz=rate)
    move = prob.move.replace(vibration_budget=9.0)
    sol = wb_ocp.solve(plant, move, "bang-bang", **kw)
    ref = wb_ocp.solve(plant, move, "bang-bang", min_peak=False, **kw)
    dr = sol.checks["drive_rate"]
    assert all(t["method"] == "min-peak SLP" for t in dr["tries"]) and dr["certified"]
    assert "least peak of N - 1 samples" in dr["minimum"] and "smoothing" in dr
    assert not any(t.get("method") == "min-peak SLP" for t in ref.checks["drive_rate"]["tries"])
    assert len(sol.decision.samples) <= len(ref.decision.samples)
    for p in ({}, point):
        rep, _ = evaluate(sol, plant.scaled(**p), after_s=3e-3)
        assert rep.residual_vibration_m_s2 <= 9.0 * (1 + 1e-3), (p, rep.residual_vibration_m_s2)
