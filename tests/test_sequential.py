"""The sequential LP and SQP of the non-LTI drive-rate search (``wb_ocp/front_ends/bang_bang/sequential.py``).

Source of the expected numbers: on an LTI plant the RK4 sample step the methods use is affine in the
state and the sample, so the min-peak problem is one convex LP and the smoothing problem one convex QP.
Both are solved here directly -- HiGHS (``scipy.optimize.linprog``) and DAQP -- on the step's own
matrices, read off the step Function by unit inputs: global optima that the iterative methods (which
never see that the plant is linear) must reach. On the nonlinear plant, ``tests/test_cycle_speed.py``
checks the least peaks against an independent IPOPT solve of the min-peak problem.
"""

from pathlib import Path

import casadi as ca
import numpy as np
import pytest
from scipy.optimize import linprog

from wb_ocp.front_ends.bang_bang import sampled as S
from wb_ocp.front_ends.bang_bang.sequential import min_peak, smoothest
from wb_ocp.io import load_problem
from wb_ocp.ocp.context import make_context

THESIS = Path(__file__).resolve().parent.parent / "problems" / "thesis"
RATE = 10000.0


@pytest.fixture(scope="module")
def linear():
    """The thesis descent at robust order 1 (6 states) on the linear model; its continuous optimum's
    averaged samples as the guess; the RK4 step's affine map ``x+ = A x + B u`` read off by unit inputs."""
    prob = load_problem(THESIS / "descent_first_bond.toml")
    ctx = make_context(prob.plant, prob.move.replace(drive_rate_hz=RATE), robust=1)
    p = ctx.scenarios[0]
    h = 1.0 / RATE
    F = S._sample_step(p, S._substeps(RATE), h)
    step = lambda x, u: np.asarray(F(x, u, u, h)).ravel()  # noqa: E731
    B = step(np.zeros(p.nx), 1.0)
    A = np.column_stack([step(e, 0.0) for e in np.eye(p.nx)])
    from wb_ocp import solve

    cont = solve(prob.plant, prob.move, "bang-bang", robust=1).command  # the search's own seed: the continuous optimum
    return ctx, A, B, lambda N: S.averaged_samples(cont, RATE, N) / ctx.limit


def _end_map(ctx, A, B, N):
    """``x_N = M u + f`` (physical units) of N samples."""
    cols, P = [], np.eye(A.shape[0])
    for _ in range(N):
        cols.append(P @ B)
        P = A @ P
    return np.column_stack(cols[::-1]), P @ ctx.x_start[0]


def _lp_peak(ctx, A, B, N):
    """The global least peak (scaled by the limit) of N samples landing at rest: one LP."""
    M, f = _end_map(ctx, A, B, N)
    s = np.abs(M).max(axis=1)  # row scaling (the LP's own)
    Aeq = np.hstack([M * ctx.limit / s[:, None], np.zeros((M.shape[0], 1))])
    beq = (ctx.x_end[0] - f) / s
    Aub = np.vstack([np.hstack([np.eye(N), -np.ones((N, 1))]), np.hstack([-np.eye(N), -np.ones((N, 1))])])
    c = np.zeros(N + 1)
    c[-1] = 1.0
    res = linprog(c, A_ub=Aub, b_ub=np.zeros(2 * N), A_eq=Aeq, b_eq=beq, bounds=[(None, None)] * N + [(0, None)],
                  method="highs", options={"primal_feasibility_tolerance": 1e-10, "dual_feasibility_tolerance": 1e-10})
    assert res.status == 0
    return float(res.x[-1])


def test_min_peak_reaches_the_lp_optimum_on_an_affine_step(linear):
    ctx, A, B, guess = linear
    for N in (71, 72, 75):  # 7.1 ms: SPEC 8's exact-LP minimum at 10 kHz, robust order 1 (exact ZOH)
        res = min_peak(ctx, N, RATE, guess(N))
        assert res.converged and res.iterations <= 15
        assert res.peak == pytest.approx(_lp_peak(ctx, A, B, N), rel=1e-8)
        assert res.end_error <= 1e-9
    # the peaks fall with N and cross the limit between 70 and 71 samples, as the exact-ZOH LP's N = 71
    peaks = [min_peak(ctx, N, RATE, guess(N)).peak for N in (70, 71)]
    assert peaks[0] > 1.0 >= peaks[1]


def test_smoothest_reaches_the_qp_optimum_on_an_affine_step(linear):
    ctx, A, B, guess = linear
    N = 75
    start = min_peak(ctx, N, RATE, guess(N))
    res = smoothest(ctx, N, RATE, start.v)
    assert res.converged and res.end_error <= 1e-9
    # the convex QP on the affine end map: least sum of squared steps, hold inputs at both ends
    M, f = _end_map(ctx, A, B, N)
    s = np.abs(M).max(axis=1)
    G, b = M * ctx.limit / s[:, None], (ctx.x_end[0] - f) / s
    H, g = S.smoothing_objective(N, N, ctx.hold_before / ctx.limit, ctx.hold_after / ctx.limit)
    qp = ca.conic("qp", "daqp", {"h": ca.DM(H).sparsity(), "a": ca.DM(G).sparsity()})
    ref = np.array(qp(h=H, g=g, a=G, lba=b, uba=b, lbx=-np.ones(N), ubx=np.ones(N))["x"]).ravel()
    np.testing.assert_allclose(res.v, ref, rtol=0, atol=1e-6)  # DAQP's own tolerance on the reference
    obj = lambda v: 0.5 * v @ H @ v + g @ v  # noqa: E731
    assert obj(res.v) <= obj(ref) + 1e-8 * abs(obj(ref))


def test_min_peak_outside_the_crank_range_is_not_converged(linear, monkeypatch):
    ctx, A, B, guess = linear
    p = ctx.scenarios[0]
    v0 = guess(75)
    # a range the move leaves (the descent ends at 0 rad): the result is reported as not converged
    monkeypatch.setattr(type(p), "position_range", lambda self: (0.05, 1.0))
    res = min_peak(ctx, 75, RATE, v0)
    assert not res.converged and "range" in res.reason


@pytest.mark.parametrize("case", ["optimum", "perturbed", "outside_range"])
def test_rest_violation_equals_the_nlps_own(linear, monkeypatch, case):
    # a same-problem warm start is accepted by S._rest_violation without building the NLP; source: the NLP's
    # own violation (SampledNLP.violation, its constraint Function and bounds) at the same point, which must agree
    # to round-off: at the min-peak optimum (end errors ~1e-12), at samples moved off it (end errors ~1e-2) and
    # with a crank range the states leave (a bound violation)
    ctx, A, B, guess = linear
    N = 75
    v = min_peak(ctx, N, RATE, guess(N)).v
    if case == "perturbed":
        v = np.clip(v + 0.01 * np.sin(np.arange(N)), -1, 1)
    if case == "outside_range":
        monkeypatch.setattr(type(ctx.scenarios[0]), "position_range", lambda self: (0.05, 1.0))
    h, sub = 1 / RATE, S._substeps(RATE)
    X = [S._propagate(S._sample_chain(p, sub, h), x0, v * ctx.limit, h) for p, x0 in zip(ctx.scenarios, ctx.x_start)]
    scales = [S.state_scales(Xi, xe) for Xi, xe in zip(X, ctx.x_end)]
    guesses = [Xi / s for Xi, s in zip(X, scales)]
    from wb_ocp.front_ends.bang_bang.sampled_nlp import SampledNLP  # built here (not the cached one: the range)

    nlp = SampledNLP(ctx.scenarios, N, RATE, sub, None, None, 1e-10, 10, True, ())
    ref = nlp.violation(v, guesses, scales, ctx.x_start, ctx.x_end, ctx.hold_before / ctx.limit,
                        ctx.hold_after / ctx.limit, ctx.limit)
    mine = S._rest_violation(ctx, v, guesses, scales)
    assert mine == pytest.approx(ref, rel=1e-9, abs=1e-13)
    assert (ref < 1e-9) if case == "optimum" else (ref > 1e-4)
