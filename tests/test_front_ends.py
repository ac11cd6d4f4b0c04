"""Ramped-sinusoid and S-curve front ends (issue 4 must-shows), re-simulated independently."""

import json

import numpy as np
import pytest

from tests.conftest import PROBLEMS
from wb_ocp.analysis import evaluate
from wb_ocp.analysis.sensitivity import sensitivity_curve
from wb_ocp.cli import main
from wb_ocp.design import solve
from wb_ocp.errors import ProblemError
from wb_ocp.front_ends import FRONT_ENDS, RampedSinusoid, SCurve, get_front_end
from wb_ocp.front_ends.ramped_sinusoid import basis, residual_phasors
from wb_ocp.io import load_problem

CLAMP = PROBLEMS / "thesis" / "ascent_clamp.toml"
FRONT = ("ramped-sinusoid", "s-curve")


@pytest.fixture(scope="module")
def clamp():
    """Ascent to clamp (thesis move 4) designed by every front end, robust order 0 and 1."""
    prob = load_problem(CLAMP)
    sols = {(fe, r): solve(prob.plant, prob.move, fe, robust=r) for fe in ("bang-bang",) + FRONT for r in (0, 1)}
    return prob, sols


def test_registered():
    assert {"bang-bang", "ramped-sinusoid", "s-curve"} <= set(FRONT_ENDS)
    assert isinstance(get_front_end("ramped-sinusoid", harmonics=6), RampedSinusoid)
    assert isinstance(get_front_end("s-curve", structure="two-pulse", ramps="shared", coast=True), SCurve)


@pytest.mark.parametrize("bad", [{"harmonics": 0}, {"band": 2.0}, {"band_points": 0}])
def test_ramped_sinusoid_options_validated(bad):
    with pytest.raises(ProblemError, match="front_end"):
        RampedSinusoid(**bad)


@pytest.mark.parametrize("bad", [{"ramps": "some"}, {"coast": "yes"}, {"periods": 0}])
def test_s_curve_options_validated(bad):
    with pytest.raises(ProblemError, match="front_end"):
        SCurve(**bad)


def test_ramped_sinusoid_basis_is_rest_to_rest():
    # Source: SPEC 5.4, r_n(s) = s - sin(2 pi n s)/(2 pi n): r(0) = 0, r(1) = 1, r' = r'' = 0 at both ends
    r, dr, ddr = basis(np.array([0.0, 1.0]), 5)
    np.testing.assert_allclose(r, [[0.0] * 5, [1.0] * 5], atol=1e-15)
    np.testing.assert_allclose(np.vstack([dr, ddr]), 0.0, atol=1e-12)


def test_residual_phasor_closed_form_matches_quadrature():
    # closed form of omega t_f^2 / dtheta * int_0^tf thdd(t) exp(alpha (t - t_f)) dt against trapezoid quadrature
    w, z, tf, N = 4158.0, 0.032, 6e-3, 3
    s = np.linspace(0.0, 1.0, 200001)
    alpha = z * w - 1j * w * np.sqrt(1 - z * z)
    ddr = basis(s, N)[2]
    quad = np.trapezoid(ddr * np.exp(alpha * tf * (s - 1.0))[:, None], s, axis=0) * w * tf
    np.testing.assert_allclose(residual_phasors(np.array([w]), z, tf, N)[0], quad, rtol=1e-6)


@pytest.mark.parametrize("fe", FRONT)
@pytest.mark.parametrize("robust", [0, 1])
def test_designed_move_resimulated(clamp, fe, robust):
    prob, sols = clamp
    sol = sols[fe, robust]
    assert sol.status == "optimal" and sol.front_end == fe
    # re-simulated with scipy DOP853 on the nominal design plant, not the OCP's matrix exponential
    rep, traj = evaluate(sol, prob.plant)
    assert abs(rep.end_position_error) <= 2e-4
    assert rep.residual_vibration_m_s2 <= prob.move.vibration_limit
    assert np.max(np.abs(traj.u)) <= prob.move.torque_limit + 1e-3


@pytest.mark.parametrize("fe", FRONT)
@pytest.mark.parametrize("robust", [0, 1])
def test_no_front_end_beats_time_optimal_bang_bang(clamp, fe, robust):
    _, sols = clamp
    assert sols[fe, robust].move_time_s >= sols["bang-bang", robust].move_time_s * (1 - 1e-9)


def test_ramped_sinusoid_coefficients_sum_to_one(clamp):
    # Source: SPEC 5.4, sum c_n = 1 (rest-to-rest); met up to the grid's sampling error
    _, sols = clamp
    assert sols["ramped-sinusoid", 0].decision["coefficient_sum"] == pytest.approx(1.0, abs=1e-3)


def test_insensitivity_ordering_on_ascent_to_clamp(clamp):
    # Source: thesis Table 7.5 (move 4): robust bang-bang wider than non-robust; ramped sinusoid wider
    # than non-robust bang-bang. The ordering is what must hold; the widths themselves differ (SPEC 5.5).
    prob, sols = clamp
    width = {k: sensitivity_curve(sols[k], prob.plant, "omega").insensitivity_1pct
             for k in [("bang-bang", 0), ("bang-bang", 1), ("ramped-sinusoid", 0)]}
    assert width["bang-bang", 1] > width["bang-bang", 0]
    assert width["ramped-sinusoid", 0] > width["bang-bang", 0]


@pytest.fixture(scope="module")
def bang_bang_json():
    """``wb-ocp solve --json`` output of the files' own (bang-bang) front end, once per file."""
    return {}


@pytest.mark.parametrize("problem", ["thesis/ascent_clamp.toml", "double_integrator.toml"])
@pytest.mark.parametrize("fe", FRONT)
def test_cli_front_end_same_keys_as_bang_bang(capsys, bang_bang_json, problem, fe):
    path = str(PROBLEMS / problem)
    if problem not in bang_bang_json:
        assert main(["solve", path, "--json"]) == 0
        bang_bang_json[problem] = json.loads(capsys.readouterr().out)
    ref = bang_bang_json[problem]
    assert main(["solve", path, "--front-end", fe, "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert set(out) == set(ref)
    assert out["front_end"] == fe and out["status"] == "optimal"
    assert out["move_time_s"] >= ref["move_time_s"] * (1 - 1e-9)
    assert out["within_limit"]


def test_terminal_velocity_rejected():
    prob = load_problem(CLAMP)
    with pytest.raises(ProblemError, match="terminal_velocity"):
        solve(prob.plant, prob.move.replace(terminal_velocity=1.0), "ramped-sinusoid")


@pytest.mark.parametrize("fe", FRONT)
def test_front_end_on_nonlinear_plant(fe):
    from wb_ocp.plants import convert

    prob = load_problem(CLAMP)
    plant = convert(prob.plant, "nonlinear", prob.move.start, prob.move.end)
    sol = solve(plant, prob.move, fe)
    # re-simulated on the nonlinear slider-crank by scipy DOP853 (the OCP used RK4)
    rep, traj = evaluate(sol, plant)
    assert sol.plant_spec["kind"] == "wire-bonder-nonlinear"
    assert abs(rep.end_position_error) <= 2e-4
    assert rep.residual_vibration_m_s2 <= prob.move.vibration_limit
    assert np.max(np.abs(traj.u)) <= prob.move.torque_limit + 1e-3


@pytest.mark.parametrize("fe", FRONT)
def test_warm_start_from_own_solution(clamp, fe):
    prob, sols = clamp
    cold = sols[fe, 0]
    sol = solve(prob.plant, prob.move, fe, robust=0, warm_start=cold)
    # the warm start is one more start of the same problem: never a longer move
    assert sol.move_time_s <= cold.move_time_s * (1 + 1e-6)
    if fe == "ramped-sinusoid":  # started at the optimum, IPOPT stays there
        assert sol.move_time_s == pytest.approx(cold.move_time_s, rel=1e-4)


def test_s_curve_with_amplifier_lag():
    # the lagged torque must end at the hold value: the last ramp's end level is freed for it
    from wb_ocp.plants import LinearWireBonder

    prob = load_problem(CLAMP)
    plant = LinearWireBonder(inertia_factor=1.6, amplifier_lag=True)
    sol = solve(plant, prob.move, "s-curve")
    rep, traj = evaluate(sol, plant)
    assert abs(rep.end_position_error) <= 2e-4
    assert rep.residual_vibration_m_s2 <= prob.move.vibration_limit
    assert np.max(np.abs(traj.u)) <= prob.move.torque_limit + 1e-3


def test_a_ramped_sinusoid_result_longer_than_its_start_is_a_failed_start(monkeypatch):
    # The stage-1 start is feasible, so a minimum-time point much longer than it is not the optimum: with OpenBLAS's
    # Sandybridge kernels IPOPT stopped "Solved_To_Acceptable_Level" at 75.6 ms from the 6.63 ms start of the
    # ascent to clamp (r = 0) and the design reported it as optimal. Here the first OCP's result is made 10x longer
    # (its move time), so the design must retry from the longer start and end where the unperturbed design does
    # (source: that design, whose first start converges; the retry reaches the same optimum here, to 1e-6).
    import dataclasses

    from wb_ocp.errors import SolveError
    from wb_ocp.ocp.context import DesignContext

    prob = load_problem(CLAMP)
    ref = solve(prob.plant, prob.move, "ramped-sinusoid", robust=0)
    run, calls = DesignContext.run, []

    def wandering(self, tr, data, stage, failure=None, times=1):
        res = run(self, tr, data, stage, failure)
        calls.append(float(res.p[0]))
        if len(calls) <= times:
            res = dataclasses.replace(res, p=np.concatenate([[10.0 * res.p[0]], res.p[1:]]))
        return res

    monkeypatch.setattr(DesignContext, "run", wandering)
    sol = solve(prob.plant, prob.move, "ramped-sinusoid", robust=0)
    assert len(calls) == 2 and sol.status == "optimal"
    assert sol.move_time_s == pytest.approx(ref.move_time_s, rel=1e-6)
    assert sol.move_time_s <= ref.decision.stage1["move_time_s"] * 1.1
    # both starts longer: an error naming it, not a result
    calls.clear()
    monkeypatch.setattr(DesignContext, "run", lambda *a, **k: wandering(*a, **k, times=2))
    with pytest.raises(SolveError, match="longer_than_start"):
        solve(prob.plant, prob.move, "ramped-sinusoid", robust=0)
