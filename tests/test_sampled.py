"""Sampled-data minimum time (SPEC 8, issue 10 part 1): the smallest number of drive samples that lands.

Every number here is checked against a source: SPEC 8's reference minima (exact LP), an LP written in
this file on its own discretisation (``scipy.signal.cont2discrete``) and its own row scaling, and a
playback of the exported table by ``scipy.integrate.solve_ivp`` on an ODE written in this file (the
linear model from the machine parameters) or on the plant's own ODE (nonlinear), one sample at a time.
"""

import csv
import json
import math
from pathlib import Path

import numpy as np
import pytest
from scipy.integrate import solve_ivp
from scipy.optimize import linprog
from scipy.signal import cont2discrete

import wb_ocp
from wb_ocp.cli import main
from wb_ocp.errors import ProblemError, SolutionFileError
from wb_ocp.io import export_csv, load_problem, load_solution, save_solution, solution_to_dict
from wb_ocp.plants.slider_crank import NonlinearWireBonder

PROBLEMS = Path(__file__).resolve().parent.parent / "problems"

THESIS = PROBLEMS / "thesis"
#: (problem, robust order, drive rate): the thesis moves of the issue's "must show".
CASES = [(m, r, rate) for m in ("descent_first_bond", "ascent_clamp") for r in (0, 1) for rate in (10000.0, 20000.0)]
_CACHE: dict = {}


def design(move: str, robust: int, rate: float):
    key = (move, robust, rate)
    if key not in _CACHE:
        prob = load_problem(THESIS / f"{move}.toml")
        _CACHE[key] = (prob, wb_ocp.solve(prob.plant, prob.move, "bang-bang", robust=robust, drive_rate_hz=rate))
    return _CACHE[key]


def independent_lp_feasible(plant, move, n: int, rate: float) -> bool:
    """Is there ``|u_k| <= Tm`` (k < n) taking the robust plant from rest to rest in ``n`` samples?

    Own ZOH discretisation (cont2discrete), own end map, row equilibration, HiGHS's status of the
    plain equality-constrained LP (status 2 = infeasible).
    """
    Phi, Gam, *_ = cont2discrete((plant.A, plant.B[:, None], np.eye(plant.nx), np.zeros((plant.nx, 1))),
                                 1.0 / rate, method="zoh")
    Gam = Gam.ravel()
    x0, xf = plant.rest_state(move.start), plant.rest_state(move.end)
    cols = []
    P = np.eye(plant.nx)
    for _ in range(n):
        cols.append(P @ Gam)
        P = Phi @ P
    G = np.column_stack(cols[::-1])  # sample 0 acts longest
    rhs = xf - P @ x0
    row = np.abs(G).max(axis=1)
    Tm = move.torque_limit
    res = linprog(np.zeros(n), A_eq=G / row[:, None], b_eq=rhs / row, bounds=[(-Tm, Tm)] * n, method="highs")
    assert res.status in (0, 2), res.message
    return res.status == 0


@pytest.mark.parametrize("move,robust,rate", CASES)
def test_minimal_samples_match_an_independent_lp(move, robust, rate):
    prob, sol = design(move, robust, rate)
    n = len(sol.decision["samples"])
    assert sol.status == "optimal" and sol.checks["drive_rate"]["certified"]
    plant = prob.plant.robustified(robust)
    assert independent_lp_feasible(plant, prob.move, n, rate)
    assert not independent_lp_feasible(plant, prob.move, n - 1, rate)
    # every sampled command is a continuous one: never shorter than the continuous optimum
    assert n / rate >= sol.decision["continuous"]["move_time_s"] * (1 - 1e-9)
    np.testing.assert_array_equal(sol.command.knots_s, np.arange(n + 1) / rate)
    assert np.abs(sol.command.values).max() <= prob.move.torque_limit * (1 + 1e-12)


def test_spec_8_reference_minima():
    # Source: SPEC 8 (exact LP): thesis descent robust 1 is 7.1 ms at 10 kHz; ascent to clamp
    # robust 0 is 3.9 ms at 10 kHz (Table 7.7's 3.90 ms).
    _, d = design("descent_first_bond", 1, 10000.0)
    _, c = design("ascent_clamp", 0, 10000.0)
    assert len(d.decision["samples"]) == 71 and d.move_time_s == pytest.approx(7.1e-3, abs=1e-12)
    assert len(c.decision["samples"]) == 39 and c.move_time_s == pytest.approx(3.9e-3, abs=1e-12)


def read_table(path):
    with open(path) as f:
        rows = list(csv.reader(f))
    return rows[0], np.array([[float(v) for v in r] for r in rows[1:]])


def linear_rhs(plant):
    """The linear design model written from the machine parameters (SPEC 3.1), not from plant.A."""
    J, b, w, z = plant.J_eff, plant.b_eff, plant.omega_eff, plant.zeta_eff
    k_tip = plant.params.gain * plant.params.Kk

    def f(t, x, u):
        th, thd, y, yd = x
        ydd = w**2 * (th - y) - 2 * z * w * yd
        return [thd, (u - b * thd) / J, yd, ydd]

    def tip(x):
        return k_tip * (w**2 * (x[0] - x[2]) - 2 * z * w * x[3])

    return f, tip


def play_back(f, x0, table, rate, hold_after, after_s):
    """Row k held on [k Ts, (k+1) Ts) (one solve_ivp per row), then ``hold_after`` for ``after_s``."""
    Ts = 1.0 / rate
    x = np.asarray(x0, float)
    for u in table:
        x = solve_ivp(f, (0.0, Ts), x, args=(float(u),), method="DOP853", rtol=1e-11, atol=1e-13).y[:, -1]
    tail = solve_ivp(f, (0.0, after_s), x, args=(hold_after,), method="DOP853", rtol=1e-11, atol=1e-13,
                     t_eval=np.linspace(0, after_s, 2001))
    return x, tail


@pytest.mark.parametrize("move,robust", [("descent_first_bond", 1), ("ascent_clamp", 0)])
def test_exported_table_played_back_lands_linear(tmp_path, move, robust):
    rate = 10000.0
    prob, sol = design(move, robust, rate)
    path = export_csv(sol, tmp_path / "table.csv", rate_hz=rate)
    head, rows = read_table(path)
    n = len(sol.decision["samples"])
    # rows k = 0..N-1 are the designed samples at t = k Ts; the drive holds hold_after from t = N Ts
    np.testing.assert_allclose(rows[:n, 0], np.arange(n) / rate, rtol=0, atol=1e-12)
    np.testing.assert_allclose(rows[:n, 1], sol.decision["samples"], rtol=1e-11, atol=1e-12)
    f, tip = linear_rhs(prob.plant)
    x0 = prob.plant.rest_state(prob.move.start)
    x, tail = play_back(f, x0, rows[:n, 1], rate, sol.command.hold_after, 0.02)
    residual = max(abs(tip(xi)) for xi in tail.y.T)
    assert residual <= prob.move.vibration_limit * 1e-3  # exact design: far inside the 10 m/s^2 limit
    assert abs(x[0] - prob.move.end) <= 1e-9 and abs(x[1]) <= 1e-6


def test_nonlinear_plant_with_lag_sampled_design_lands(tmp_path):
    # one nonlinear move, designed through the acting-torque state of the lag, at 10 kHz
    prob = load_problem(PROBLEMS / "nonlinear" / "ascent_clamp.toml")
    plant = NonlinearWireBonder(amplifier_lag=True)
    rate = 10000.0
    sol = wb_ocp.solve(plant, prob.move, "bang-bang", robust=0, transcription=prob.transcription,
                       drive_rate_hz=rate)
    n = len(sol.decision["samples"])
    tries = sol.checks["drive_rate"]["tries"]
    assert any(t["samples"] == n and t["feasible"] for t in tries)
    assert any(t["samples"] == n - 1 and not t["feasible"] for t in tries)  # local minimum: IPOPT at N-1
    assert n / rate >= sol.decision["continuous"]["move_time_s"] * (1 - 1e-6)
    path = export_csv(sol, tmp_path / "nl.csv", rate_hz=rate)
    _, rows = read_table(path)
    ode = plant.ode
    tip_f = plant.tip_acceleration

    def f(t, x, u):
        return np.asarray(ode(x, u)).ravel()

    x0 = plant.rest_state(prob.move.start)
    x, tail = play_back(f, x0, rows[:n, 1], rate, sol.command.hold_after, 0.02)
    residual = max(abs(float(tip_f(xi, sol.command.hold_after))) for xi in tail.y.T)
    assert residual <= prob.move.vibration_limit
    assert abs(x[0] - prob.move.end) <= 1e-5  # rad: RK4 on the design grid vs DOP853 here
    assert sol.command.hold_after == pytest.approx(plant.hold_input(prob.move.end), rel=1e-12)


def test_uncertified_continuous_seed_seeds_the_drive_rate_search_without_the_grid_stage():
    """The lagged rise to reset at robust order 2: the linear model's arcs refined on the slider crank fail
    the switching-function check (a non-extremal), and the grid stage's continuous optimum is no extremal
    either ("unverified", 8.027048 ms: the cold design of problems/bond_cycle.toml before this change, whose
    grid stage took 0.7 s compiled and 11 s here). As the seed of the sampled search it is used as it is:
    no grid stage; the search's own N - 1 probe certifies the minimum, 41 samples at 5 kHz
    (= ceil(8.027048 ms * 5 kHz), as from the grid stage's seed), and the DOP853 re-simulation lands."""
    prob = load_problem(PROBLEMS / "nonlinear" / "rise_reset.toml")
    plant = NonlinearWireBonder(amplifier_lag=True)
    sol = wb_ocp.solve(plant, prob.move, "bang-bang", robust=2, transcription=prob.transcription,
                       drive_rate_hz=5000.0)
    stages = [s["stage"] for s in sol.stats["stages"]]
    assert stages[0] == "linear-model seed" and not any("grid" in s for s in stages)
    cont = sol.decision["continuous"]
    assert cont["status"] == "unverified"
    assert cont["move_time_s"] == pytest.approx(8.027048e-3, rel=1e-4)
    dr = sol.checks["drive_rate"]
    assert sol.status == "optimal" and dr["certified"] and dr["verified"] and dr["samples"] == 41


def test_unrefinable_linear_seed_still_seeds_the_drive_rate_search(monkeypatch):
    """Where Newton cannot refine the linear model's arcs on the slider crank (here forced: the lagged
    1.39 -> 8.61 deg at robust order 2 failed so before the log-T secant of the structure LP, and the grid
    stage after it failed after 3000 IPOPT iterations, 77 s), a drive-rate design is seeded by the linear
    model's own arcs: the min-peak search lands on 25 samples at 5 kHz (the N of the refined seed), the same
    N as IPOPT's search from that seed (min_peak=false), certified and verified by the DOP853 re-simulation."""
    import math

    from wb_ocp.errors import SolveError
    from wb_ocp.front_ends.bang_bang import BangBang

    prob = load_problem(PROBLEMS / "nonlinear" / "descent_first_bond.toml")
    move = prob.move.replace(start=math.radians(1.39), end=math.radians(8.61))
    plant = NonlinearWireBonder(amplifier_lag=True)
    kw = dict(robust=2, transcription=prob.transcription, drive_rate_hz=5000.0)
    refined = wb_ocp.solve(plant, move, "bang-bang", **kw).checks["drive_rate"]

    def no_newton(self, *a, **k):
        raise SolveError("Newton on the arcs failed (forced)", "forced")

    monkeypatch.setattr(BangBang, "_stage2", no_newton)
    sol = wb_ocp.solve(plant, move, "bang-bang", **kw)
    stages = [s["stage"] for s in sol.stats["stages"]]
    assert stages[0] == "linear-model seed" and not any("grid" in s or "arcs" in s for s in stages)
    assert "not refined" in sol.decision["continuous"]["source"]
    dr = sol.checks["drive_rate"]
    assert sol.status == "optimal" and dr["certified"] and dr["verified"] and dr["samples"] == refined["samples"] == 25
    ref = wb_ocp.solve(plant, move, "bang-bang", min_peak=False, **kw).checks["drive_rate"]
    assert ref["samples"] == dr["samples"] and ref["certified"]


def test_short_robust_lagged_move_finds_its_structure():
    """The lagged 19.09 -> 16.23 deg at robust order 2 failed before any search: the LTI fast path's trial times
    (a secant in T through peaks 106, 0.011, 0.037, 42 at 2.3, 24, 13, 2.6 ms) never came near its 3.75 ms
    minimum, and both grid stages then hit IPOPT's 3000 iterations. With the secant in log T (the peak a power
    law in T) the linear model's fast path certifies 3.749572 ms (the IPOPT path's answer at 60 intervals,
    ``solve(lin, move, robust=2, intervals=60)``, to 1e-9), and the nonlinear drive-rate design lands."""
    import math

    prob = load_problem(PROBLEMS / "nonlinear" / "descent_first_bond.toml")
    move = prob.move.replace(start=math.radians(19.09), end=math.radians(16.23))
    plant = NonlinearWireBonder(amplifier_lag=True)
    lin = wb_ocp.plants.from_spec({**plant.linear_model(move.start, move.end).spec(), "robust_order": 0})
    fast = wb_ocp.solve(lin, move, "bang-bang", robust=2)
    assert fast.status == "optimal" and "lti_fast" in fast.checks
    ipopt = wb_ocp.solve(lin, move, "bang-bang", robust=2, intervals=60, lti_fast=False)
    assert fast.move_time_s == pytest.approx(ipopt.move_time_s, rel=1e-9)
    sol = wb_ocp.solve(plant, move, "bang-bang", robust=2, transcription=prob.transcription, drive_rate_hz=5000.0)
    dr = sol.checks["drive_rate"]
    assert sol.status == "optimal" and dr["certified"] and dr["verified"]


def test_scenarios_with_budget_every_scenario_within_limit():
    # The search is seeded by the nominal plant's rest-to-rest optimum (the LTI fast path: no IPOPT); the LPs over
    # every scenario's end rows decide N and certify it (N - 1 infeasible). 42 samples is also what the seed of the
    # IPOPT grid stage on all three scenarios gave (measured 2026-12-21; that stage took 562 iterations and failed
    # after 3000 with OpenBLAS's Sandybridge kernels, so it is not rerun here)
    prob = load_problem(THESIS / "ascent_clamp.toml")
    scen = [{"omega_scale": 0.97}, {"omega_scale": 1.03}]
    sol = wb_ocp.solve(prob.plant, prob.move, "bang-bang", robust=0, scenarios=scen, drive_rate_hz=10000.0)
    assert sol.status == "optimal" and sol.checks["drive_rate"]["certified"]
    assert sol.checks["drive_rate"]["samples"] == 42 and "nominal" in sol.decision["continuous"]["source"]
    assert all(st.get("solver") in ("highs", "newton") for st in sol.stats["stages"])  # LPs and Newton only
    budget = 0.8 * prob.move.vibration_limit  # solve.SCENARIO_BUDGET_FRACTION
    for sc in [{}] + scen:
        rep, _ = wb_ocp.analysis.evaluate(sol, prob.plant.scaled(**sc)) if sc else wb_ocp.analysis.evaluate(
            sol, prob.plant)
        # the LP's polygon lies inside the amplitude circle: within the budget, with integrator slack
        assert rep.residual_vibration_m_s2 <= budget * (1 + 1e-6)


def test_solution_file_round_trip_and_validation(tmp_path):
    _, sol = design("ascent_clamp", 0, 10000.0)
    path = save_solution(sol, tmp_path / "s.json")
    back = load_solution(path)
    assert back.move.drive_rate_hz == 10000.0
    assert back.decision["samples"] == sol.decision["samples"]
    np.testing.assert_array_equal(back.command.knots_s, sol.command.knots_s)
    assert back.summary()["samples"] == 39 and back.summary()["drive_rate_hz"] == 10000.0
    d = solution_to_dict(sol)
    bad = json.loads(json.dumps(d, default=float))
    bad["decision"]["samples"] = bad["decision"]["samples"][:-1]
    with pytest.raises(SolutionFileError, match="decision.samples"):
        wb_ocp.io.solution_from_dict(bad)
    bad = json.loads(json.dumps(d, default=float))
    bad["decision"]["samples"][3] = bad["command"]["values"][3] = 2.0 * sol.move.torque_limit
    with pytest.raises(SolutionFileError, match="torque_limit"):
        wb_ocp.io.solution_from_dict(bad)


def test_warm_start_seeds_the_search_at_its_samples():
    prob, sol = design("descent_first_bond", 1, 20000.0)
    again = wb_ocp.solve(prob.plant, prob.move, "bang-bang", robust=1, warm_start=sol, drive_rate_hz=20000.0)
    dr = again.checks["drive_rate"]
    assert dr["seed"].startswith("warm start") and dr["start_samples"] == len(sol.decision["samples"])
    assert again.decision["samples"] == pytest.approx(sol.decision["samples"], abs=1e-9 * prob.move.torque_limit)
    with pytest.raises(ProblemError, match="drive_rate_hz"):
        wb_ocp.newton_resolve(sol)


def test_other_front_ends_refuse_a_drive_rate():
    prob = load_problem(THESIS / "ascent_clamp.toml")
    with pytest.raises(ProblemError, match="drive_rate_hz"):
        wb_ocp.solve(prob.plant, prob.move, "s-curve", drive_rate_hz=10000.0)


@pytest.mark.parametrize("rate", ["0", "-5", "nan", "200"])
def test_cli_bad_drive_rate_exit_2_one_line(tmp_path, capsys, rate):
    # 200 Hz leaves the 7.05 ms descent ceil(1.41) = 2 samples: fewer than 3
    out = tmp_path / "never.json"
    code = main(["solve", str(THESIS / "descent_first_bond.toml"), "--drive-rate", rate, "--json", "--out", str(out)])
    cap = capsys.readouterr()
    assert code == 2 and cap.out == ""
    lines = cap.err.strip().splitlines()
    assert len(lines) == 1 and "drive" in lines[0] and "Traceback" not in cap.err
    assert not out.exists()


def test_toml_drive_rate_and_cli_json(tmp_path, capsys):
    text = (THESIS / "ascent_clamp.toml").read_text().replace("vibration_limit = 10.0",
                                                               "vibration_limit = 10.0\ndrive_rate_hz = 10000")
    p = tmp_path / "p.toml"
    p.write_text(text.replace("robust = 1", "robust = 0"))
    assert main(["solve", str(p), "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["drive_rate_hz"] == 10000.0 and out["samples"] == 39  # SPEC 8
    assert main(["solve", str(p), "--json", "--drive-rate", "20000"]) == 0  # the flag overrides the file
    out = json.loads(capsys.readouterr().out)
    assert out["drive_rate_hz"] == 20000.0 and math.isclose(out["move_time_s"], out["samples"] / 20000.0)
    bad = tmp_path / "bad.toml"
    bad.write_text(text.replace("drive_rate_hz = 10000", "drive_rate_hz = 0"))
    assert main(["solve", str(bad)]) == 2
    assert "move.drive_rate_hz" in capsys.readouterr().err


CYCLE = """
[plant]
kind = "wire-bonder-linear"
inertia_factor = 1.15
[move]
torque_limit = 1.6949
vibration_limit = 10.0
[cycle]
unit = "rad"
waypoints = [0.0, 0.2882, 0.0]
names = ["up", "down"]
dwell_total = 1.0
[front_end]
kind = "bang-bang"
robust = 0
"""


def test_cli_cycle_and_sweep_take_the_drive_rate(tmp_path, capsys):
    p = tmp_path / "c.toml"
    p.write_text(CYCLE)
    assert main(["cycle", str(p), "--drive-rate", "10000", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    for m in out["moves"]:
        assert m["drive_rate_hz"] == 10000.0 and m["move_time_s"] == pytest.approx(m["samples"] / 1e4, abs=1e-15)
    # the same move both ways (up and down on the linear model) takes the same number of samples
    assert out["moves"][0]["samples"] == out["moves"][1]["samples"]
    s = tmp_path / "s.toml"
    s.write_text((THESIS / "ascent_clamp.toml").read_text().replace("robust = 1", "robust = 0"))
    assert main(["sweep", str(s), "--param", "omega_scale=1:1:1", "--workers", "1", "--drive-rate", "10000",
                 "--json"]) == 0
    res = json.loads(capsys.readouterr().out)["results"][0]
    assert res["samples"] == 39  # SPEC 8: ascent to clamp, robust 0, 10 kHz
    assert main(["sweep", str(s), "--param", "omega_scale=1:1:1", "--drive-rate", "-1"]) == 2
    assert "--drive-rate" in capsys.readouterr().err


def test_chained_sample_steps_equal_the_step_applied_one_sample_at_a_time():
    # _propagate runs CHAIN_CHUNK steps a call and pads the last call with steps of length 0; source: the plant's
    # own RK4 step Function applied sample by sample here (the same arithmetic: equal to round-off), over 150
    # samples (two full calls and a padded one) of the lagged robust plant
    from wb_ocp.front_ends.bang_bang import sampled as S

    p = NonlinearWireBonder(amplifier_lag=True).robustified(1)
    h, sub = 1 / 20e3, S._substeps(20e3)
    F = p.discretize("zoh", sub, h)
    x0 = p.rest_state(math.radians(30.3))
    u = 1.5 * np.sin(np.arange(150) * 0.07)
    X = S._propagate(S._sample_chain(p, sub, h), x0, u, h)
    ref = [x0]
    for uk in u:
        ref.append(np.asarray(F(ref[-1], uk, uk, h)).ravel())
    assert X.shape == (151, p.nx) and 150 > S.CHAIN_CHUNK and 150 % S.CHAIN_CHUNK != 0  # several calls, one padded
    np.testing.assert_allclose(X, np.array(ref), rtol=1e-13, atol=1e-13 * np.abs(ref).max())
