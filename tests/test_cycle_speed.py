"""The fast paths of the bond cycle (issue 11): the block-structured sampled NLP, the same-problem warm
start, the on-disk cache of CasADi Functions and the shared evaluation.

Sources of the expected numbers: the sampled NLP is checked against the same NLP written with CasADi
``Opti`` (``sampled._nlp_solve_opti``, the formulation it replaced: its own derivatives of the mapped
graph); the warm start against the cold design of the same cycle in the same test; the cache against
the Function it saved.
"""

from __future__ import annotations

import dataclasses
import os
import shutil
from pathlib import Path

import casadi as ca
import numpy as np
import pytest

import wb_ocp
from wb_ocp.analysis import memo
from wb_ocp.cycle import solve_cycle
from wb_ocp.front_ends.bang_bang import sampled as S
from wb_ocp.io import load_problem
from wb_ocp.ocp import cache
from wb_ocp.ocp.context import make_context
from wb_ocp.ocp.problem import Cycle
from wb_ocp.plants import NonlinearWireBonder

PROBLEMS = Path(__file__).resolve().parents[1] / "problems"
RATE = 5000.0  # Hz: few samples, so the tests stay fast (the bond cycle's 20 kHz is benchmarked)


@pytest.fixture(autouse=True)
def own_cache_dir(tmp_path, monkeypatch):
    """Every test gets an empty on-disk cache of its own (never the user's), compiling off."""
    monkeypatch.setenv(cache.CACHE_DIR_ENV, str(tmp_path / "wb_cache"))
    monkeypatch.delenv(cache.COMPILE_ENV, raising=False)
    yield


@pytest.fixture(scope="module")
def clamp():
    """ascent_clamp on the nonlinear plant with the lag at RATE, designed cold once."""
    prob = load_problem(PROBLEMS / "nonlinear" / "ascent_clamp.toml")
    plant = NonlinearWireBonder(amplifier_lag=True)
    sol = wb_ocp.solve(plant, prob.move, "bang-bang", robust=0, transcription=prob.transcription,
                       drive_rate_hz=RATE)
    return prob, plant, sol


def test_block_nlp_matches_the_opti_formulation(clamp):
    prob, plant, sol = clamp
    ctx = make_context(plant, sol.move, robust=0, transcription=prob.transcription)
    u = np.asarray(sol.decision.samples, float)
    N = u.size
    guess = S.averaged_samples(sol.command, RATE, N)
    ok_a, u_a, X_a, st_a = S._nlp_solve(ctx, N, RATE, guess)
    ok_b, u_b, X_b, st_b = S._nlp_solve_opti(ctx, N, RATE, guess)
    assert ok_a and ok_b
    # the same NLP solved to IPOPT's tol 1e-10: the samples agree far below the torque limit (1.69 Nm)
    np.testing.assert_allclose(u_a, u_b, rtol=0, atol=1e-6)
    np.testing.assert_allclose(X_a[0], X_b[0], rtol=1e-6, atol=1e-9)
    # and the design's own samples (the Gauss-Newton SQP of sequential.py, exactly on the bounds, where IPOPT
    # relaxes them by 1e-8: the two differ by ~1e-7 of the limit)
    np.testing.assert_allclose(u_a, u, rtol=0, atol=1e-6)
    # N and one sample shorter: the design's min-peak LP decided both; an independent IPOPT solve of the
    # min-peak problem (Opti, its own derivatives) finds the same least peaks, within and above the limit
    tries = {t["samples"]: t for t in sol.checks["drive_rate"]["tries"]}
    assert tries[N]["feasible"] and not tries[N - 1]["feasible"]
    for n in (N, N - 1):
        assert tries[n]["method"] == "min-peak SLP"
        peak = _min_peak_opti(ctx, n, S.averaged_samples(sol.command, RATE, n))
        assert tries[n]["peak"] == pytest.approx(peak, rel=1e-7)
    assert tries[N]["peak"] <= 1.0 < tries[N - 1]["peak"]


def test_min_peak_off_decides_by_ipopt_with_the_same_answer(clamp):
    """``min_peak=False``: IPOPT's NLP per N (the search before the min-peak LP) finds the same N, certified,
    and the same samples up to IPOPT's bound relaxation (1e-8 on each saturated sample, scaled by the end
    map's conditioning: at most 5e-6 Nm over the 30 nonlinear thesis designs of benchmarks/results/min_peak.md)."""
    prob, plant, sol = clamp
    ref = wb_ocp.solve(plant, prob.move, "bang-bang", robust=0, transcription=prob.transcription,
                       drive_rate_hz=RATE, min_peak=False)
    dr, dr_ref = sol.checks["drive_rate"], ref.checks["drive_rate"]
    assert dr_ref["samples"] == dr["samples"] and dr_ref["certified"] and dr["certified"]
    assert not any(t.get("method") == "min-peak SLP" for t in dr_ref["tries"])
    assert "IPOPT found no feasible point" in dr_ref["minimum"] and "least peak" in dr["minimum"]
    np.testing.assert_allclose(sol.decision.samples, ref.decision.samples, rtol=0, atol=1e-5)
    with pytest.raises(wb_ocp.errors.ProblemError, match="front_end.min_peak"):
        wb_ocp.solve(plant, prob.move, "bang-bang", drive_rate_hz=RATE, min_peak="yes")


def test_min_peak_or_smoothing_not_converged_falls_back_to_ipopt(clamp, monkeypatch):
    """Where the min-peak LP does not converge IPOPT decides that N, and where the smoothing SQP does not,
    IPOPT smooths from the min-peak point: the same N and samples as the design (to 1e-6 Nm, as above)."""
    from wb_ocp.front_ends.bang_bang import sequential

    prob, plant, sol = clamp
    kw = dict(robust=0, transcription=prob.transcription, drive_rate_hz=RATE)
    real = sequential.smoothest
    monkeypatch.setattr(sequential, "min_peak", lambda ctx, N, rate, v, *a: sequential.SequentialResult(
        2.0, np.asarray(v), 1.0, 40, False, "iteration limit"))
    by_ipopt = wb_ocp.solve(plant, prob.move, "bang-bang", **kw)
    dr = by_ipopt.checks["drive_rate"]
    assert dr["samples"] == sol.checks["drive_rate"]["samples"] and dr["certified"]
    assert all(t["min_peak_not_converged"] == "iteration limit" and "max_iter" in t for t in dr["tries"])
    np.testing.assert_allclose(by_ipopt.decision.samples, sol.decision.samples, rtol=0, atol=1e-6)
    monkeypatch.undo()
    monkeypatch.setattr(sequential, "smoothest", lambda *a: dataclasses.replace(real(*a), converged=False,
                                                                                reason="iteration limit"))
    smoothed = wb_ocp.solve(plant, prob.move, "bang-bang", **kw)
    sm = smoothed.checks["drive_rate"]["smoothing"]
    assert sm["fallback"] == "IPOPT" and sm["fallback_status"] in S.NLP_SUCCESS
    np.testing.assert_allclose(smoothed.decision.samples, sol.decision.samples, rtol=0, atol=1e-6)


def _min_peak_opti(ctx, N, guess):
    """min t s.t. |v_k| <= t, RK4 continuity (the plant's sample step), rest at both ends: IPOPT on Opti."""
    h = 1.0 / RATE
    p, x0, xe = ctx.scenarios[0], ctx.x_start[0], ctx.x_end[0]
    F = p.discretize("zoh", S._substeps(RATE), h)
    Xg = S._propagate(S._sample_chain(p, S._substeps(RATE), h), x0, guess, h)  # the guess and the scales
    s = S.state_scales(Xg, xe)
    opti = ca.Opti()
    V, t = opti.variable(1, N), opti.variable()
    Xs = opti.variable(p.nx, N + 1)
    X = ca.diag(ca.DM(s)) @ Xs
    U = ctx.limit * V
    opti.minimize(t)
    opti.subject_to(((F.map(N)(X[:, :-1], U, U, h) - X[:, 1:]) / ca.repmat(ca.DM(s), 1, N)) == 0)
    opti.subject_to(Xs[:, 0] == x0 / s)
    opti.subject_to(Xs[:, N] == xe / s)
    opti.subject_to(opti.bounded(-t, V, t))
    opti.set_initial(V, guess[None] / ctx.limit)
    opti.set_initial(Xs, (Xg / s).T)
    opti.set_initial(t, float(np.abs(guess).max() / ctx.limit))
    opti.solver("ipopt", {"print_time": False}, {"print_level": 0, "tol": 1e-12, "sb": "yes"})
    return float(opti.solve().value(t))


def test_same_problem_warm_start_reproduces_the_cold_design(clamp):
    prob, plant, sol = clamp
    warm = wb_ocp.solve(plant, prob.move, "bang-bang", robust=0, transcription=prob.transcription,
                        drive_rate_hz=RATE, warm_start=sol)
    dr = warm.checks["drive_rate"]
    assert warm.status == "optimal" and dr["certified"] and dr["verified"]
    assert warm.move_time_s == sol.move_time_s  # the same sample count, exactly
    np.testing.assert_allclose(warm.decision.samples, sol.decision.samples, rtol=0, atol=1e-7)
    # one NLP solve (at N, from its own samples), the N-1 probe taken over from the cold design's record
    nlp_tries = [t for t in dr["tries"] if not t.get("carried")]
    assert [t["samples"] for t in nlp_tries] == [len(sol.decision.samples)]
    # its own samples meet the NLP's constraints (IPOPT's clipped optimum, ~1e-8 scaled): kept, no IPOPT
    assert nlp_tries[0]["return_status"] == "feasible_start" and nlp_tries[0]["iterations"] == 0
    assert nlp_tries[0]["start_violation"] <= S.WARM_ACCEPT_TOL
    assert list(warm.decision.samples) == list(sol.decision.samples)
    carried = [t for t in dr["tries"] if t.get("carried")]
    cold_probe = [t for t in sol.checks["drive_rate"]["tries"] if t["samples"] == len(sol.decision.samples) - 1]
    assert len(carried) == 1 and carried[0]["return_status"] == cold_probe[0]["return_status"]
    assert "taken over" in dr["minimum"]
    # another move is not the same problem: nothing is taken over
    other = prob.move.replace(end=prob.move.end * 0.99)
    assert S._carried_probes(None, 10) == {}
    seed = wb_ocp.front_ends.get_front_end("bang-bang").seed(
        make_context(plant, other.replace(drive_rate_hz=RATE), robust=0), sol)
    assert seed["same_problem"] is False


def test_same_problem_warm_start_off_its_constraints_is_solved_by_ipopt(clamp):
    """A same-problem warm start whose samples no longer land (one sample moved by 1 % of the limit: the end
    state then misses by ~1e-3 scaled, far above WARM_ACCEPT_TOL) is not kept: IPOPT solves from it and the
    result lands (verified by the DOP853 re-simulation) at the same sample count."""
    prob, plant, sol = clamp
    ctx = make_context(plant, sol.move.replace(drive_rate_hz=RATE), robust=0, transcription=prob.transcription)
    u = np.array(sol.decision.samples, float)
    u[u.size // 2] -= 0.01 * ctx.limit * np.sign(u[u.size // 2])
    ok, u_new, _, st = S._nlp_solve(ctx, u.size, RATE, u, warm=True)
    assert ok and st["return_status"] != "feasible_start" and st["iterations"] > 0
    np.testing.assert_allclose(u_new, sol.decision.samples, rtol=0, atol=1e-5)  # back on the optimum


def test_warm_cycle_from_its_own_files_reproduces_the_cold_cycle(clamp, tmp_path):
    prob, plant, sol = clamp
    cyc = Cycle.build([sol.move.start, sol.move.end], ["clamp"], 0.1608, sol.move)
    cold = solve_cycle(plant, cyc, robust=0, transcription=prob.transcription, warm_start=[sol])
    cold.save(tmp_path / "out")  # 1_clamp.json: what `wb-ocp cycle --out` writes
    memo.clear()
    h0, m0 = memo.MEMO.hits, memo.MEMO.misses
    warm = solve_cycle(plant, cyc, robust=0, transcription=prob.transcription, warm_start=tmp_path / "out")
    a, b = cold.moves[0], warm.moves[0]
    assert b.move_time_s == pytest.approx(sol.move_time_s, rel=1e-9, abs=0)
    assert b.move_time_s == pytest.approx(a.move_time_s, rel=1e-9, abs=0)
    np.testing.assert_allclose(b.solution.decision.samples, sol.decision.samples, rtol=0, atol=1e-7)
    assert b.solution.status == "optimal" and b.report.residual_vibration_m_s2 <= 10.0
    assert warm.cycle_time_s == pytest.approx(cold.cycle_time_s, rel=1e-9)
    # one simulation for the design's drive-rate check and the cycle's report (same plant, same command)
    assert memo.MEMO.misses - m0 == 1 and memo.MEMO.hits - h0 == 1
    rep, _ = wb_ocp.analysis.evaluate(b.solution.command, plant, target=sol.move.end,
                                      limit=sol.move.vibration_limit, start=sol.move.start)
    assert b.report == rep  # the memo hands back what evaluate computes
    memo.evaluate_memo(b.solution.command, NonlinearWireBonder(), target=sol.move.end)  # another plant
    assert memo.MEMO.misses - m0 == 2


def _square():
    x = ca.SX.sym("x", 2)
    return ca.Function("sq", [x], [ca.vertcat(x[0] ** 2 + ca.sin(x[1]), x[0] * x[1])])


def test_disk_cache_round_trip_and_invalidation(tmp_path, monkeypatch):
    built = []

    def build():
        built.append(1)
        return _square()

    f1 = cache.saved_function("k1", build)
    d = cache.disk_cache_dir()
    assert (d / "k1.casadi").exists() and len(built) == 1
    assert not [p for p in d.iterdir() if p.name.endswith(".tmp")]  # written atomically: no temporary left
    f2 = cache.saved_function("k1", build)  # a later process: loaded, not built
    assert len(built) == 1
    x = np.array([0.3, -1.2])
    np.testing.assert_array_equal(np.array(f2(x)), np.array(f1(x)))
    # a damaged file is rebuilt (and rewritten whole)
    (d / "k1.casadi").write_bytes(b"not a casadi function")
    cache.saved_function("k1", build)
    assert len(built) == 2 and cache.saved_function("k1", build) is not None and len(built) == 2
    # another CasADi or wb_ocp version: another folder, so nothing of the old one is used
    monkeypatch.setattr(cache, "version_tag", lambda: "casadi-0.0.0_wb_ocp-0.0.0")
    assert cache.disk_cache_dir() != d
    cache.saved_function("k1", build)
    assert len(built) == 3
    # disabled: built every time, nothing written
    monkeypatch.setenv(cache.CACHE_DIR_ENV, "off")
    assert cache.disk_cache_dir() is None
    cache.saved_function("k1", build)
    assert len(built) == 4


def test_compiled_function_is_off_by_default_and_equal_when_on(monkeypatch):
    f = _square()
    key = cache.structure_key("test-compiled", os.getpid())
    assert cache._compiled(f, key) is f  # not on disk, compiling not enabled: the Function itself
    if shutil.which("cc") is None:
        pytest.skip("no C compiler")
    monkeypatch.setenv(cache.COMPILE_ENV, "1")
    g = cache._compiled(f, key)
    assert g is not f and g.is_a("External")
    monkeypatch.delenv(cache.COMPILE_ENV)
    h = cache._compiled(f, key)  # a later process: the library on disk is used without compiling
    assert h.is_a("External")
    for x in (np.array([0.3, -1.2]), np.array([2.0, 0.5])):
        np.testing.assert_allclose(np.array(h(x)), np.array(f(x)), rtol=1e-15, atol=0)
    # an eager caller (a small Function: the arc Newton's RK4 step) compiles unless WB_OCP_COMPILE=0
    key2 = cache.structure_key("test-compiled-eager", os.getpid())
    monkeypatch.setenv(cache.COMPILE_ENV, "0")
    assert cache._compiled(f, key2, eager=True) is f
    monkeypatch.delenv(cache.COMPILE_ENV)
    assert cache._compiled(f, key2) is f and cache._compiled(f, key2, eager=True).is_a("External")


def test_auto_workers_uses_a_pool_only_when_it_pays():
    from wb_ocp.parallel import POOL_PAYBACK, POOL_STARTUP_S, auto_workers

    # five 5 s moves on 2 idle cores: 25 s serial, 15 s on the longer worker: 10 s saved > 2 x 2.5 s start-up
    assert 5 * 5.0 - 3 * 5.0 >= POOL_PAYBACK * POOL_STARTUP_S
    assert auto_workers(5, 5.0, cores=2) == 2
    assert auto_workers(5, 0.05, cores=2) == 1  # LTI moves: milliseconds, the start-up never pays
    assert auto_workers(5, 5.0, cores=1) == 1  # no idle core
    assert auto_workers(1, 60.0, cores=4) == 1  # one job
    assert auto_workers(3, 5.0, cores=8) == 3  # no more workers than jobs


def test_disk_cache_concurrent_writers_leave_one_whole_file():
    from concurrent.futures import ThreadPoolExecutor

    with ThreadPoolExecutor(4) as ex:  # four writers of the same key at once
        fs = list(ex.map(lambda _: cache.saved_function("shared", _square), range(4)))
    d = cache.disk_cache_dir()
    assert [p.name for p in d.iterdir()] == ["shared.casadi"]  # one file, no temporary left
    g = ca.Function.load(str(d / "shared.casadi"))
    x = np.array([0.7, 0.1])
    for f in fs:
        np.testing.assert_array_equal(np.array(f(x)), np.array(g(x)))


def test_compiling_by_default_respects_the_users_setting(monkeypatch):
    # the demo compiles unless the user said otherwise (either way), and leaves the environment as it was
    assert not cache.compile_enabled()  # the fixture removed it
    with cache.compiling_by_default():
        assert cache.compile_enabled() and os.environ[cache.COMPILE_ENV] == "1"
    assert cache.COMPILE_ENV not in os.environ
    monkeypatch.setenv(cache.COMPILE_ENV, "0")
    with cache.compiling_by_default():
        assert not cache.compile_enabled()
    assert os.environ[cache.COMPILE_ENV] == "0"
