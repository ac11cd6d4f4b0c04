"""The nonlinear switching-function check (issue 11): sigma = (df/du)^T lambda from the continuity multipliers
through the transcription's own RK4 steps flags a wrong arc structure and passes the optimum; the Newton
refinement of the arcs (wb_ocp.front_ends.bang_bang.arc_newton) reaches the IPOPT stage's optimum."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from wb_ocp.command import Command
from wb_ocp.front_ends.bang_bang import BangBang
from wb_ocp.front_ends.bang_bang.arc_newton import solve_arcs_newton
from wb_ocp.front_ends.bang_bang.switching import (
    insert_missing_arcs,
    nonlinear_switching_on_intervals,
    switching_function_check,
)
from wb_ocp.ocp.context import make_context
from wb_ocp.ocp.problem import Move
from wb_ocp.plants import NonlinearWireBonder

# descent to first bond on the nonlinear plant (SPEC 4.2: 30.3 -> 0 deg), robust order 0
MOVE = Move(math.radians(30.3), 0.0)
# Source: the problem file's documented optimum, wb_ocp.ocp.transcription.MultipleShooting notes
# (7.55502 ms nominal), found by the grid stage; arcs rounded to seed the refinement
SIGNS = [-1, 1, -1, 1]
SEED = np.array([3.58e-3, 0.22e-3, 0.53e-3, 3.22e-3])


@pytest.fixture(scope="module")
def optimum():
    ctx = make_context(NonlinearWireBonder(), MOVE)
    fe = BangBang()
    res, tr = _ipopt_arcs(fe, ctx, SIGNS, SEED)
    return ctx, res, tr


def _ipopt_arcs(fe, ctx, signs, d):
    """The IPOPT stage alone (Newton off): the reference the Newton refinement must reproduce."""
    import wb_ocp.front_ends.bang_bang as bb

    saved = bb.newton_applies
    bb.newton_applies = lambda ctx: False
    try:
        return fe._solve_arcs(ctx, signs, d)
    finally:
        bb.newton_applies = saved


def _check(ctx, res, tr, signs):
    u = np.repeat(np.asarray(signs, float) * ctx.limit, tr.m)
    sigma = nonlinear_switching_on_intervals(ctx.scenarios, res, u, tr.tr.substeps)
    cmd = Command(np.concatenate([[0.0], np.cumsum(res.p)]), np.asarray(signs, float) * ctx.limit, "zoh", 0.0, 0.0)
    return switching_function_check(ctx.scenarios, res, cmd, tr.m, sigma=sigma), sigma


def test_check_passes_the_optimum(optimum) -> None:
    ctx, res, tr = optimum
    assert res.p.sum() == pytest.approx(7.55502e-3, rel=1e-6)
    chk, _ = _check(ctx, res, tr, SIGNS)
    # an extremal: u = Tm sign(sigma) inside every arc, sigma ~ 0 at the switches (discrete: within 1e-3 of max)
    assert chk["sign_agreement"] == 1.0
    assert chk["sigma_at_switches"] < 1e-3
    assert chk["switches"] == 3


def test_check_flags_a_wrong_arc_structure() -> None:
    # the case: the robust (r = 1) descent seeded with the linear model's arcs at the move's
    # averaged inertia (6 arcs; durations of wb_ocp.solve(plant.linear_model(...), robust=1), ms, rounded)
    # refines to a stationary point of the 6-arc structure at 8.41 ms, while the optimum has 8 arcs,
    # 7.80100 ms (Source: MultipleShooting notes, wb_ocp.ocp.transcription). Its durations are stationary,
    # so only Pontryagin's sign condition can tell: the check must flag it and the repair add arcs.
    ctx = make_context(NonlinearWireBonder(), MOVE, robust=1)
    signs = [-1, 1, -1, 1, -1, 1]
    d0 = np.array([2.9417, 1.0462, 1.2997, 1.2517, 0.2118, 1.6892]) * 1e-3
    tr = ctx.transcription
    res, sigma, _ = solve_arcs_newton(ctx.plant, signs, d0, ctx.x_start[0], ctx.x_end[0], ctx.limit,
                                      tr.nodes_per_segment, tr.substeps, position_range=ctx.plant.position_range())
    assert res.p.sum() > 7.80100e-3 * 1.05  # a longer extremal of the wrong structure
    cmd = Command(np.concatenate([[0.0], np.cumsum(res.p)]), np.asarray(signs, float) * ctx.limit, "zoh", 0.0, 0.0)
    chk = switching_function_check(ctx.scenarios, res, cmd, tr.nodes_per_segment, sigma=sigma)
    assert chk["sign_agreement"] < 0.9
    new = insert_missing_arcs(ctx.scenarios, res, signs, res.p, sigma=sigma)
    assert new is not None and len(new[0]) > len(signs)


def test_repair_inserts_the_missing_arc(optimum) -> None:
    ctx, res, tr = optimum
    # judged with arcs that merge the optimum's last two into one (+1 throughout), the switching
    # function disagrees inside that arc and the repair inserts an arc of the other sign there
    signs = [-1, 1, -1]
    d = np.array([res.p[0], res.p[1], res.p[2] + res.p[3]])
    u = np.repeat(np.asarray(SIGNS, float) * ctx.limit, tr.m)
    sigma = nonlinear_switching_on_intervals(ctx.scenarios, res, u, tr.tr.substeps)
    flipped = (signs[:2] + [-signs[2]], d)
    new = insert_missing_arcs(ctx.scenarios, res, flipped[0], flipped[1], sigma=sigma)
    assert new is not None and len(new[0]) > 3


def test_newton_reaches_the_ipopt_optimum(optimum) -> None:
    ctx, ref, tr = optimum
    res, sigma, _ = solve_arcs_newton(ctx.plant, SIGNS, SEED, ctx.x_start[0], ctx.x_end[0], ctx.limit,
                                      tr.m, tr.tr.substeps, position_range=ctx.plant.position_range())
    # the same transcription's optimum: IPOPT's tolerance is 1e-10, both solve the same RK4 steps
    np.testing.assert_allclose(res.p, ref.p, rtol=1e-9, atol=1e-15)
    xs = np.abs(ref.x[0]).max(axis=0)
    np.testing.assert_allclose(res.x[0] / xs, ref.x[0] / xs, atol=1e-9)
    # the multipliers and the switching function agree with IPOPT's (an independent computation: NLP duals)
    lam_scale = np.abs(ref.lam_dyn[0]).max(axis=0)
    np.testing.assert_allclose(res.lam_dyn[0] / lam_scale, ref.lam_dyn[0] / lam_scale, atol=1e-6)
    _, s_ref = _check(ctx, ref, tr, SIGNS)
    assert np.abs(sigma[1] - s_ref[1]).max() < 1e-6 * np.abs(s_ref[1]).max()


def test_resolve_of_a_nearby_move_is_that_moves_optimum(optimum) -> None:
    import wb_ocp

    ctx, ref, tr = optimum
    plant = NonlinearWireBonder()
    sol = wb_ocp.solve(plant, MOVE, "bang-bang")
    near_move = MOVE.replace(end=math.radians(-0.5))
    near = wb_ocp.resolve(sol, plant, near_move)
    assert near.status == "newton"
    assert near.checks["switching_function"]["sign_agreement"] == 1.0
    # independent: IPOPT on the same transcription's arcs of the nearby move, from the old arcs
    nctx = make_context(plant, near_move)
    res, _ = _ipopt_arcs(BangBang(), nctx, SIGNS, np.asarray(sol.decision["durations_s"]))
    assert near.move_time_s == pytest.approx(float(res.p.sum()), rel=1e-9)
    assert near.move_time_s > sol.move_time_s  # half a degree further


@pytest.mark.parametrize("robust,lag", [(1, False), (2, True)])
def test_linear_model_seed_reaches_the_grid_stage_extremal(robust, lag) -> None:
    # The arcs of the linear model (robust copies and amplifier lag included) seed the nonlinear design; they
    # are kept only if the switching function certifies them. Source: the grid stage (linear_seed=False), an
    # independent route to the structure; the two must end on the same extremal (7.800997 ms at r = 1,
    # 8.705145 ms at r = 2 with the lag; benchmarks/results/linear_seed.md), the seeded one without IPOPT.
    from wb_ocp import solve

    plant = NonlinearWireBonder(amplifier_lag=lag)
    seeded = solve(plant, MOVE, robust=robust)
    grid = solve(plant, MOVE, robust=robust, linear_seed=False)
    assert seeded.stats["stages"][0]["stage"] == "linear-model seed"
    assert not any("grid" in st["stage"] for st in seeded.stats["stages"])
    assert grid.stats["stages"][0]["stage"] == "bang-bang grid"
    assert seeded.status == grid.status == "optimal"
    assert seeded.checks["switching_function"]["sign_agreement"] == 1.0
    assert seeded.move_time_s == pytest.approx(grid.move_time_s, rel=1e-9)
    assert list(seeded.decision.signs) == list(grid.decision.signs)


def test_a_seeded_extremal_whose_repair_finds_no_shorter_arcs_is_kept_as_the_grid_stage_would() -> None:
    # The descent to second bond at r = 1 (problems/nonlinear/descent_second_bond.toml): the seeded arcs refine to
    # 8 arcs whose switching function agrees with u on 99.78 % of the samples; the arc it asks for shrinks away
    # again, or (rounding decides: another BLAS, the compiled RK4 step) the disagreement is too close to a switch to
    # place one. That is above EXTREMAL_AGREEMENT, the IPOPT stages' rule for "optimal", so the seeded extremal is
    # kept without the grid stage. Source: the grid stage (linear_seed=False), which ends on the same arcs with the
    # same agreement (benchmarks/results/linear_seed.md: 5.713918 ms, 0.9978, "optimal"): move time to 1e-9
    from wb_ocp import solve
    from wb_ocp.front_ends.bang_bang import EXTREMAL_AGREEMENT
    from wb_ocp.io import load_problem

    prob = load_problem(Path(__file__).resolve().parents[1] / "problems" / "nonlinear" / "descent_second_bond.toml")
    plant = NonlinearWireBonder()
    seeded = solve(plant, prob.move, robust=1, transcription=prob.transcription)
    grid = solve(plant, prob.move, robust=1, transcription=prob.transcription, linear_seed=False)
    assert not any("grid" in st["stage"] for st in seeded.stats["stages"])
    assert "structure_repair" in seeded.checks
    assert any("grid" in st["stage"] for st in grid.stats["stages"])
    agreement = seeded.checks["switching_function"]["sign_agreement"]
    assert EXTREMAL_AGREEMENT <= agreement < 1.0
    assert agreement == pytest.approx(grid.checks["switching_function"]["sign_agreement"], abs=1e-3)
    assert seeded.status == grid.status == "optimal"
    assert seeded.move_time_s == pytest.approx(grid.move_time_s, rel=1e-9)
    assert seeded.move_time_s == pytest.approx(5.713918e-3, rel=1e-6)


def test_the_grid_stage_after_a_failed_seed_starts_from_its_arcs_and_ends_where_the_grid_alone_does() -> None:
    # A descent 26.93 -> 13.18 deg at r = 1 on the slider crank (one of bench_arc_newton's seeded random moves): the
    # seeded arcs end on a non-extremal (sign agreement 0.91), so the grid stage runs, from their command averaged
    # on the grid (SEED_GUESS_STRETCH): 16 IPOPT iterations where the rigid-body guess took 47 (measured). Source:
    # the grid stage alone (linear_seed=False, from the rigid-body guess): the same status and move time to 1e-9
    from wb_ocp import solve
    from wb_ocp.io import load_problem

    tr = load_problem(Path(__file__).resolve().parents[1] / "problems" / "nonlinear" / "descent_first_bond.toml"
                      ).transcription
    move = Move(math.radians(26.93), math.radians(13.18), torque_limit=1.6949, vibration_limit=10.0)
    seeded = solve(NonlinearWireBonder(), move, robust=1, transcription=tr)
    alone = solve(NonlinearWireBonder(), move, robust=1, transcription=tr, linear_seed=False)

    def grid_iterations(sol):
        its = [st["iterations"] for st in sol.stats["stages"] if st["stage"] == "bang-bang grid"]
        assert len(its) == 1
        return its[0]

    assert seeded.stats["stages"][0]["stage"] == "linear-model seed"
    assert seeded.status == alone.status
    assert seeded.move_time_s == pytest.approx(alone.move_time_s, rel=1e-9)
    assert grid_iterations(seeded) < grid_iterations(alone)


@pytest.mark.parametrize("hessian", ["nearby", "wrong"])
def test_a_seeded_lagrangian_hessian_reaches_the_same_kkt_point(hessian) -> None:
    # robust order 1: 8 arcs, 6 end conditions, so Newton runs on the KKT conditions and needs the Hessian of
    # nu^T x_N. A nearby move's converged Hessian (the move ending 0.5 deg lower) saves the chains of its
    # differences; a wrong one (a negative multiple of the identity: not positive definite on the null space of
    # J, so it is not used) must still end at the same point. Source: the same KKT point from the difference
    # Hessian (cold), which matches IPOPT's (test_newton_reaches_the_ipopt_optimum at r = 0; the transcription
    # notes give 7.80100 ms)
    ctx = make_context(NonlinearWireBonder(), MOVE, robust=1)
    near = make_context(NonlinearWireBonder(), MOVE.replace(end=math.radians(-0.5)), robust=1)
    tr = ctx.transcription
    signs = [-1, 1, -1, 1, -1, 1, -1, 1]
    cold_d = np.array([3.24, 0.14, 0.55, 0.22, 0.34, 3.04, 0.10, 0.16]) * 1e-3  # the optimum's arcs, rounded

    def run(c, d, h0=None):
        return solve_arcs_newton(c.plant, signs, d, c.x_start[0], c.x_end[0], c.limit, tr.nodes_per_segment,
                                 tr.substeps, position_range=c.plant.position_range(), hessian0=h0)

    ref, _, h_ref = run(ctx, cold_d)
    assert ref.p.sum() == pytest.approx(7.80100e-3, rel=1e-5) and h_ref.shape == (8, 8)
    nres, _, h_near = run(near, cold_d)
    h0 = h_near if hessian == "nearby" else -1e3 * np.abs(h_near).max() * np.eye(8)
    res, _, h = run(ctx, nres.p, h0)
    np.testing.assert_allclose(res.p, ref.p, rtol=1e-9, atol=1e-15)
    assert np.all(np.isfinite(h))


def _rise_reset_design(monkeypatch) -> Any:
    """``design()``: the lagged rise to reset at robust order 2 (problems/nonlinear/rise_reset.toml) by the linear
    seed and the arc Newton, returning ``(result, solve log, arcs of every chain)``."""
    import wb_ocp.front_ends.bang_bang.arc_newton as an
    from wb_ocp.io import load_problem

    prob = load_problem(Path(__file__).resolve().parents[1] / "problems" / "nonlinear" / "rise_reset.toml")
    chains = []
    end = an.ArcChain.end

    def counted(self, d, x0):
        chains.append(len(d))
        return end(self, d, x0)

    monkeypatch.setattr(an.ArcChain, "end", counted)

    def design():
        chains.clear()
        ctx = make_context(NonlinearWireBonder(amplifier_lag=True), prob.move, robust=2,
                           transcription=prob.transcription)
        out = BangBang()._design_continuous(ctx, as_seed=True)
        return out, ctx.solve_log, list(chains)

    return design


@pytest.mark.parametrize("rule", ["VANISHING_ARC", "SLIVER_ARC"])
def test_a_vanishing_arc_is_dropped_early_with_the_same_optimum(monkeypatch, rule) -> None:
    # the lagged rise to reset at robust order 2: of the linear model's 11 arcs two shrink to zero on the slider
    # crank. Newton drops them early (a zero_arc error, logged with its time) by either rule, the other one off:
    # VANISHING_ARC, once they are below that fraction of the move and shrinking; SLIVER_ARC, once a full KKT step
    # takes one of them (~1e-3 of the move) below zero, and the 9 arcs refine to the point that following them to
    # zero (both off: ~4e-9 of the move, then dropped by ZERO_ARC) reaches: the same 9 durations to 1e-9 of the move
    # (measured 4e-14 and 1.3e-13), in fewer arc evaluations (measured VANISHING_ARC 239, SLIVER_ARC 98, instead of
    # 249). Source: that slower path, the code before either early drop.
    import wb_ocp.front_ends.bang_bang.arc_newton as an

    design = _rise_reset_design(monkeypatch)
    monkeypatch.setattr(an, "SLIVER_ARC" if rule == "VANISHING_ARC" else "VANISHING_ARC", 0.0)
    early, log, n_early = design()
    monkeypatch.setattr(an, rule, 0.0)
    late, _, n_late = design()
    dropped = [e for e in log if e["stage"] == "bang-bang arcs (11), Newton"]
    assert len(dropped) == 1 and dropped[0]["return_status"] == "zero_arc" and not dropped[0]["success"]
    assert dropped[0]["solve_time_s"] > 0
    d_early, d_late = (np.asarray(s.decision.durations_s) for s in (early, late))
    assert d_early.size == d_late.size == 9
    np.testing.assert_allclose(d_early, d_late, rtol=0, atol=1e-9 * d_late.sum())
    assert sum(n_early) < sum(n_late)  # the chains' arcs summed


@pytest.mark.parametrize("kind", ["slider crank", "linear"])
def test_rk4_substep_derivatives_equal_casadi_ad_of_the_step(kind) -> None:
    # rk4_substep's A = dx1/dx and b = dx1/dh from Plant.step_tangent (the arc Newton's and the costates'
    # Jacobians: on the slider crank the chain rule through the RK4 stages, on an LTI plant the exact step's
    # d x1 / dh = A x1 + B u); source: CasADi's own AD (ca.jacobian) of Plant.discretize's step at a state off
    # rest, on the robust lagged slider crank and the robust linear plant. x1 is that step itself (the same
    # operations: bitwise); A, b to rounding on the slider crank; on the linear plant b is the exact
    # exponential's derivative, AD that of its truncated series (measured 1.5e-10 relative apart): 1e-9.
    import casadi as ca

    from wb_ocp.front_ends.bang_bang.switching import rk4_substep
    from wb_ocp.plants import LinearWireBonder, from_spec

    base = NonlinearWireBonder(amplifier_lag=True) if kind == "slider crank" else LinearWireBonder(amplifier_lag=True)
    plant = from_spec({**base.spec(), "robust_order": 2})
    x, u, h = ca.SX.sym("x", plant.nx), ca.SX.sym("u"), ca.SX.sym("h")
    x1 = plant.discretize("zoh", 1)(x, u, u, h)
    ref = ca.Function("ref", [x, u, h], [x1, ca.jacobian(x1, x), ca.jacobian(x1, h)])
    args = [plant.rest_state(math.radians(20.0)) + 1e-3 * np.arange(1, plant.nx + 1), 0.9, 1.25e-5]
    got = [np.asarray(v) for v in rk4_substep(plant)(*args)[:3]]
    want = [np.asarray(v) for v in ref(*args)]
    np.testing.assert_array_equal(got[0], want[0])
    tol = 1e-13 if kind == "slider crank" else 1e-9
    for g, w in zip(got[1:], want[1:]):
        np.testing.assert_allclose(g, w, rtol=0, atol=tol * np.abs(w).max())


def test_check_numbers_on_a_known_switching_function() -> None:
    """sigma(t) = cos(pi t / T) on [0, T], one switch at T/2 of a command +1 then -1, sampled with the knots:
    sigma at the switch is cos(pi / 2 +- eps) ~ 0 relative to max |sigma| = 1; the sign agrees everywhere except
    within 2 % of the switch (excluded); a command switched at 0.3 T instead disagrees on (0.3 T, 0.5 T) less the
    excluded margins. Source: the closed form of cos."""
    T = 1e-2
    t = np.concatenate([np.linspace(0.0, T / 2, 101), np.linspace(T / 2, T, 101)])
    sig = np.cos(np.pi * t / T)
    good = Command(np.array([0.0, T / 2, T]), np.array([1.0, -1.0]), "zoh", 0.0, 0.0)
    chk = switching_function_check([], None, good, 1, sigma=(t, sig))
    assert chk["switches"] == 1 and chk["sigma_at_switches"] == pytest.approx(0.0, abs=1e-15)
    assert chk["sign_agreement"] == 1.0
    early = Command(np.array([0.0, 0.3 * T, T]), np.array([1.0, -1.0]), "zoh", 0.0, 0.0)
    t2 = np.sort(np.concatenate([t, [0.3 * T, 0.3 * T]]))  # the knot sampled from both sides
    s2 = np.cos(np.pi * t2 / T)
    chk2 = switching_function_check([], None, early, 1, sigma=(t2, s2))
    assert chk2["sigma_at_switches"] == pytest.approx(np.cos(0.3 * np.pi), rel=1e-12)
    # the samples counted: outside 2 % of the move (and of their arc) around the knots 0, 0.3 T, T
    keep = (np.abs(t2[:, None] - np.array([0.0, 0.3 * T, T])[None]).min(axis=1)
            >= np.minimum(0.02 * T, 0.02 * np.where(t2 < 0.3 * T, 0.3 * T, 0.7 * T)))
    wrong = keep & (t2 > 0.3 * T) & (t2 <= 0.5 * T)  # at T/2 too: cos(pi / 2) rounds to +6e-17
    assert chk2["sign_agreement"] == pytest.approx(1.0 - wrong.sum() / keep.sum(), rel=1e-12)


def test_the_null_space_difference_hessian_gives_the_kkt_step_of_the_full_one() -> None:
    # robust order 1 on the descent: 8 arcs, 6 end conditions, so the KKT step's durations depend on the Hessian
    # H only through H Z (Z the 2-dimensional null space of J: dz = Y a + Z b, J Y a = -r, Z^T H Z b =
    # -Z^T (g + H Y a)). Source: the difference Hessian along all 8 durations at the same point, off the optimum
    # (the rounded arcs of the 7.801 ms optimum): H Z and the step agree to the forward differences' truncation
    # error (measured 6e-6 and 8e-6 relative; 1e-4 asserted; without the cross terms Y^T H Z, 0.6), the steps'
    # multipliers differ (the row-space block is 0 in one), and the null-space one takes 2 chains of 8 arcs (16
    # evaluations) instead of 8 * 9 / 2 = 36 with the memo.
    import wb_ocp.front_ends.bang_bang.arc_newton as an

    ctx = make_context(NonlinearWireBonder(), MOVE, robust=1)
    tr = ctx.transcription
    signs = [-1, 1, -1, 1, -1, 1, -1, 1]
    d = np.array([3.24, 0.14, 0.55, 0.22, 0.34, 3.04, 0.10, 0.16]) * 1e-3
    x0, xe = ctx.x_start[0], ctx.x_end[0]
    chain = an.ArcChain(ctx.plant, signs, ctx.limit, tr.nodes_per_segment, tr.substeps)
    calls = []
    arc = chain.arc
    chain.arc = lambda *a: calls.append(1) or arc(*a)
    t_ref = d.sum()
    x_end0, J_phys, peak = chain.end(d, x0)
    xs = np.maximum(peak, np.maximum(np.abs(x0), np.abs(xe)))

    def jac(z):
        return chain.end(z * t_ref, x0)[1] * t_ref / xs[:, None]

    z = d / t_ref
    J = J_phys * t_ref / xs[:, None]
    r = (x_end0 - xe) / xs
    nu = np.linalg.lstsq(J.T, -np.ones(8), rcond=None)[0]
    G = np.concatenate([1.0 + J.T @ nu, r])
    calls.clear()
    H_null = an.difference_hessian(jac, z, nu, J, null_space=True)
    n_null = len(calls)
    calls.clear()
    H_full = an.difference_hessian(jac, z, nu, J, null_space=False)
    assert (n_null, len(calls)) == (16, 36)
    Z = an._null_space(J)[1]
    assert Z.shape == (8, 2)
    np.testing.assert_allclose(H_null @ Z, H_full @ Z, rtol=0, atol=1e-4 * np.abs(H_full @ Z).max())

    def step(H):
        return np.linalg.solve(np.block([[H, J.T], [J, np.zeros((6, 6))]]), G)[:8]

    s_null, s_full = step(H_null), step(H_full)
    np.testing.assert_allclose(s_null, s_full, rtol=0, atol=1e-4 * np.abs(s_full).max())
    assert an._reduced_positive(H_full, J) and not an._reduced_positive(-H_full, J)


def test_the_arc_memo_reuses_the_arcs_before_a_perturbed_duration_bit_for_bit() -> None:
    # ArcChain._arc remembers arcs by their inputs; the Hessian's differences perturb one duration d_j at a
    # time, so a chain at d + h e_j evaluates only arcs j..K-1 again: K (K + 1) / 2 arc evaluations for the K
    # differences (counting, 36 for K = 8) instead of K^2 (64). Source of the numbers: a fresh chain (no memo)
    # at the same durations, which must agree bit for bit (the same Function on the same inputs).
    import wb_ocp.front_ends.bang_bang.arc_newton as an

    ctx = make_context(NonlinearWireBonder(), MOVE, robust=1)
    tr = ctx.transcription
    signs = [-1, 1, -1, 1, -1, 1, -1, 1]
    d = np.array([3.24, 0.14, 0.55, 0.22, 0.34, 3.04, 0.10, 0.16]) * 1e-3

    def chain():
        return an.ArcChain(ctx.plant, signs, ctx.limit, tr.nodes_per_segment, tr.substeps)

    memo = chain()
    calls = []
    arc = memo.arc
    memo.arc = lambda *a: calls.append(1) or arc(*a)
    memo.end(d, ctx.x_start[0])
    assert len(calls) == 8
    calls.clear()
    for j in range(8):
        dj = d + 1e-7 * np.eye(8)[j] * d.sum()
        got = memo.end(dj, ctx.x_start[0])
        want = chain().end(dj, ctx.x_start[0])
        for g, w in zip(got, want):
            np.testing.assert_array_equal(g, w)
    assert len(calls) == 8 * 9 // 2


def test_the_merit_line_search_takes_fewer_chains_to_the_same_kkt_point(monkeypatch) -> None:
    # the lagged descent to first bond at robust order 2 (problems/nonlinear/descent_first_bond.toml): 13 arcs,
    # 9 end conditions. Accepting a damped step where the l1 merit decreases (arc_newton.MERIT_FACTOR), not only
    # where the KKT residual does: the move ending 0.5 deg lower cold (from the linear seed), then this move warm
    # from it (its converged Hessian seeds Newton) took 29 + 12 chains instead of 44 + 58 when measured (30 in all
    # instead of 66 since the null-space difference Hessian); the points must be the same. Source: the
    # KKT-residual-only line search (MERIT_FACTOR = 0, the code before), whose optimum matches IPOPT's
    # (test_newton_reaches_the_ipopt_optimum): 1e-12 of the move
    import wb_ocp.front_ends.bang_bang.arc_newton as an
    from wb_ocp.design import solve
    from wb_ocp.io import load_problem

    prob = load_problem(Path(__file__).resolve().parents[1] / "problems" / "nonlinear" / "descent_first_bond.toml")
    plant = NonlinearWireBonder(amplifier_lag=True)
    chains = []
    end = an.ArcChain.end
    monkeypatch.setattr(an.ArcChain, "end", lambda self, d, x0: chains.append(1) or end(self, d, x0))

    def near_then_warm():
        chains.clear()
        near = solve(plant, prob.move.replace(end=math.radians(-0.5)), robust=2, transcription=prob.transcription)
        sol = solve(plant, prob.move, robust=2, transcription=prob.transcription, warm_start=near)
        assert sol.status == "optimal" and [s["stage"] for s in sol.stats["stages"]] == [
            f"bang-bang arcs ({len(sol.decision.signs)}), Newton"]
        return np.asarray(near.decision.durations_s), np.asarray(sol.decision.durations_s), len(chains)

    near_m, d_m, n_m = near_then_warm()
    monkeypatch.setattr(an, "MERIT_FACTOR", 0.0)
    near_k, d_k, n_k = near_then_warm()
    assert d_m.size == d_k.size == 13
    np.testing.assert_allclose(near_m, near_k, rtol=0, atol=1e-12 * near_k.sum())
    np.testing.assert_allclose(d_m, d_k, rtol=0, atol=1e-12 * d_k.sum())
    assert n_m < n_k


def test_a_last_step_is_evaluated_by_the_run_with_the_same_result(monkeypatch) -> None:
    # The descent to first bond at robust order 1 (8 arcs, 6 end conditions), warm from the move ending 0.5 deg
    # lower: Newton's last step (shorter than arc_newton.FINAL_STEP of every arc) is evaluated by ArcChain.run,
    # whose data the result needs anyway, instead of by a chain and then that run. Source: the code before
    # (FINAL_STEP = 0: every point by a chain, then one run): the same durations to 1e-12 of the move, the same
    # switching function to 1e-9 of its peak, one chain fewer (measured 7 + 1 run instead of 8 + 1; on another BLAS
    # 8 + 2 runs instead of 9 + 1).
    import wb_ocp.front_ends.bang_bang.arc_newton as an
    from wb_ocp.design import solve
    from wb_ocp.io import load_problem

    prob = load_problem(Path(__file__).resolve().parents[1] / "problems" / "nonlinear" / "descent_first_bond.toml")
    plant = NonlinearWireBonder()
    near = solve(plant, prob.move.replace(end=math.radians(-0.5)), robust=1, transcription=prob.transcription)
    calls = {"end": 0, "run": 0}

    def counting(name: str) -> Any:
        f = getattr(an.ArcChain, name)

        def counted(self, *a):
            calls[name] += 1
            return f(self, *a)

        return counted

    for name in calls:
        monkeypatch.setattr(an.ArcChain, name, counting(name))
    captured = []
    newton = an.solve_arcs_newton

    def solve_and_keep(*a, **k):
        captured.append(newton(*a, **k))
        return captured[-1]

    monkeypatch.setattr(an, "solve_arcs_newton", solve_and_keep)

    def warm():
        calls.update(end=0, run=0)
        captured.clear()
        sol = solve(plant, prob.move, robust=1, transcription=prob.transcription, warm_start=near)
        assert sol.status == "optimal" and len(captured) == 1
        return np.asarray(sol.decision.durations_s), captured[0][1][1], dict(calls)

    d_last, s_last, n_last = warm()
    monkeypatch.setattr(an, "FINAL_STEP", 0.0)
    d_ref, s_ref, n_ref = warm()
    assert d_last.size == 8
    np.testing.assert_allclose(d_last, d_ref, rtol=0, atol=1e-12 * d_ref.sum())
    assert np.abs(s_last - s_ref).max() <= 1e-9 * np.abs(s_ref).max()
    # one chain fewer where the last step's point converges (measured here), else Newton goes on from it: never more
    # arc evaluations in all (whether it converges to END_TOL is rounding: on another BLAS it took one step more)
    assert n_ref["run"] == 1 and n_last["run"] >= 1 and n_last["end"] < n_ref["end"]
    assert n_last["end"] + n_last["run"] <= n_ref["end"] + n_ref["run"]


def test_a_repair_whose_arcs_shrink_away_keeps_the_best_arcs_without_refining_them_again(monkeypatch) -> None:
    # The descent to second bond at robust order 1 (problems/nonlinear/descent_second_bond.toml), cold: the linear
    # seed's 6 arcs refine, the switching function asks for 8, then (8 refined arcs, agreement 0.998) for 10, whose
    # two new arcs Newton drops (zero_arc). Whether it asks for the 10 depends on rounding (another BLAS or the
    # compiled RK4 step find the disagreement too close to a switch), so the test places that repair itself: an arc
    # of the other sign, 1 % of the longest arc, in its middle, where the switching function agrees with u. The
    # merged arcs are the 8 refined before, so they are kept as they are (refining them again took 4 Newton steps
    # back to the same point). Source: IPOPT on those 8 arcs (the same transcription, started at the result with the
    # warm-start options, so that it certifies that KKT point rather than leaving it: cold, its barrier pushed the
    # 13 us arc away and it ended at a longer local optimum, 5.7547 ms): the same point (measured 1.6e-9 of the
    # move, the same move time to 2e-14); and the solve log ends at the dropped repair.
    import wb_ocp.front_ends.bang_bang as bang_bang
    from wb_ocp.design import solve
    from wb_ocp.front_ends.bang_bang import warm_solver_options
    from wb_ocp.io import load_problem

    real, calls = bang_bang.insert_missing_arcs, []

    def repair(plants, res, signs, d, sigma=None):
        calls.append(len(signs))
        if len(calls) < 2:
            return real(plants, res, signs, d, sigma=sigma)
        j = int(np.argmax(d))
        return (list(signs[:j]) + [signs[j], -signs[j], signs[j]] + list(signs[j + 1:]),
                np.r_[d[:j], 0.495 * d[j], 0.01 * d[j], 0.495 * d[j], d[j + 1:]])

    monkeypatch.setattr(bang_bang, "insert_missing_arcs", repair)
    prob = load_problem(Path(__file__).resolve().parents[1] / "problems" / "nonlinear" / "descent_second_bond.toml")
    plant = NonlinearWireBonder()
    sol = solve(plant, prob.move, robust=1, transcription=prob.transcription)
    stages = [(s["stage"], s["return_status"]) for s in sol.stats["stages"]]
    assert stages[1:] == [("bang-bang arcs (6), Newton", "Solve_Succeeded"),
                          ("bang-bang arcs (8), Newton", "Solve_Succeeded"),
                          ("bang-bang arcs (10), Newton", "zero_arc")]
    assert calls == [6, 8]
    assert sol.status == "optimal" and "shrank away" in sol.checks["structure_repair"]
    signs, d = list(sol.decision.signs), np.asarray(sol.decision.durations_s)
    ctx = make_context(plant, prob.move, robust=1, transcription=prob.transcription)
    ctx.solver = warm_solver_options(ctx.solver)
    res, _ = _ipopt_arcs(BangBang(), ctx, signs, d)
    assert len(signs) == 8 and res.success
    np.testing.assert_allclose(d, res.p, rtol=0, atol=1e-8 * res.p.sum())
    assert sol.move_time_s == pytest.approx(float(res.p.sum()), rel=1e-12)


def test_an_update_that_would_make_the_reduced_hessian_indefinite_is_skipped() -> None:
    # The descent to first bond at r = 1 with 6 shooting nodes per arc (problems/nonlinear/descent_first_bond.toml,
    # nodes_per_segment = 6): with every rank-one update taken, one made the Hessian indefinite on the null space of
    # J, Newton wandered, dropped a needed arc and the design ended in the grid stage (0.65 s); with such updates
    # skipped (arc_newton.SKIP_INDEFINITE) the seeded arcs refine to the optimum by Newton alone. Source: the grid
    # stage (linear_seed=False), an independent route: the same extremal, move time to 1e-9, the same arcs.
    import dataclasses

    from wb_ocp import solve
    from wb_ocp.io import load_problem

    prob = load_problem(Path(__file__).resolve().parents[1] / "problems" / "nonlinear" / "descent_first_bond.toml")
    tr = dataclasses.replace(prob.transcription, nodes_per_segment=6)
    plant = NonlinearWireBonder()
    seeded = solve(plant, prob.move, robust=1, transcription=tr)
    grid = solve(plant, prob.move, robust=1, transcription=tr, linear_seed=False)
    assert [st["stage"] for st in seeded.stats["stages"]] == ["linear-model seed", "bang-bang arcs (8), Newton"]
    assert grid.stats["stages"][0]["stage"] == "bang-bang grid"
    assert seeded.status == grid.status == "optimal"
    assert seeded.move_time_s == pytest.approx(grid.move_time_s, rel=1e-9)
    assert list(seeded.decision.signs) == list(grid.decision.signs)
