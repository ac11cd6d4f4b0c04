"""The LTI fast path of the bang-bang front end (issue 11 item 2): structure LP + exact Newton.

The fast path (``wb_ocp.front_ends.bang_bang.lti``) must give the IPOPT path's optimum (computed here
too, ``lti_fast=False``), agree with an independent fine-grid LP written in this file, solve grids the
IPOPT grid stage could not, and catch a wrong arc structure with Pontryagin's switching function.
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy.linalg import expm
from scipy.optimize import brentq, linprog

from tests.conftest import PROBLEMS
from wb_ocp.design import solve
from wb_ocp.io import load_problem
from wb_ocp.ocp import Move
from wb_ocp.ocp.context import make_context
from wb_ocp.plants import LTIPlant

MOVES = ["descent_first_bond", "ascent_loop", "descent_second_bond", "ascent_clamp", "rise_reset"]


def _problem(name: str):
    return load_problem(PROBLEMS / "thesis" / f"{name}.toml")


def _fast(sol) -> bool:
    return "lti_fast" in sol.checks


# r = 2 on three moves only: the IPOPT path needs ~3 s per r = 2 move (rise_reset is the one where it ends
# on a wrong extremal)
CASES = [(m, r) for m in MOVES for r in (0, 1)] + [(m, 2) for m in ("descent_first_bond", "ascent_loop", "rise_reset")]


@pytest.mark.parametrize("name,robust", CASES)
def test_fast_path_equals_ipopt_path(name, robust):
    # Source: the IPOPT path (grid stage + switching-time NLP, tol 1e-10) on the same move, computed here;
    # both are the exact optimum of the same arc structure: 1e-9 relative (issue 11 "no accuracy given up").
    prob = _problem(name)
    fast = solve(prob.plant, prob.move, robust=robust)
    ipopt = solve(prob.plant, prob.move, robust=robust, lti_fast=False)
    assert _fast(fast) and not _fast(ipopt)
    assert fast.status == "optimal"
    # the IPOPT path is "optimal" only where its own switching-function check passes (else "unverified")
    assert ipopt.status == ("optimal" if ipopt.checks["switching_function"]["sign_agreement"] >= 0.99
                            else "unverified")
    chk = fast.checks["switching_function"]
    assert chk["sign_agreement"] == 1.0 and chk["sigma_at_switches"] < 1e-6
    if ipopt.checks["switching_function"]["sign_agreement"] == 1.0:
        assert fast.move_time_s == pytest.approx(ipopt.move_time_s, rel=1e-9)
        assert list(fast.decision.signs) == list(ipopt.decision.signs)
        assert np.allclose(fast.switch_times_s, ipopt.switch_times_s, rtol=0, atol=1e-9 * ipopt.move_time_s)
    else:
        # the IPOPT path's own switching-function check flags its answer (rise_reset r = 2: sign agreement
        # 0.91, 8 switches): not an extremal. The fast path's certified one (9 switches) is shorter.
        assert fast.move_time_s < ipopt.move_time_s
    # the end state, robust copies included, by an independent propagation (scipy expm per arc)
    design = prob.plant.robustified(robust)
    x = design.rest_state(prob.move.start)
    M = np.zeros((design.nx + 1, design.nx + 1))
    M[:-1, :-1], M[:-1, -1] = design.A, design.B
    for u, d in zip(fast.command.values, np.diff(fast.command.knots_s)):
        E = expm(M * d)
        x = E[:-1, :-1] @ x + E[:-1, -1] * u
    xf = design.rest_state(prob.move.end)
    scale = np.abs(np.asarray(fast.node_states)).max(axis=0)
    assert np.all(np.abs(x - xf) <= 1e-7 * scale)


def _lp_oracle_time(plant, move, robust: int, N: int) -> float:
    """Minimum time on an N-interval zero-order-hold grid: the smallest T for which
    ``u in [-Tm, Tm]^N`` reaches the end state (a feasibility LP, bisected by Brent on its slack)."""
    design = plant.robustified(robust)
    n = design.nx
    x0, xf = design.rest_state(move.start), design.rest_state(move.end)
    Tm = move.torque_limit

    def slack(T: float) -> float:
        M = np.zeros((n + 1, n + 1))
        M[:n, :n], M[:n, n] = design.A, design.B
        E = expm(M * T / N)
        Phi, Gam = E[:n, :n], E[:n, n]
        cols, v = [], Gam * Tm
        for _ in range(N):
            cols.append(v)
            v = Phi @ v
        G = np.array(cols[::-1]).T
        b = xf - np.linalg.matrix_power(Phi, N) @ x0
        s = np.abs(G).max(axis=1)
        # max t s.t. G u = t b, |u| <= 1: the move is feasible in T iff t >= 1
        A_eq = np.hstack([G / s[:, None], -(b / s)[:, None]])
        res = linprog(np.r_[np.zeros(N), -1.0], A_eq=A_eq, b_eq=np.zeros(n),
                      bounds=[(-1, 1)] * N + [(0, None)], method="highs")
        return -res.fun - 1.0

    t_rigid = make_context(plant, move).rigid.move_time_s
    return brentq(slack, t_rigid, 2.0 * t_rigid, xtol=1e-14, rtol=1e-13)


@pytest.mark.parametrize("robust", [0, 1])
def test_fast_path_matches_fine_grid_lp_oracle(robust):
    # Independent oracle: the minimum time on a 400-interval ZOH grid (LP + root in T, written here).
    # A grid command that reaches the end state is a feasible continuous command, so the grid time is
    # an upper bound; it converges as h^2 (measured: 1.5e-6 relative at 400 intervals): tolerance 2e-5.
    prob = _problem("descent_first_bond")
    sol = solve(prob.plant, prob.move, robust=robust)
    assert _fast(sol)
    t_grid = _lp_oracle_time(prob.plant, prob.move, robust, 400)
    assert sol.move_time_s <= t_grid * (1 + 1e-9)
    assert (t_grid - sol.move_time_s) / sol.move_time_s < 2e-5


@pytest.mark.parametrize("robust", [1, 3])
def test_400_interval_grid_solves(robust):
    # Issue 11: "Linear r = 1 on 400 grid intervals fails: 3000 iterations in the grid stage". The grid
    # only finds the structure, so the exact optimum must not depend on it: 1e-10 relative to the
    # default (100-interval) design.
    prob = _problem("descent_first_bond")
    fine = solve(prob.plant, prob.move, robust=robust, intervals=400)
    base = solve(prob.plant, prob.move, robust=robust)
    assert fine.status == "optimal" and _fast(fine)
    assert fine.move_time_s == pytest.approx(base.move_time_s, rel=1e-10)
    assert fine.checks["switching_function"]["sign_agreement"] == 1.0


def test_wrong_structure_is_caught_by_switching_function():
    from wb_ocp.front_ends.bang_bang import lti

    # The descent's optimal arcs (r = 0) with the two middle arcs one flexible period longer reach some
    # end state exactly (it is made the target), but are not an extremal: sigma changes sign inside arcs.
    prob = _problem("descent_first_bond")
    base = solve(prob.plant, prob.move)
    signs = list(base.decision.signs)
    period = 2 * np.pi / prob.plant.params.omega
    wrong = np.asarray(base.decision.durations_s) + np.array([0.0, period, period, 0.0])
    design = prob.plant
    ctx0 = make_context(design, prob.move)
    m0 = lti.ArcModel(design.A, design.B, ctx0.limit, ctx0.x_start[0], ctx0.x_end[0])
    x_end = m0.plant_states(m0.arcs(np.asarray(signs, float), wrong)["X"][-1])
    plant = LTIPlant(design.A, design.B, design.tip_row, position_index=0, position_unit="rad")
    move = Move(prob.move.start, float(x_end[0]), torque_limit=prob.move.torque_limit,
                start_state=tuple(ctx0.x_start[0]), end_state=tuple(x_end))
    ctx = make_context(plant, move)
    model = lti.ArcModel(plant.A, plant.B, ctx.limit, ctx.x_start[0], ctx.x_end[0])
    ext = lti.extremal(ctx, model, signs, wrong)
    assert np.abs(ext["X"][-1] - x_end).max() <= 1e-9 * np.abs(x_end).max()  # it does reach the target
    assert ext["switching_function"]["sign_agreement"] < 0.9  # ... and is flagged
    # seeded with the wrong arcs, the fast path does not return them: it repairs or re-derives the
    # structure and ends at the IPOPT path's optimum of this move, shorter than the wrong command
    ctx.seed = {"signs": signs, "durations_s": wrong, "same_problem": True}
    res = lti.design_lti(ctx, 100)
    ipopt = solve(plant, move, lti_fast=False)
    assert res is not None and res.checks["switching_function"]["sign_agreement"] == 1.0
    assert res.command.duration_s < wrong.sum()
    assert res.command.duration_s == pytest.approx(ipopt.move_time_s, rel=1e-9)


def test_warm_start_uses_previous_arcs_without_lp():
    # a warm start from the same move's solution: Newton from its arcs, no LP, the same optimum
    prob = _problem("ascent_loop")
    cold = solve(prob.plant, prob.move, robust=1)
    warm = solve(prob.plant, prob.move, robust=1, warm_start=cold)
    assert _fast(warm) and warm.checks["lti_fast"]["lp"] == []
    assert warm.move_time_s == pytest.approx(cold.move_time_s, rel=1e-12)
    near = solve(prob.plant, prob.move.replace(end=prob.move.end * 1.02), robust=1, warm_start=cold)
    ref = solve(prob.plant, prob.move.replace(end=prob.move.end * 1.02), robust=1, lti_fast=False)
    assert _fast(near) and near.move_time_s == pytest.approx(ref.move_time_s, rel=1e-9)


def test_scenarios_and_budgets_take_the_ipopt_path():
    from wb_ocp.front_ends.bang_bang import lti

    # several plants sharing a command, or one with a vibration budget, end within a budget (inequalities):
    # not the fast path's problem; it declines (None) and the front end runs its IPOPT stages
    prob = _problem("ascent_loop")
    shared = make_context(prob.plant, prob.move, scenarios=[{"omega_scale": 1.03}])
    budget = make_context(prob.plant, prob.move.replace(vibration_budget=5.0))
    assert len(shared.scenarios) == 2
    assert lti.design_lti(shared, 100) is None and lti.design_lti(budget, 100) is None
    assert not shared.solve_log and not budget.solve_log  # declined before any work


def test_terminal_velocity_move_takes_the_fast_path():
    # SPEC 5.3 terminal velocity: arrive at -5 rad/s in steady motion; the end state is fixed, so the same
    # Newton and costate apply. Source: the IPOPT path on the same move, 1e-9 relative.
    from wb_ocp.plants import LinearWireBonder

    plant, move = LinearWireBonder(inertia_factor=1.08), Move(0.5288, 0.0, terminal_velocity=-5.0)
    fast, ipopt = solve(plant, move), solve(plant, move, lti_fast=False)
    assert _fast(fast) and fast.status == "optimal"
    assert fast.move_time_s == pytest.approx(ipopt.move_time_s, rel=1e-9)
    assert fast.checks["switching_function"]["sign_agreement"] == 1.0


def test_stats_name_the_solvers_that_ran():
    # the fast path runs no NLP: its stats say HiGHS (the structure LP) and Newton, not IPOPT
    prob = _problem("ascent_clamp")
    fast = solve(prob.plant, prob.move, robust=1)
    assert _fast(fast) and fast.stats["solver"] == "highs, newton"
    assert {s["solver"] for s in fast.stats["stages"]} == {"highs", "newton"}
    ipopt = solve(prob.plant, prob.move, robust=1, lti_fast=False)
    assert ipopt.stats["solver"] == "ipopt"


def test_switching_function_on_intervals_equals_the_direct_costate_formula():
    """The batched switching function (stacked expm and products over the intervals) against the formula
    itself at every sample: sigma(t) = sum_s B_s^T expm(A_s^T (t_(k+1) - t)) mu_(s,k), one scipy expm per
    sample; two plants (robust order 0 and 1) with random multipliers on uneven intervals. Tolerance 1e-9 of
    max |sigma| (the batched powers accumulate rounding over 12 steps)."""
    from wb_ocp.front_ends.bang_bang.switching import switching_function_on_intervals
    from wb_ocp.ocp.transcription import NLPResult
    from wb_ocp.plants import LinearWireBonder

    rng = np.random.default_rng(3)
    plants = [LinearWireBonder(), LinearWireBonder().robustified(1)]
    tk = np.concatenate([[0.0], np.cumsum(rng.uniform(0.2e-3, 1.5e-3, 6))])
    lam = [rng.normal(size=(6, p.nx)) for p in plants]
    res = NLPResult(np.zeros(6), [], tk, lam, True, "", 0, 0.0)
    samples = 10
    t, sig = switching_function_on_intervals(plants, res, samples)
    n = samples + 2
    want = []
    for k in range(6):
        for tt in np.linspace(tk[k], tk[k + 1], n):
            want.append(sum(float(np.asarray(p.B).ravel() @ expm(p.A.T * (tk[k + 1] - tt)) @ lam[s][k])
                            for s, p in enumerate(plants)))
    want = np.array(want)
    assert t.shape == want.shape
    np.testing.assert_allclose(t, np.concatenate([np.linspace(tk[k], tk[k + 1], n) for k in range(6)]), rtol=0,
                               atol=1e-15)
    np.testing.assert_allclose(sig, want, rtol=0, atol=1e-9 * np.abs(want).max())


@pytest.mark.parametrize("robust", [0, 1, 2])
@pytest.mark.parametrize("name", ["descent_first_bond", "ascent_loop", "descent_second_bond", "ascent_clamp",
                                  "rise_reset"])
def test_resolve_and_warm_start_reach_the_nearby_move_from_the_previous_arcs(name, robust):
    """A previous solution's arcs for the move made 1 deg longer (1 of 6.6 deg on the ascent to clamp),
    stretched by the ratio of the two moves' rigid-body times (``newton.rescaled_durations``; from the
    unstretched arcs Newton needed up to 33 steps and was given up after 8 on 9 of the 15). Source: the cold
    design of that move (LP structure + Newton + Pontryagin's check). Where its arcs have the previous signs,
    ``resolve`` ends on its move time (1e-9); where the structure changed (3 of the 15: more arcs), ``resolve``
    raises. The warm start ends on the cold move time in every case, without an LP (Newton and the switching
    function's repairs from the stretched arcs)."""
    from wb_ocp.design import resolve
    from wb_ocp.errors import SolveError

    prob = _problem(name)
    sol = solve(prob.plant, prob.move, robust=robust)
    near = prob.move.replace(end=prob.move.end + np.sign(prob.move.end - prob.move.start) * np.radians(1.0))
    cold = solve(prob.plant, near, robust=robust)
    assert cold.status == "optimal"
    warm = solve(prob.plant, near, robust=robust, warm_start=sol)
    assert warm.status == "optimal" and warm.move_time_s == pytest.approx(cold.move_time_s, rel=1e-9)
    assert not any("LP" in s["stage"] for s in warm.stats["stages"])
    if list(cold.decision.signs) == list(sol.decision.signs):
        again = resolve(sol, move=near)
        assert again.move_time_s == pytest.approx(cold.move_time_s, rel=1e-9)
    else:
        with pytest.raises(SolveError):
            resolve(sol, move=near)
