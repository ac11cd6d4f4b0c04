"""Robust over a parameter box (issue 13, SPEC 9): the Box spec, the worst-residual search, the exchange.

The designs are on the linear model (thesis descent to first bond, 0.5288 rad at 1.08 J, SPEC 4.1) at a
20 kHz drive rate (each sampled design is an LP, fast and certain), box omega +-5 %, J +-10 %, b +-10 %,
budget 10 m/s^2 (the limit). Every residual that judges a design is re-simulated by
:func:`wb_ocp.analysis.evaluate` (scipy DOP853), not by the LP's exact discretisation that designed it,
nor by the modal propagation that searched the box.
"""

from __future__ import annotations

import itertools
from pathlib import Path

import numpy as np
import pytest

import wb_ocp
from wb_ocp import Box, LinearWireBonder, Move, ProblemError, SolveError, loads_problem
from wb_ocp.analysis import evaluate
from wb_ocp.analysis.worst_case import box_residuals, worst_in_box

PLANT = LinearWireBonder(inertia_factor=1.08)
MOVE = Move(0.5288, 0.0)  # SPEC 4.1: descent to first bond
RATE = 20000.0
BOX = Box(omega_scale=(0.95, 1.05), inertia_scale=(0.9, 1.1), damping_scale=(0.9, 1.1))
LIMIT = MOVE.vibration_limit
#: The check grid of the issue: 9 omegas x 3 inertias x 3 dampings over the box. The design's own search
#: grid has 7 omegas, so the 7 interior omegas here (all but the edges) are points it never evaluated.
CHECK_GRID = [dict(omega_scale=w, inertia_scale=j, damping_scale=b) for w, j, b in itertools.product(
    np.linspace(0.95, 1.05, 9), (0.9, 1.0, 1.1), (0.9, 1.1, 1.0))]


def grid_residuals(sol) -> np.ndarray:
    """Residual of ``sol`` on every CHECK_GRID plant, simulated by scipy (3 mode periods after the move:
    the free response of the damped mode is largest right after it; the window is 3 ms)."""
    return np.array([evaluate(sol, PLANT.scaled(**p), after_s=3e-3)[0].residual_vibration_m_s2 for p in CHECK_GRID])


@pytest.fixture(scope="module")
def box_design():
    return wb_ocp.solve(PLANT, MOVE, "bang-bang", robustness=BOX, drive_rate_hz=RATE)


def test_box_design_within_budget_on_an_unseen_grid(box_design):
    sol = box_design
    info = sol.checks["box"]
    assert sol.status == "optimal" and info["converged"]
    assert info["budget_m_s2"] == LIMIT  # default: the move's vibration_limit
    res = grid_residuals(sol)
    # every point of the 9 x 3 x 3 grid within the budget (scipy vs the search's modal propagation: 1e-3)
    assert res.max() <= LIMIT * (1 + 1e-3), (res.max(), CHECK_GRID[int(res.argmax())])
    # and the search's worst is what scipy measures there
    rep, _ = evaluate(sol, PLANT.scaled(**info["worst_point"]), after_s=3e-3)
    assert rep.residual_vibration_m_s2 == pytest.approx(info["worst_residual_m_s2"], rel=1e-3)
    # the design lands the nominal plant at the target (SPEC 6: rest, |u| <= Tm)
    nominal, _ = evaluate(sol, PLANT)
    assert abs(nominal.end_position_error) <= 1e-6 * MOVE.amplitude
    assert sol.peak_torque_Nm <= MOVE.torque_limit * (1 + 1e-12)
    # reported: scenarios used (nominal first), exchanges, worst point and residual
    # the nominal plant, the omega edges, then at most BOX.points_per_exchange points per exchange
    assert info["n_scenarios"] == len(info["scenarios"]) and info["scenarios"][0] == {}
    assert 3 < info["n_scenarios"] <= 3 + BOX.points_per_exchange * info["exchanges"]
    assert len(info["history"]) == info["exchanges"] + 1
    assert sol.stats["box"]["exchanges"] == info["exchanges"] >= 1
    assert set(info["worst_point"]) == {"omega_scale", "inertia_scale", "damping_scale"}


def test_scenario_list_design_at_the_same_time_exceeds_the_budget_in_the_box(box_design):
    # the exchange's own start: the omega edges as a scenario list, designed to the same scenario budget
    first = box_design.checks["box"]["history"][0]
    scen = [{"omega_scale": 0.95}, {"omega_scale": 1.05}]
    # seeded by the box design (the LP search for the fewest samples is certain whatever the seed; a cold
    # continuous seed of three scenarios hits IPOPT's iteration limit)
    sol = wb_ocp.solve(PLANT, MOVE.replace(vibration_budget=first["design_budget_m_s2"]), "bang-bang",
                       scenarios=scen, drive_rate_hz=RATE, warm_start=box_design)
    assert sol.status == "optimal" and sol.checks["drive_rate"]["certified"]
    assert sol.move_time_s == pytest.approx(box_design.move_time_s, abs=0.5 / RATE)  # the same sample count
    res = grid_residuals(sol)
    # within the budget at its scenarios (omega edges, J and b nominal) ...
    for i, p in enumerate(CHECK_GRID):
        if p["inertia_scale"] == 1.0 and p["damping_scale"] == 1.0 and p["omega_scale"] in (0.95, 1.05):
            assert res[i] <= first["design_budget_m_s2"] * (1 + 1e-3)
    # ... but not over the box (measured 12.7 m/s^2 at omega x1.05, J x0.9, b x1.1): the reason for the exchange
    assert res.max() > LIMIT * 1.1


def test_worst_case_search_matches_scipy_and_beats_its_grid(box_design):
    sol = box_design
    pts = [dict(omega_scale=0.97, inertia_scale=0.93, damping_scale=1.04), dict(omega_scale=1.05)]
    fast = box_residuals(sol, PLANT, pts)
    slow = [evaluate(sol, PLANT.scaled(**p), after_s=3e-3)[0].residual_vibration_m_s2 for p in pts]
    np.testing.assert_allclose(fast, slow, rtol=1e-3)  # modal propagation vs DOP853
    wc = worst_in_box(sol, PLANT, BOX)
    assert wc.method == "modal"
    assert wc.residual_m_s2 >= max(r for _, r in wc.grid) == wc.grid_worst_m_s2
    assert all(BOX.axes[k][0] <= v <= BOX.axes[k][1] for k, v in wc.point.items())


def test_exchange_that_does_not_converge_is_a_solve_error_naming_the_worst_point():
    # no exchange allowed: the omega-edge design rings above the budget at a corner (measured 12.7 m/s^2)
    box = Box(omega_scale=(0.95, 1.05), inertia_scale=(0.9, 1.1), damping_scale=(0.9, 1.1), max_exchanges=0)
    with pytest.raises(SolveError, match=r"did not converge in 0 exchanges: worst residual 1\d\.\d+ m/s\^2 > "
                                         r"budget 10 m/s\^2 at omega x[\d.]+, inertia x0\.9, damping x"):
        wb_ocp.solve(PLANT, MOVE, "bang-bang", robustness=box, drive_rate_hz=RATE)


@pytest.mark.parametrize("kwargs, match", [
    (dict(omega_scale=(0.0, 1.05)), r"robustness\.box\.omega_scale: bound 0 outside the valid range \[0\.5, 2\]"),
    (dict(inertia_scale=(-1, 1.1)), r"robustness\.box\.inertia_scale: bound -1 outside the valid range"),
    (dict(omega_scale=(1.05, 0.95)), r"robustness\.box\.omega_scale: lower bound 1\.05 above the upper bound 0\.95"),
    (dict(damping_scale=(0.9,)), r"robustness\.box\.damping_scale: expected \[lower, upper\]"),
    (dict(), r"robustness\.box: empty box; give at least one of omega_scale"),
    (dict(omega_scale=(1.0, 1.0)), r"robustness\.box: every interval is \[1, 1\]"),
    (dict(omega_scale=(0.95, 1.05), vibration_budget=0.0), r"robustness\.vibration_budget: must be > 0"),
    (dict(omega_scale=(0.95, 1.05), max_exchanges=-1), r"robustness\.max_exchanges: must be an integer in \[0, 50\]"),
])
def test_bad_boxes_name_the_key_and_the_range(kwargs, match):
    with pytest.raises(ProblemError, match=match):
        Box(**kwargs)


TOML = """
[plant]
kind = "wire-bonder-linear"
inertia_factor = 1.08
[move]
start = 0.5288
end = 0.0
unit = "rad"
[robustness]
{robustness}
"""


def test_problem_file_box_and_its_errors():
    prob = loads_problem(TOML.format(robustness='box = { omega_scale = [0.95, 1.05], inertia_scale = [0.9, 1.1] }\n'
                                                'vibration_budget = 8.0'))
    assert prob.robustness == Box(omega_scale=(0.95, 1.05), inertia_scale=(0.9, 1.1), vibration_budget=8.0)
    assert prob.scenarios == ()
    for text, match in [
        ("box = { omega = [0.95, 1.05] }", r"robustness\.box: unknown key 'omega'; valid: omega_scale"),
        ("box = {}", r"robustness\.box: empty box"),
        ("box = { omega_scale = [0.95, 1.05] }\nomega_scale = [0.9]", r"robustness: unknown key 'omega_scale' beside"),
        ("box = { omega_scale = [0.95, 3.0] }", r"robustness\.box\.omega_scale: bound 3 outside the valid range"),
        ("box = [0.95, 1.05]", r"robustness\.box: expected a table"),
    ]:
        with pytest.raises(ProblemError, match=match):
            loads_problem(TOML.format(robustness=text))
    # a box and the shipped cycle file
    cyc = wb_ocp.load_problem(Path(__file__).resolve().parent.parent / "problems" / "bond_cycle_box.toml")
    assert cyc.robustness.axes == {"omega_scale": (0.95, 1.05), "inertia_scale": (0.9, 1.1),
                                   "damping_scale": (0.9, 1.1)}
    assert cyc.robustness.budget_for(cyc.move) == 10.0 and cyc.move.drive_rate_hz == 20000.0


def test_solution_file_keeps_the_box_report(box_design, tmp_path):
    path = wb_ocp.save_solution(box_design, tmp_path / "box.json")
    back = wb_ocp.load_solution(path)
    assert back.checks["box"]["worst_point"] == box_design.checks["box"]["worst_point"]
    assert Box.from_dict(back.problem["box"]) == BOX


def test_nonlinear_search_rk4_matches_scipy():
    # the non-LTI search integrates by fixed-step RK4 in one CasADi call; scipy's DOP853 (simulate) is the
    # independent reference. The rigid-body bang-bang of the descent to first bond (SPEC 4.2: 30.3 -> 0 deg)
    # on the nonlinear plant with the lag: it rings (~10^2 m/s^2) and the crank ends near the target.
    from wb_ocp.baselines.rigid_body import time_from_amplitude

    plant = wb_ocp.NonlinearWireBonder(amplifier_lag=True)
    start = np.radians(30.3)
    rb = plant.rigid_body()
    rigid = time_from_amplitude(start, 1.6949, rb.inertia, rb.damping).command(-1.0)
    cmd = wb_ocp.Command(rigid.knots_s, rigid.values, "zoh", hold_after=plant.hold_input(0.0),
                         hold_before=plant.hold_input(start))
    pts = [dict(omega_scale=1.05, inertia_scale=0.9, damping_scale=1.1), dict(omega_scale=0.96)]
    fast = box_residuals(cmd, plant, pts, start=start)
    slow = box_residuals(cmd, plant, pts, start=start, method="simulate")
    assert slow.min() > 10.0  # a ringing command: the comparison is not of two zeros
    np.testing.assert_allclose(fast, slow, rtol=3e-3)  # 48 RK4 steps per mode period: sampled peak within 0.2 %


@pytest.mark.parametrize("hold", ["zoh", "foh"])
def test_search_step_grid_is_numpys_linspace_per_interval(hold):
    # the box search's RK4 steps over a command (worst_case._move_steps, vectorised and remembered per command):
    # every knot interval of positive length in ceil(length / dt) equal steps. Source: np.linspace over each
    # interval and np.diff, as the search did one interval at a time; bit for bit (the same operations), on
    # seeded random commands with zero-length intervals among their knots.
    import math

    from wb_ocp.analysis.worst_case import _move_steps

    rng = np.random.default_rng(5)
    for _ in range(20):
        K = int(rng.integers(2, 120))
        knots = np.concatenate([[0.0], np.cumsum(rng.choice([0.0, 1.0], K, p=[0.1, 0.9]) * rng.uniform(1e-6, 1e-3, K))])
        vals = rng.uniform(-1.7, 1.7, K + (hold == "foh"))
        cmd = wb_ocp.Command(knots, vals, hold, 0.1, -0.1)
        dt = float(rng.uniform(1e-6, 5e-5))
        H, UA, UB = [], [], []
        for j, (a, b) in enumerate(zip(knots[:-1], knots[1:])):
            if b <= a:
                continue
            t = np.linspace(a, b, max(1, math.ceil((b - a) / dt)) + 1)
            H.append(np.diff(t))
            u = np.full(t.size, vals[j]) if hold == "zoh" else vals[j] + (vals[j + 1] - vals[j]) * (t - a) / (b - a)
            UA.append(u[:-1])
            UB.append(u[1:])
        for got, want in zip(_move_steps(cmd, dt), (H, UA, UB)):
            np.testing.assert_array_equal(got, np.concatenate(want))


# --- the robust-order seed as an upper bound (a box-feasible seed is never lost) --------------------------

#: A budget the robust-order-2 seed meets over the box (its worst there: 12.1 m/s^2, measured), so the seed
#: is itself a box design and bounds the exchange.
SEED_BUDGET = 12.5


def test_a_failing_sub_design_returns_the_seed_within_the_budget_on_an_unseen_grid(monkeypatch):
    import wb_ocp.design as design

    real = design.solve
    calls = []

    def failing(plant, move, front_end="bang-bang", *, scenarios=None, **kw):
        calls.append({"scenarios": scenarios, **kw})
        if scenarios:  # every scenario design of the exchange fails; the robust-order seed does not
            raise SolveError("forced failure of the scenario design", "forced")
        return real(plant, move, front_end, scenarios=scenarios, **kw)

    monkeypatch.setattr(design, "solve", failing)
    box = Box(omega_scale=(0.95, 1.05), inertia_scale=(0.9, 1.1), damping_scale=(0.9, 1.1),
              vibration_budget=SEED_BUDGET)
    sol = real(PLANT, MOVE, "bang-bang", robustness=box, drive_rate_hz=RATE)
    info = sol.checks["box"]
    assert info["result"] == "robust-order seed" and not info["converged"]
    assert "exchange 0" in info["reason"] and "forced failure" in info["reason"]
    assert info["history"] == [] and info["exchanges"] == 0
    # the seed's own design (robust order 2), and the sampled search of the exchange was bounded by it
    assert sol.plant_spec["robust_order"] == 2
    assert info["max_samples"] == len(sol.decision.samples) == round(sol.move_time_s * RATE)
    assert calls[1]["max_samples"] == info["max_samples"]
    assert len(calls) == 2  # the seed, then exchange 0 (seeded by the seed itself: no retry)
    # the independent check: scipy on the 9 x 3 x 3 grid, within the budget the seed was admitted for
    res = grid_residuals(sol)
    assert res.max() <= SEED_BUDGET * (1 + 1e-3), (res.max(), CHECK_GRID[int(res.argmax())])
    assert info["worst_residual_m_s2"] <= SEED_BUDGET and res.max() > LIMIT  # and it is not the default budget
    # no box-feasible seed (the default budget: the seed rings at 12.1 m/s^2): the failure is a SolveError
    with pytest.raises(SolveError, match=r"box design, exchange 0 \(3 scenarios\): forced failure"):
        real(PLANT, MOVE, "bang-bang", robustness=BOX, drive_rate_hz=RATE)


def test_a_converged_exchange_is_never_longer_than_a_box_feasible_seed():
    box = Box(omega_scale=(0.95, 1.05), inertia_scale=(0.9, 1.1), damping_scale=(0.9, 1.1),
              vibration_budget=SEED_BUDGET)
    sol = wb_ocp.solve(PLANT, MOVE, "bang-bang", robustness=box, drive_rate_hz=RATE)
    info = sol.checks["box"]
    seed_samples = info["max_samples"]
    assert seed_samples is not None and "within the budget" in info["seeded_by"]
    assert round(sol.move_time_s * RATE) <= seed_samples
    assert all(round(h["move_time_s"] * RATE) <= seed_samples for h in info["history"])
    assert info["worst_residual_m_s2"] <= SEED_BUDGET
    res = grid_residuals(sol)
    assert res.max() <= SEED_BUDGET * (1 + 1e-3)


def test_sampled_search_stops_at_its_upper_bound():
    from wb_ocp.errors import InfeasibleMoveError
    from wb_ocp.front_ends import get_front_end
    from wb_ocp.front_ends.bang_bang import sampled as S

    tried = []

    def never(n):
        tried.append(n)
        return False

    with pytest.raises(InfeasibleMoveError, match=r"front_end\.max_samples: no sampled command .* in 175\.\.177 "):
        S._search(175, never, S.search_limit(175, 177))
    assert tried == [175, 176, 177]  # up one at a time, never above the bound
    assert S.search_limit(175) == int(S.MAX_EXTRA_FACTOR * 175) + 10  # the default window
    tried.clear()
    assert S._search(180, lambda n: tried.append(n) or n >= 170, 177) == 170  # a start above the bound
    assert max(tried) <= 177
    with pytest.raises(ProblemError, match=r"front_end\.max_samples: must be an integer"):
        get_front_end("bang-bang", max_samples=0)


def test_sub_design_options_bound_the_search_and_keep_the_users():
    from wb_ocp.front_ends import get_front_end
    from wb_ocp.robustness import _sub_design

    # a name: the bound added (the user's smaller one kept, other options untouched)
    assert _sub_design("bang-bang", {"drive_rate_hz": RATE}, 120)[1] == {"drive_rate_hz": RATE, "max_samples": 120}
    assert _sub_design("bang-bang", {"max_samples": 100, "probe_factor": 3}, 120)[1] == \
        {"max_samples": 100, "probe_factor": 3}
    assert _sub_design("bang-bang", {"max_samples": 200}, 120)[1] == {"max_samples": 120}
    assert _sub_design("bang-bang", {}, None)[1] == {}  # no box-feasible seed: no bound
    # an instance: rebuilt with it
    fe, opts = _sub_design(get_front_end("bang-bang", max_samples=200, refine=False), {}, 120)
    assert opts == {} and fe.max_samples == 120 and fe.refine is False
    # a front end without a sampled search: untouched
    assert _sub_design("s-curve", {}, 120) == ("s-curve", {})


def test_a_failed_probe_is_tried_again_from_the_seed_only_when_asked(monkeypatch):
    # the IPOPT probes (sequential=False: the budget end mode's path, and the fallback of the min-peak LP)
    from types import SimpleNamespace

    from wb_ocp.front_ends.bang_bang import sampled as S

    rate, n0 = 1000.0, 10
    seed_cmd = wb_ocp.Command(np.arange(n0 + 1) / rate, np.ones(n0), "zoh", 0.0, 0.0)
    calls = []

    def fake(ctx, N, rate_, guess, max_iter=S.NLP_MAX_ITER, warm=False):
        from_seed = bool(np.allclose(guess, S.averaged_samples(seed_cmd, rate, N)))
        calls.append((N, from_seed, max_iter))
        ok = N >= n0 or (N == n0 - 1 and from_seed and len(calls) > 2)  # N - 1 only from the seed's command
        u = np.full(N, 0.5)  # a feasible N's own samples differ from the seed's
        return ok, u, [np.zeros((N + 1, 2))], {"return_status": "ok" if ok else "Maximum_Iterations_Exceeded",
                                               "iterations": 20}

    monkeypatch.setattr(S, "_nlp_solve", fake)
    ctx = SimpleNamespace(scenarios=[SimpleNamespace(is_lti=False)], solve_log=[], hold_after=0.0, hold_before=0.0)
    res = S._search_nlp(ctx, rate, n0, seed_cmd, None, 12, 3, probe_from_seed=False, sequential=False)
    assert res.samples == n0 and calls == [(10, True, S.NLP_MAX_ITER), (9, False, 60)]  # cap: 3 x 20 iterations
    calls.clear()
    res = S._search_nlp(ctx, rate, n0, seed_cmd, None, 12, 3, probe_from_seed=True, sequential=False)
    assert res.samples == n0 - 1
    assert calls[:3] == [(10, True, S.NLP_MAX_ITER), (9, False, 60), (9, True, 60)]
    probe = [t for t in res.tries if t["samples"] == n0 - 1][0]
    assert probe["guess"] == "seed" and probe["first_guess_status"] == "Maximum_Iterations_Exceeded"


def test_search_grid_resolves_omega_to_its_spacing():
    # At omega +-10 % the nonlinear box cycle's search grid (7 omega points, 3.3 % apart) missed a peak at
    # omega x1.05 that benchmarks/bench_robustness.py's independent grid found (11.0 m/s^2): omega points
    # are now at most OMEGA_SPACING apart, never fewer than 2 * grid_points + 1.
    from wb_ocp.ocp.box import OMEGA_SPACING

    for w, n_expected in [(0.025, 7), (0.05, 9), (0.10, 17)]:
        b = Box(omega_scale=(1 - w, 1 + w), inertia_scale=(0.9, 1.1))
        om = sorted({p["omega_scale"] for p in b.grid()})
        assert len(om) == n_expected and np.diff(om).max() <= OMEGA_SPACING + 1e-12
        assert len(b.grid()) == n_expected * 3
    assert min(abs(x - 1.05) for x in {p["omega_scale"] for p in Box(omega_scale=(0.9, 1.1)).grid()}) < 1e-12
    assert len(Box(inertia_scale=(0.9, 1.1)).grid()) == 3  # no omega axis: nothing added
