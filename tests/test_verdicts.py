"""A simulation's own verdict includes the end state (issue 12 items 3 and 11).

The repro of the issue: ``descent_first_bond`` designed on the linear model (robust order 1), then
simulated on the nonlinear slider-crank, lands about 0.12 rad short (gravity, which the linear
design does not know) while its residual is below 10 m/s^2; that must not read "within limit".
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from wb_ocp import TwoMassPlant, evaluate, load_problem, solve_problem
from wb_ocp.analysis.report import nominal_plant, solution_report
from wb_ocp.cli import main
from wb_ocp.errors import ProblemError
from wb_ocp.io import save_solution
from wb_ocp.plants import convert

ROOT = Path(__file__).resolve().parents[1]
DESCENT = ROOT / "problems" / "thesis" / "descent_first_bond.toml"
#: the move's amplitude, problems/thesis/descent_first_bond.toml (start 0.528770 rad, end 0)
AMPLITUDE = 0.528770


@pytest.fixture(scope="module")
def descent(tmp_path_factory):
    sol = solve_problem(load_problem(DESCENT), robust=1)
    path = tmp_path_factory.mktemp("verdicts") / "descent.json"
    save_solution(sol, path)
    return sol, path


def _end_state_radau(sol, plant) -> np.ndarray:
    """Independent simulation (scipy Radau, implicit, not the evaluation's DOP853) of the command on
    ``plant`` from rest at the move's start, restarted at each command knot; the state at the move end."""
    cmd = sol.command
    x = plant.rest_state(sol.move.start)
    knots = np.unique(np.concatenate([[0.0], cmd.breakpoints_s, [cmd.duration_s]]))
    for a, b in zip(knots[:-1], knots[1:]):
        if b <= a:
            continue
        u = float(cmd.torque(np.array([0.5 * (a + b)]))[0])  # bang-bang: constant on each piece
        r = solve_ivp(lambda t, y, u=u: np.asarray(plant.ode(y, u)).ravel(), (a, b), x, method="Radau",
                      rtol=1e-11, atol=1e-13)
        x = r.y[:, -1]
    return x


def test_nonlinear_plant_end_error_breaks_the_verdict(descent, capsys):
    sol, path = descent
    assert sol.command.hold == "zoh"
    nonlinear = convert(nominal_plant(sol), "nonlinear", sol.move.start, sol.move.end)
    xe = _end_state_radau(sol, nonlinear)
    err, vel = xe[0] - sol.move.end, xe[1]
    ptol = 1e-4 * AMPLITUDE  # the export's default, a fraction of the amplitude
    vtol = 1e-3 * AMPLITUDE / sol.move_time_s
    # the number: 0.12 rad short (6.9 deg); independently computed here
    assert 0.05 < abs(err) < 0.2
    rep = solution_report(sol, nonlinear)
    assert rep["end_position_error"] == pytest.approx(err, abs=1e-6)  # two integrators agree to 1e-6 rad
    assert rep["end_velocity"] == pytest.approx(vel, abs=1e-4)
    assert rep["position_tol"] == pytest.approx(ptol, rel=1e-12)
    assert rep["velocity_tol"] == pytest.approx(vtol, rel=1e-12)
    assert rep["residual_vibration_m_s2"] <= 10.0  # the residual alone would pass: the end state decides
    expected = bool(abs(err) <= ptol)  # residual within the limit, so the end error decides
    assert expected is False and rep["within_limit"] is expected
    assert rep["at_rest"] is False
    assert rep["design_status"] == rep["status"] == sol.status == "optimal"  # the design's, kept apart

    assert main(["simulate", str(path), "--plant", "nonlinear", "--json"]) == 0
    out, errtext = capsys.readouterr()
    d = json.loads(out)
    assert d["within_limit"] is False and d["at_rest"] is False and d["design_status"] == "optimal"
    assert d["end_position_error"] == pytest.approx(err, abs=1e-6)
    assert "warning" in errtext and "outside the limits" in errtext and len(errtext.strip().splitlines()) == 1


def test_end_tolerance_is_configurable(descent, capsys):
    sol, path = descent
    assert main(["simulate", str(path), "--plant", "nonlinear", "--json", "--end-tol", "0.5"]) == 0
    d = json.loads(capsys.readouterr().out)
    assert d["position_tol"] == pytest.approx(0.5 * AMPLITUDE, rel=1e-12)
    # 0.12 rad short is within 0.26 rad, and the residual is within 10 m/s^2
    assert d["within_limit"] is True
    assert main(["simulate", str(path), "--end-tol", "-1"]) == 2
    assert "--end-tol" in capsys.readouterr().err
    with pytest.raises(ProblemError, match="position_tol"):
        solution_report(sol, position_tol=float("nan"))


def test_good_design_is_within_limit_and_at_rest(descent, capsys):
    sol, path = descent
    rep = solution_report(sol)  # the nominal design plant
    assert abs(rep["end_position_error"]) < 1e-8  # the design lands on the target (SPEC: at rest at the end)
    assert rep["within_limit"] is True and rep["at_rest"] is True
    assert main(["simulate", str(path), "--json"]) == 0
    out, err = capsys.readouterr()
    assert json.loads(out)["within_limit"] is True and "warning" not in err


def test_mismatched_evaluation_plant_is_refused(descent, tmp_path, capsys):
    sol, _ = descent
    with pytest.raises(ProblemError, match="evaluation plant: 'two-mass'.* m.*'wire-bonder-linear'.* rad"):
        evaluate(sol, TwoMassPlant())
    with pytest.raises(ProblemError, match="two-mass"):
        solution_report(sol, TwoMassPlant())
    # another plant of the same machine (the nonlinear one, with the amplifier lag) is judged
    lagged = convert(nominal_plant(sol), "nonlinear", sol.move.start, sol.move.end).with_amplifier_lag()
    rep, _ = evaluate(sol, lagged)
    assert np.isfinite(rep.residual_vibration_m_s2)
    # the repro: a wire-bonder problem judged on [evaluation] plant = {kind = "two-mass"}
    text = DESCENT.read_text() + '\n[evaluation]\nplant = {kind = "two-mass"}\n'
    problem = tmp_path / "mixed.toml"
    problem.write_text(text)
    assert main(["solve", str(problem), "--json", "--out", str(tmp_path / "s.json")]) == 2
    captured = capsys.readouterr()
    assert captured.out == ""
    lines = captured.err.strip().splitlines()
    assert len(lines) == 1 and "two-mass" in lines[0] and "rad" in lines[0]


def test_evaluate_refuses_a_non_plant(descent):
    sol, _ = descent
    for bad in ("plant", 5, None):
        with pytest.raises(ProblemError, match="expected a Plant"):
            evaluate(sol, bad)
    with pytest.raises(ProblemError, match="expected a Plant"):
        evaluate(sol.command, "plant")


def test_closed_loop_saturation_is_explained(descent, capsys):
    """Saturated = the demand ``|u_ff + u_fb|`` beyond the limit: with the feedforward within the limit
    that needs feedback effort above ``SATURATION_RTOL * Tm``; otherwise the feedforward alone is beyond it,
    and the report says so (nonlinear feedforward adds gravity to a bang-bang already at the limit)."""
    sol, path = descent
    Tm = sol.move.torque_limit
    seen = {}
    for ff in ("linear", "nonlinear", "none"):
        assert main(["simulate", str(path), "--closed-loop", "--feedforward", ff, "--json"]) == 0
        captured = capsys.readouterr()
        d = json.loads(captured.out)
        seen[ff] = d
        if d["saturated_fraction"] > d["feedforward_saturated_fraction"]:
            assert d["peak_pd_torque_Nm"] > 1e-6 * Tm
        if d["feedforward_saturated_fraction"] > 0:
            assert d["peak_feedforward_torque_Nm"] > Tm and "feedforward alone" in captured.err
        assert d["within_limit"] is (d["saturated_fraction"] == 0 and d["residual_vibration_m_s2"] <= 10.0)
    # linear feedforward on the linear design plant is the shaped command itself: no feedback, no saturation
    assert seen["linear"]["saturated_fraction"] == 0 and seen["linear"]["peak_pd_torque_Nm"] < 1e-9
    assert seen["linear"]["peak_feedforward_torque_Nm"] == pytest.approx(Tm, rel=1e-9)
    # PD alone saturates only through feedback effort above the limit
    assert seen["none"]["saturated_fraction"] > 0 and seen["none"]["peak_pd_torque_Nm"] > Tm
    # the small-PD, mostly-saturated case is the feedforward's own excess (the gravity torque on top of Tm)
    nl = seen["nonlinear"]
    assert nl["saturated_fraction"] > 0.5 and nl["feedforward_saturated_fraction"] == nl["saturated_fraction"]
