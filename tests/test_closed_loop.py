"""2-DOF closed loop (SPEC 5.5, thesis 6.5/7.5): the four cases run; nonlinear FF rings no more than linear FF."""

import json
import math

import numpy as np
import pytest

from tests.conftest import PROBLEMS
from wb_ocp.analysis import evaluate
from wb_ocp.analysis.closed_loop import (
    THESIS_GAINS,
    closed_loop_cases,
    closed_loop_plant,
    pd_gains,
    simulate_closed_loop,
)
from wb_ocp.cli import main
from wb_ocp.design import solve_problem
from wb_ocp.errors import ProblemError
from wb_ocp.io import load_problem, save_solution
from wb_ocp.plants import NonlinearWireBonder


@pytest.fixture(scope="module")
def thesis_solution():
    # the thesis's way: robust bang-bang on the linear model (ascent to loop, 1.15 J)
    prob = load_problem(PROBLEMS / "thesis" / "ascent_loop.toml")
    return solve_problem(prob)


@pytest.fixture(scope="module")
def cases(thesis_solution):
    return {c["case"]: c for c in closed_loop_cases(thesis_solution)}


def test_four_cases_run(cases):
    assert len(cases) == 4
    for c in cases.values():
        for k in ("residual_vibration_m_s2", "max_tracking_error_rad", "peak_pd_torque_Nm", "rms_pd_torque_Nm"):
            assert math.isfinite(c[k]), (c["case"], k)
        assert c["peak_torque_Nm"] <= 1.6949 * (1 + 1e-9)  # saturation at Tm (Table 7.2)


def test_nonlinear_feedforward_rings_no_more_than_linear(cases):
    # thesis section 7.5: the computed-torque feedforward is the better one on the nonlinear plant
    nl = cases["nonlinear plant, nonlinear FF"]["residual_vibration_m_s2"]
    lin = cases["nonlinear plant, linear FF"]["residual_vibration_m_s2"]
    none = cases["nonlinear plant, no FF"]["residual_vibration_m_s2"]
    assert nl <= lin
    assert lin <= none


def test_linear_plant_linear_ff_is_the_open_loop_design(cases):
    # the plant equals the reference model: no tracking error, no PD effort, the design's ~0 residual
    c = cases["linear plant, linear FF"]
    assert c["max_tracking_error_rad"] < 1e-9
    assert c["peak_pd_torque_Nm"] < 1e-6
    assert c["residual_vibration_m_s2"] < 1.0  # Source: robust design, residual ~1e-3 m/s^2 open loop


def test_bandwidth_gain_design():
    J, b, f = 3.32e-5 * 1.15, 1.494e-3, 100.0
    g = pd_gains("bandwidth", J, b, f)
    # closed loop J s^2 + (b + KD) s + KP = J (s + w_c)^2: a double pole at -2 pi f
    poles = np.roots([J, b + g.kd, g.kp])
    assert poles == pytest.approx([-2 * math.pi * f] * 2, rel=1e-6)
    # Source: thesis Table 4.3 (KP 36, KD 59.5) and Table 7.4 (swapped); KD read in N*m*ms/rad
    assert (pd_gains("thesis").kp, pd_gains("thesis").kd) == (36.0, 59.5e-3)
    assert (pd_gains("thesis-7.4").kp, pd_gains("thesis-7.4").kd) == THESIS_GAINS["thesis-7.4"]
    with pytest.raises(ProblemError, match="gains"):
        pd_gains("fast")
    with pytest.raises(ProblemError, match="bandwidth"):
        pd_gains("bandwidth", J, b, -1.0)


def test_equilibrium_start_without_feedforward(thesis_solution):
    # without gravity feedforward the PD holds the gravity torque: the loop starts in equilibrium
    cl = closed_loop_plant(thesis_solution, NonlinearWireBonder(), feedforward="none")
    x0 = cl.rest_state(thesis_solution.move.start)
    xdot = np.asarray(cl.ode(x0, cl.hold_input(thesis_solution.move.start))).ravel()
    assert np.max(np.abs(xdot)) < 1e-8


def test_thesis_gains_and_lag_run(thesis_solution):
    rep, traj, sig = simulate_closed_loop(thesis_solution, NonlinearWireBonder(amplifier_lag=True), "nonlinear",
                                          "thesis")
    assert math.isfinite(rep.residual_vibration_m_s2)
    assert sig["u_fb"].shape == traj.t.shape
    assert rep.kp_Nm_rad == 36.0


def test_cli_simulate_closed_loop(thesis_solution, tmp_path, capsys):
    path = save_solution(thesis_solution, tmp_path / "ascent_loop.json")
    rc = main(["simulate", str(path), "--closed-loop", "--feedforward", "linear", "--plant", "nonlinear", "--json"])
    assert rc == 0
    out = json.loads(capsys.readouterr().out)
    for k in ("residual_vibration_m_s2", "max_tracking_error_rad", "peak_pd_torque_Nm", "kp_Nm_rad", "move_time_s"):
        assert k in out
    assert out["feedforward"] == "linear" and out["closed_loop"] is True
    assert out["position_tol"] == pytest.approx(1e-4 * thesis_solution.move.amplitude)
    # --end-tol reaches the closed loop's verdict: 0 fails a loop that does not end exactly on target
    rc = main(["simulate", str(path), "--closed-loop", "--plant", "nonlinear", "--end-tol", "0", "--json"])
    out0 = json.loads(capsys.readouterr().out)
    assert rc == 0 and out0["position_tol"] == 0.0 and out0["end_position_error"] != 0
    assert out0["within_limit"] is False and out0["at_rest"] is False
    rc = main(["simulate", str(path), "--closed-loop", "--feedforward", "cheat", "--json"])
    assert rc == 2
    assert "--feedforward" in capsys.readouterr().err


def test_closed_loop_verdict_includes_the_end_state(thesis_solution):
    # issue 12 item 3: a loop's verdict is residual AND end state (the rule of analysis.vibration.end_verdict),
    # not the residual alone. The end error is recomputed here from the returned trajectory.
    plant = NonlinearWireBonder()
    rep, traj, _ = simulate_closed_loop(thesis_solution, plant, "nonlinear")
    xe = traj.at_end()
    pi = plant.position_index
    assert rep.end_position_error == pytest.approx(xe[pi] - thesis_solution.move.end, abs=1e-15)
    assert rep.end_velocity == pytest.approx(xe[pi + 1], abs=1e-15)
    amp = thesis_solution.move.amplitude
    assert rep.position_tol == pytest.approx(1e-4 * amp)  # DEFAULT_POSITION_TOL of the open-loop verdict
    d = rep.to_dict()
    assert d["within_limit"] == (rep.residual_vibration_m_s2 <= 10.0 and abs(rep.end_position_error) <= 1e-4 * amp
                                 and rep.saturated_fraction == 0.0)
    assert d["at_rest"] == (d["within_limit"] and abs(rep.end_velocity) <= rep.velocity_tol)
    # an end tolerance tighter than the end error the PD leaves makes the same run fail its verdict
    tight, _, _ = simulate_closed_loop(thesis_solution, plant, "nonlinear",
                                       position_tol=abs(rep.end_position_error) / 2)
    assert abs(tight.end_position_error) > 0 and not tight.within_limit and not tight.at_rest


def test_nonlinear_feedforward_through_the_amplifier_lag_is_the_open_loop_design():
    # A command designed through the amplifier lag, run in the loop on the same lagged machine with the
    # computed-torque feedforward: the feedforward inverts the lag (tau + T dtau/dt), so the plant follows
    # the reference exactly and rings as the open-loop command does (analysis.evaluate, an independent
    # simulation without the loop). Sending the acting torque through the lag again rang at 438 m/s^2.
    prob = load_problem(PROBLEMS / "nonlinear" / "descent_first_bond.toml")
    plant = prob.plant.with_amplifier_lag()
    sol = solve_problem(prob, plant=plant)
    open_loop, _ = evaluate(sol, plant)
    rep, _, _ = simulate_closed_loop(sol, plant, "nonlinear")
    assert rep.max_tracking_error_rad < 1e-9 and rep.peak_pd_torque_Nm < 1e-9
    assert rep.residual_vibration_m_s2 == pytest.approx(open_loop.residual_vibration_m_s2, rel=1e-5, abs=1e-6)
    assert rep.within_limit and rep.at_rest
    # the lag is inverted only when the design model has it too: a lag-free reference sends the torque as is
    cl = closed_loop_plant(sol, plant, "nonlinear")
    assert cl.ff_lead_s == pytest.approx(plant.input_lag_s, rel=1e-12)
    assert closed_loop_plant(sol, prob.plant, "nonlinear").ff_lead_s == 0.0
