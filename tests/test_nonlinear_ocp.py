"""Minimum-time OCP directly on the nonlinear slider-crank plant (issue 3 must-shows).

Every design is re-simulated with scipy DOP853 (``wb_ocp.analysis.evaluate``), not with the
OCP's own RK4 steps.
"""

import csv
import json
import math

import numpy as np
import pytest

from wb_ocp.analysis import evaluate
from wb_ocp.cli import main
from wb_ocp.design import solve, solve_problem
from wb_ocp.errors import ProblemError
from wb_ocp.io import load_problem, load_solution, loads_problem, save_solution
from wb_ocp.ocp import Move, MultipleShooting
from wb_ocp.plants import NonlinearWireBonder

MOVES = ["descent_first_bond", "ascent_loop", "descent_second_bond", "ascent_clamp", "rise_reset"]
#: Source: SPEC 4.2, the closed bond cycle on the nonlinear plant (crank angle, degrees).
CYCLE_DEG = [30.3, 0.0, 16.5, 0.0, 6.6, 30.3]
#: Issue 3: the re-simulated end angle within this of the target (rad), residual within the limit.
END_TOL_RAD = 2e-4


@pytest.fixture(scope="module")
def designs():
    from tests.conftest import PROBLEMS

    out = {}
    for name in MOVES:
        prob = load_problem(PROBLEMS / "nonlinear" / f"{name}.toml")
        for r in (0, 1):
            out[name, r] = (prob, solve_problem(prob, robust=r))
    return out


@pytest.fixture(scope="module")
def robust_design():
    from tests.conftest import PROBLEMS

    prob = load_problem(PROBLEMS / "nonlinear" / "descent_first_bond_robust.toml")
    return prob, solve_problem(prob)


def test_problem_files_close_the_bond_cycle(problems_dir):
    for i, name in enumerate(MOVES):
        prob = load_problem(problems_dir / "nonlinear" / f"{name}.toml")
        assert isinstance(prob.plant, NonlinearWireBonder)
        # Source: SPEC 4.2 waypoints; exact up to the degree-to-radian conversion
        assert prob.move.start == pytest.approx(math.radians(CYCLE_DEG[i]), abs=1e-15)
        assert prob.move.end == pytest.approx(math.radians(CYCLE_DEG[i + 1]), abs=1e-15)


@pytest.mark.parametrize("name", MOVES)
@pytest.mark.parametrize("robust", [0, 1])
def test_nonlinear_move_resimulated(designs, name, robust):
    prob, sol = designs[name, robust]
    plant = prob.plant
    assert sol.status == "optimal"
    rep, traj = evaluate(sol, plant)
    assert abs(rep.end_position_error) <= END_TOL_RAD
    assert rep.residual_vibration_m_s2 <= prob.move.vibration_limit
    assert np.max(np.abs(sol.command.values)) <= prob.move.torque_limit * (1 + 1e-12)
    # ends at rest with the gravity hold torque (not 0)
    assert sol.command.hold_after == pytest.approx(plant.hold_input(prob.move.end), rel=1e-12)
    assert sol.command.hold_after != 0.0
    lo, hi = plant.position_range()
    assert lo <= traj.position.min() and traj.position.max() <= hi


@pytest.mark.parametrize("name", MOVES)
def test_nonlinear_move_times(designs, name):
    from wb_ocp.baselines.rigid_body import time_from_amplitude

    prob, s0 = designs[name, 0]
    _, s1 = designs[name, 1]
    rb = prob.plant.rigid_body()  # J1 >= J everywhere: a lower bound
    bound = time_from_amplitude(prob.move.amplitude, prob.move.torque_limit, rb.inertia, rb.damping).move_time_s
    assert bound < s0.move_time_s < s1.move_time_s


def test_robust_scenarios_within_limit_at_every_scenario(robust_design):
    prob, sol = robust_design
    assert [sc["omega_scale"] for sc in prob.scenarios] == [0.95, 1.05]
    assert sol.status == "optimal"
    assert len(sol.scenario_specs) == 3
    for w in (0.95, 1.0, 1.05):  # edges included
        rep, _ = evaluate(sol, prob.plant.scaled(omega_scale=w))
        assert rep.residual_vibration_m_s2 <= prob.move.vibration_limit, w
        assert abs(rep.end_position_error) <= END_TOL_RAD


def test_omega_scenarios_leave_out_the_rigid_end_rows_they_repeat(robust_design):
    # A series mode never acts back on the crank, so an omega/zeta scenario lands where the nominal lands and its
    # rows that must vanish (the left eigenvectors of the rigid modes) are the nominal's: repeated, they made the
    # constraint Jacobian rank-deficient, and IPOPT on the 10 arcs stopped "Solved_To_Acceptable_Level" after 41
    # iterations (3000 without converging with OpenBLAS's Prescott kernels). Sources: the rows of each scaled plant's
    # own linearisation (numpy's eigendecomposition) against the nominal's, to 1e-9; the move time of the design with
    # the rows repeated, 7.976278580715774 ms (measured 2026-12-21, Haswell kernels), to 1e-9
    from wb_ocp.ocp.constraints import modal_rows
    from wb_ocp.ocp.context import make_context
    from wb_ocp.plants import LinearWireBonder

    prob, sol = robust_design
    arcs = [st for st in sol.stats["stages"] if "arcs" in st["stage"]]
    assert arcs[-1]["return_status"] == "Solve_Succeeded"
    assert sol.move_time_s == pytest.approx(7.976278580715774e-3, rel=1e-9)
    ctx = make_context(prob.plant, prob.move, robust=0, scenarios=prob.scenarios)
    assert ctx.implied_rigid_end == (False, True, True)
    for plant in (NonlinearWireBonder(amplifier_lag=True).robustified(1), LinearWireBonder(amplifier_lag=True)):
        target = plant.rest_state(0.2)

        def rigid_rows(p, target=target):
            return [r / r[np.argmax(np.abs(r))] for r in modal_rows(*p.linearization(target))[0]]

        r0 = rigid_rows(plant)
        for sc in ({"omega_scale": 1.05}, {"omega_scale": 0.95, "zeta_scale": 0.8}):
            r1 = rigid_rows(plant.scaled(**sc))
            assert len(r1) == len(r0) >= 2
            for r in r1:
                assert min(np.abs(r - q).max() for q in r0) <= 1e-9
        assert plant.series_modes


def test_robust_scenarios_beat_robust_order_one_at_the_edges(designs, robust_design):
    # the r = 1 design rings far above the limit at omega +-5 %; the scenario design does not
    prob, sol = robust_design
    _, s1 = designs["descent_first_bond", 1]
    off = prob.plant.scaled(omega_scale=1.05)
    assert evaluate(s1, off)[0].residual_vibration_m_s2 > prob.move.vibration_limit
    assert evaluate(sol, off)[0].residual_vibration_m_s2 <= prob.move.vibration_limit


ROBUST_TEXT = """
[plant]
kind = "wire-bonder-nonlinear"
[move]
unit = "deg"
start = 30.3
end = 0.0
[robustness]
{table}
"""


@pytest.mark.parametrize("table,key", [
    ("omega_scale = []", "robustness.omega_scale"),
    ("omega_scale = [0.95, -1.0]", "robustness.omega_scale[1]"),
    ("omega_scale = [3.0]", "robustness.omega_scale"),
    ('zeta_scale = "1.1"', "robustness.zeta_scale"),
    ("omega_scael = [1.05]", "omega_scael"),
    ('omega_scale = [0.95]\ncombine = "all"', "robustness.combine"),
])
def test_bad_robustness_tables_rejected(table, key):
    with pytest.raises(ProblemError, match=key.replace("[", r"\[").replace("]", r"\]")):
        loads_problem(ROBUST_TEXT.format(table=table))


def test_vibration_budget_shortens_nonlinear_move(designs):
    prob, rest = designs["descent_first_bond", 0]
    budget = 5.0
    sol = solve(prob.plant, prob.move.replace(vibration_budget=budget), transcription=prob.transcription)
    assert sol.move_time_s < rest.move_time_s
    rep, _ = evaluate(sol, prob.plant)
    # the budget is linearised at the target: allow 5 % for the nonlinearity and the integrator
    assert rep.residual_vibration_m_s2 <= 1.05 * budget
    assert abs(rep.end_position_error) <= END_TOL_RAD


def test_terminal_velocity_on_nonlinear_plant(designs):
    # arrive at the bond surface turning at the search velocity, the mode in its quasi-steady lag
    prob, rest = designs["descent_first_bond", 0]
    v = -2.0  # rad/s, descent: theta decreasing
    plant = prob.plant
    sol = solve(plant, prob.move.replace(terminal_velocity=v), transcription=prob.transcription)
    assert sol.move_time_s < rest.move_time_s
    assert sol.command.hold_after == pytest.approx(plant.moving_input(prob.move.end, v), rel=1e-12)
    rep, traj = evaluate(sol, plant, after_s=2e-3)
    assert abs(rep.end_position_error) <= END_TOL_RAD
    # Source: the design's own end condition theta_dot = v; 1e-6 relative for the integrators
    assert rep.end_velocity == pytest.approx(v, rel=1e-6)
    assert rep.residual_vibration_m_s2 <= prob.move.vibration_limit
    x_end = traj.at_end()
    assert x_end[2:4] == pytest.approx(plant.moving_state(prob.move.end, v)[2:4], abs=1e-4)


def test_moving_state_is_steady_in_the_crank():
    plant = NonlinearWireBonder().robustified(1)
    x = plant.moving_state(0.3, 5.0)
    xdot = np.array(plant.ode(x, plant.moving_input(0.3, 5.0))).ravel()
    assert x[:2] == pytest.approx([0.3, 5.0], abs=1e-15)
    assert abs(xdot[1]) < 1e-9  # theta_dd = 0 under the moving input


def test_mapped_and_inlined_graphs_agree():
    # the mapped MX graph (default) and the inlined SX graph are the same NLP
    plant, move = NonlinearWireBonder(), Move(0.0, math.radians(6.6))
    t = [solve(plant, move, transcription=MultipleShooting(20, 4, 2, graph=g)).move_time_s for g in ("map", "inline")]
    assert t[0] == pytest.approx(t[1], rel=1e-8)


def test_linear_design_evaluated_on_nonlinear_plant_by_cli(tmp_path, capsys, problems_dir):
    prob = load_problem(problems_dir / "thesis" / "descent_first_bond.toml")
    sol = solve_problem(prob)
    path = save_solution(sol, tmp_path / "linear.json")
    capsys.readouterr()
    assert main(["simulate", str(path), "--plant", "nonlinear", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["evaluation_plant"] == "wire-bonder-nonlinear"
    assert out["plant"] == "wire-bonder-linear"
    rep, _ = evaluate(sol, NonlinearWireBonder())
    assert out["residual_vibration_m_s2"] == pytest.approx(rep.residual_vibration_m_s2, rel=1e-9)
    assert out["end_position_error"] == pytest.approx(rep.end_position_error, rel=1e-9)
    assert "settling_time_s" in out
    assert main(["simulate", str(path), "--plant", "nonlinear", "--omega-scale", "1.05", "--json"]) == 0
    off = json.loads(capsys.readouterr().out)
    rep_off, _ = evaluate(sol, NonlinearWireBonder(omega_scale=1.05))
    assert off["residual_vibration_m_s2"] == pytest.approx(rep_off.residual_vibration_m_s2, rel=1e-9)


def test_export_nonlinear_solution(tmp_path, capsys, designs):
    prob, sol = designs["ascent_loop", 1]
    path = save_solution(sol, tmp_path / "nl.json")
    back = load_solution(path)
    assert back.command.hold_after == sol.command.hold_after
    capsys.readouterr()
    rate = 20000.0
    out_csv = tmp_path / "nl.csv"
    assert main(["export", str(path), "--csv", str(out_csv), "--rate", str(rate), "--json"]) == 0
    info = json.loads(capsys.readouterr().out)
    hold = prob.plant.hold_input(prob.move.end)
    assert info["hold_torque_after_Nm"] == pytest.approx(hold, rel=1e-12)
    with open(out_csv, newline="") as f:
        rows = list(csv.reader(f))
    assert rows[0] == ["t_s", "torque_Nm"]
    t = np.array([float(r[0]) for r in rows[1:]])
    u = np.array([float(r[1]) for r in rows[1:]])
    assert len(t) == info["rows"]
    # samples end at the move's end: the drive holds the gravity torque afterwards
    assert t[-1] <= sol.move_time_s < t[-1] + 1 / rate
    assert np.max(np.abs(u)) <= prob.move.torque_limit * (1 + 1e-12)
