"""S-curve front end (issue 12 item 5): seeded from the bang-bang design, saturating, rate-limited.

The full table (every thesis move, robust order 0-2, linear and nonlinear plant) is
``benchmarks/bench_s_curve.py``; these are its fast subset on the ascent to clamp (thesis move 4).
"""

import dataclasses
import json

import numpy as np
import pytest

from tests.conftest import PROBLEMS
from wb_ocp.analysis import evaluate
from wb_ocp.cli import main
from wb_ocp.command import Command
from wb_ocp.design import solve
from wb_ocp.errors import ProblemError, SolveError
from wb_ocp.front_ends import SCurve
from wb_ocp.front_ends.s_curve import command_checks
from wb_ocp.io import load_problem, load_solution, loads_problem, save_solution
from wb_ocp.ocp.transcription import ShootingTranscription

CLAMP = PROBLEMS / "thesis" / "ascent_clamp.toml"


@pytest.fixture(scope="module")
def clamp():
    """The ascent to clamp and its robust (r = 1) bang-bang and ramped-sinusoid designs."""
    prob = load_problem(CLAMP)
    bb = solve(prob.plant, prob.move, "bang-bang", robust=1)
    rs = solve(prob.plant, prob.move, "ramped-sinusoid", robust=1)
    return prob, bb, rs


def _sampled_rate(cmd: Command, n: int = 200001) -> tuple[float, float]:
    """Peak |u| and |du/dt| of the command sampled on a fine grid with its knots (independent of the front end)."""
    t = np.union1d(np.linspace(0.0, cmd.duration_s, n), cmd.knots_s)
    t = t[t < cmd.duration_s]  # the step to hold_after is after the move
    u = cmd.torque(t)
    return float(np.max(np.abs(u))), float(np.max(np.abs(np.diff(u) / np.diff(t))))


def _resimulated_ok(sol, prob, plant=None) -> None:
    # scipy DOP853 on the design plant, not the OCP's matrix exponential or RK4
    rep, _ = evaluate(sol, plant or prob.plant)
    assert rep.residual_vibration_m_s2 <= prob.move.vibration_limit
    assert abs(rep.end_position_error) <= 2e-4


@pytest.mark.parametrize("bad", [0, -1.0, 2e12, "fast", True, float("nan")])
def test_torque_rate_limit_validated(bad):
    with pytest.raises(ProblemError, match=r"front_end\.torque_rate_limit"):
        SCurve(torque_rate_limit=bad)


@pytest.mark.parametrize("bad, key", [({"coast": True}, "coast"), ({"ramps": "per-pulse"}, "ramps"),
                                      ({"periods": 2}, "periods"), ({"structure": "three"}, "structure")])
def test_two_pulse_options_need_the_two_pulse_structure(bad, key):
    with pytest.raises(ProblemError, match=rf"front_end\.{key}"):
        SCurve(**bad)
    if key != "structure":  # the classic S-curve still takes them
        SCurve(structure="two-pulse", torque_rate_limit=100.0, **bad)


def test_torque_rate_limit_reaches_toml_and_help(capsys):
    text = CLAMP.read_text().replace('kind = "bang-bang"', 'kind = "s-curve"\ntorque_rate_limit = 20000')
    prob = loads_problem(text)
    assert prob.front_end == "s-curve" and prob.front_end_options == {"torque_rate_limit": 20000}
    with pytest.raises(ProblemError, match="torque_rate_limit"):
        loads_problem(text.replace("20000", "-1"))
    with pytest.raises(SystemExit):
        main(["solve", "--help"])
    assert "torque_rate_limit = None" in capsys.readouterr().out


def test_issue_reproducer_saturates_near_bang_bang(clamp):
    # issue 12 item 5: `--front-end s-curve --robust 1` on the clamp gave 6.72 ms at a 0.82 N*m peak;
    # bang-bang 4.116 ms. A time-optimal S-curve saturates, and without a rate limit its ramps only have
    # the lower bound 1e-3 of the rigid-body time: it may exceed the bang-bang time by at most its total ramp time.
    prob, bb, rs = clamp
    sol = solve(prob.plant, prob.move, "s-curve", robust=1)
    assert sol.status == "optimal" and sol.decision["structure"] == "bang-bang"
    assert sol.decision["signs"] == bb.decision["signs"]
    assert sol.peak_torque_Nm == pytest.approx(prob.move.torque_limit, rel=1e-6)
    ramps = sum(sol.decision["ramp_times_s"])
    assert bb.move_time_s * (1 - 1e-9) <= sol.move_time_s <= bb.move_time_s + ramps
    assert sol.move_time_s <= rs.move_time_s
    _resimulated_ok(sol, prob)


def test_time_tends_to_bang_bang_as_the_rate_limit_grows(clamp):
    # first order in 1/R: the two end ramps (0 -> Tm and Tm -> 0) cost half their length Tm/R each, the
    # interior ramps, centred on the switches, nothing (their triangles' impulses cancel): t - t_bb ~ Tm/R.
    # Tolerance 10 % on the ratio (the O(1/R^2) terms: 0.9 % at R = 1e5 in benchmarks/bench_s_curve.py).
    prob, bb, _ = clamp
    Tm = prob.move.torque_limit
    gaps = {}
    for R in (1e4, 1e5, 1e6):
        sol = solve(prob.plant, prob.move, "s-curve", robust=1, torque_rate_limit=R)
        assert sol.status == "optimal"
        gaps[R] = sol.move_time_s - bb.move_time_s
    assert gaps[1e4] > gaps[1e5] > gaps[1e6] >= -1e-9 * bb.move_time_s
    for R in (1e5, 1e6):
        assert gaps[R] / (Tm / R) == pytest.approx(1.0, abs=0.1)
    assert gaps[1e6] <= 1e-3 * bb.move_time_s


def test_command_obeys_torque_and_rate_limits_on_samples(clamp):
    # R = 1e4 N*m/s lowers two of the six levels (ramps of 2 Tm would not fit the short arcs)
    prob, _, rs = clamp
    R = 1e4
    sol = solve(prob.plant, prob.move, "s-curve", robust=1, torque_rate_limit=R)
    peak, rate = _sampled_rate(sol.command)
    assert peak <= prob.move.torque_limit * (1 + 1e-9)
    assert rate <= R * (1 + 1e-6)
    assert rate == pytest.approx(R, rel=1e-6)  # the limit binds
    assert sol.checks["torque_rate"]["ok"] and sol.checks["solver"]["converged"]
    assert sol.decision["peak_torque_rate_Nm_s"] == pytest.approx(rate, rel=1e-9)
    assert sol.move_time_s <= rs.move_time_s
    _resimulated_ok(sol, prob)


def test_no_longer_than_the_ramped_sinusoid_at_its_own_rate(clamp):
    # the same jerk: the S-curve's rate limit is the ramped sinusoid's peak |du/dt| (its first-order-hold knots)
    prob, _, rs = clamp
    _, rs_rate = _sampled_rate(rs.command)
    sol = solve(prob.plant, prob.move, "s-curve", robust=1, torque_rate_limit=rs_rate)
    assert sol.status == "optimal"
    assert _sampled_rate(sol.command)[1] <= rs_rate * (1 + 1e-6)
    assert sol.move_time_s <= rs.move_time_s


def test_two_pulse_obeys_the_rate_limit():
    prob = load_problem(CLAMP)
    R = 5e3
    sol = solve(prob.plant, prob.move, "s-curve", structure="two-pulse", torque_rate_limit=R, starts=1)
    assert sol.status == "optimal" and sol.decision["structure"] == "two-pulse"
    peak, rate = _sampled_rate(sol.command)
    assert rate <= R * (1 + 1e-6) and peak <= prob.move.torque_limit * (1 + 1e-9)
    _resimulated_ok(sol, prob)


def test_not_optimal_unless_ipopt_converged(monkeypatch):
    # every S-curve solve reports non-convergence: the design must fail, not return "optimal"
    prob = load_problem(CLAMP)
    orig = ShootingTranscription.solve

    def unconverged(self, data):
        res = orig(self, data)
        if self.front_end.structure_key.startswith("s-curve"):
            return dataclasses.replace(res, success=False, return_status="Maximum_Iterations_Exceeded")
        return res

    monkeypatch.setattr(ShootingTranscription, "solve", unconverged)
    with pytest.raises(SolveError, match="s-curve"):
        solve(prob.plant, prob.move, "s-curve", torque_rate_limit=2e4)


def test_command_checks_catch_violations():
    # a hand-made ramp of 1 N*m over 1 ms (1000 N*m/s) and a peak of 2 N*m, then a 0.5 N*m step to hold_after
    cmd = Command(np.array([0.0, 1e-3, 2e-3]), np.array([0.0, 1.0, 2.0]), "foh", hold_after=1.5)
    c = command_checks(cmd, 1.6949, 2000.0)
    assert c["torque"]["peak_Nm"] == 2.0 and not c["torque"]["ok"]
    assert c["torque_rate"]["peak_Nm_s"] == pytest.approx(1000.0) and c["torque_rate"]["step_after_move_Nm"] == 0.5
    assert not c["torque_rate"]["ok"]  # the step after the move breaks the rate limit
    assert command_checks(dataclasses.replace(cmd, hold_after=2.0), 2.0, 999.0)["torque_rate"]["ok"] is False
    assert command_checks(dataclasses.replace(cmd, hold_after=2.0), 2.0, 1000.0)["torque_rate"]["ok"] is True


def test_solution_file_round_trip_and_warm_start(clamp, tmp_path):
    prob, _, _ = clamp
    sol = solve(prob.plant, prob.move, "s-curve", robust=1, torque_rate_limit=3e4)
    back = load_solution(save_solution(sol, tmp_path / "s.json"))
    assert back.decision == sol.decision and back.front_end_options["torque_rate_limit"] == 3e4
    assert json.loads((tmp_path / "s.json").read_text())["decision"]["structure"] == "bang-bang"
    warm = solve(prob.plant, prob.move, "s-curve", robust=1, torque_rate_limit=3e4, warm_start=back)
    assert warm.stats["warm_start"] == "used" and warm.move_time_s <= sol.move_time_s * (1 + 1e-6)


def test_no_local_optimum_at_robust_order_0():
    # benchmarks/bench_s_curve.py found 4.4506 ms here (bang-bang 3.8816 ms) before the pulse solve kept IPOPT
    # near its bang-bang start (small initial barrier): the gap is again at most the total ramp time
    prob = load_problem(CLAMP)
    bb = solve(prob.plant, prob.move, "bang-bang")
    sol = solve(prob.plant, prob.move, "s-curve")
    assert sol.status == "optimal"
    assert bb.move_time_s * (1 - 1e-9) <= sol.move_time_s <= bb.move_time_s + sum(sol.decision["ramp_times_s"])
