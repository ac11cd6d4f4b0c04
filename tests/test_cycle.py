"""The bond cycle (issue 5 must-shows): it closes, each saved move lands, the cycle time is the stated sum.

The module fixture designs the cycle of ``problems/bond_cycle.toml`` on the linear model *with the
amplifier lag* (exact discretisation, a few seconds) with robust order 1 instead of the file's
2 (for speed), judged on its own design model; the nonlinear in-the-loop cycle with
robust order 2 is exercised by ``test_demo.py``.
"""

import json
import math

import numpy as np
import pytest

from tests.conftest import PROBLEMS
from wb_ocp.analysis import evaluate
from wb_ocp.cli import main
from wb_ocp.cycle import cycle_plants, evaluate_cycle, gravity_compensated, solve_cycle
from wb_ocp.errors import ProblemError
from wb_ocp.io import load_problem, load_solution
from wb_ocp.ocp.problem import Cycle
from wb_ocp.plants import LinearWireBonder, NonlinearWireBonder

NAMES = ["descent_first_bond", "ascent_loop", "descent_second_bond", "ascent_clamp", "rise_reset"]


@pytest.fixture(scope="module")
def problem():
    return load_problem(PROBLEMS / "bond_cycle.toml")


@pytest.fixture(scope="module")
def linear_cycle_own(problem):
    plants = cycle_plants(problem.plant, problem.cycle, "linear")
    seen = []
    res = solve_cycle(problem.plant, problem.cycle, plants=plants, robust=1, workers=2,
                      progress=lambda k, n, cm: seen.append((k, n)))
    res.meta["progress"] = seen
    return res


def test_problem_file(problem):
    # Source: SPEC 4.2 waypoints (deg) and dwell total (thesis Table 7.7)
    c = problem.cycle
    assert np.degrees(c.waypoints) == pytest.approx([30.3, 0.0, 16.5, 0.0, 6.6, 30.3], abs=1e-12)
    assert c.dwell_total_s == pytest.approx(0.1608, abs=1e-12)
    assert list(c.names) == NAMES
    assert isinstance(problem.plant, NonlinearWireBonder) and problem.plant.amplifier_lag
    assert isinstance(problem.evaluation_plant, NonlinearWireBonder) and problem.evaluation_plant.amplifier_lag
    assert problem.robust == 2 and problem.scenarios == ()
    # the scenario variant: three omega plants share each command
    sc = load_problem(PROBLEMS / "bond_cycle_scenarios.toml")
    assert {s["omega_scale"] for s in sc.scenarios} == {0.95, 1.05} and sc.robust == 0
    assert sc.cycle.waypoints == c.waypoints


def test_cycle_closes(linear_cycle_own):
    res = linear_cycle_own
    assert res.cycle.closed
    moves = [m.solution.move for m in res.moves]
    assert [m.name for m in moves] == NAMES
    for a, b in zip(moves[:-1], moves[1:]):
        assert a.end == b.start
    assert moves[-1].end == moves[0].start
    assert [m.index for m in res.moves] == [1, 2, 3, 4, 5]


def test_cycle_time_is_the_stated_sum(linear_cycle_own):
    res = linear_cycle_own
    d = res.to_dict()
    total = sum(m["move_time_s"] for m in d["moves"]) + sum(m["settling_time_s"] for m in d["moves"]) + 0.1608
    assert d["cycle_time_s"] == pytest.approx(total, rel=1e-12)
    # the timeline adds up to the same
    end = max(s + dur for _, _, s, dur in res.timeline())
    assert end == pytest.approx(res.cycle_time_s, rel=1e-12)


def test_saved_moves_land_resimulated(linear_cycle_own, tmp_path):
    res = linear_cycle_own
    paths = res.save(tmp_path)
    assert [p.name for p in paths] == [f"{i}_{n}.json" for i, n in enumerate(NAMES, start=1)]
    for m, path in zip(res.moves, paths):
        sol = load_solution(path)
        plant = m.design_plant  # the linear model with the lag, this move's averaged inertia
        rep, _ = evaluate(sol, plant)  # independent re-simulation (scipy DOP853)
        assert abs(rep.end_position_error) < 1e-6, m.name
        assert rep.residual_vibration_m_s2 <= sol.move.vibration_limit, m.name
        assert math.isclose(sol.move_time_s, m.move_time_s)


def test_progress_and_reevaluation(linear_cycle_own):
    res = linear_cycle_own
    assert res.meta["progress"] == [(k, 5) for k in range(1, 6)]
    # without an evaluation plant each move is judged on its design model; re-evaluating reproduces it
    again = evaluate_cycle(res, res.moves[0].design_plant)
    assert again[0].residual_vibration_m_s2 == pytest.approx(res.moves[0].report.residual_vibration_m_s2,
                                                             rel=1e-6, abs=1e-6)


def test_gravity_compensation_adds_the_hold_torque():
    # a linear-model command on the nonlinear plant gets the gravity torque along the planned angle
    from wb_ocp.analysis import simulate
    from wb_ocp.design import solve
    from wb_ocp.ocp import Move

    lin = LinearWireBonder(inertia_factor=1.15)
    sol = solve(lin, Move(0.0, math.radians(16.5), name="ascent_loop"), robust=1)
    nl = NonlinearWireBonder()
    cmd = gravity_compensated(sol, lin, nl)
    assert cmd.hold_after == pytest.approx(nl.hold_input(sol.move.end), rel=1e-12)
    assert cmd.hold_before == pytest.approx(nl.hold_input(sol.move.start), rel=1e-12)
    plan = simulate(sol, lin, after_s=0.0)
    mid = 0.5 * (cmd.knots_s[:-1] + cmd.knots_s[1:])
    theta = np.interp(mid, plan.t, plan.position)
    extra = cmd.torque(mid) - sol.command.torque(mid)
    assert extra == pytest.approx([nl.hold_input(th) for th in theta], rel=1e-9, abs=1e-12)
    assert gravity_compensated(sol, lin, lin) is sol.command  # same plant: unchanged


def test_bad_cycle_input():
    with pytest.raises(ProblemError, match="cycle"):
        solve_cycle(LinearWireBonder(), None)
    with pytest.raises(ProblemError, match="warm_start"):
        c = Cycle.build([0.1, 0.0, 0.1], ["a", "b"])
        solve_cycle(LinearWireBonder(), c, warm_start=[None])


@pytest.fixture(scope="module")
def quick_problem_file(tmp_path_factory):
    """bond_cycle.toml with robust order 1 instead of 2, for a quick CLI run."""
    text = (PROBLEMS / "bond_cycle.toml").read_text()
    assert "robust = 2" in text
    text = text.replace("robust = 2", "robust = 1")
    path = tmp_path_factory.mktemp("cycle") / "bond_cycle_quick.toml"
    path.write_text(text)
    return path


def test_cli_cycle_json(quick_problem_file, tmp_path, capsys):
    rc = main(["cycle", str(quick_problem_file), "--plant", "linear", "--json", "--out", str(tmp_path)])
    assert rc == 0
    cap = capsys.readouterr()
    out = json.loads(cap.out)
    assert cap.err == ""  # --json: no progress bar
    assert [m["move"] for m in out["moves"]] == NAMES
    for k in ("status", "move_time_s", "switch_times_s", "peak_torque_Nm", "residual_vibration_m_s2",
              "solve_time_s", "iterations", "front_end", "plant", "settling_time_s"):
        assert all(k in m for m in out["moves"]), k
    assert out["evaluation_plant"] == "wire-bonder-nonlinear+lag"  # [evaluation] plant of the file
    assert out["cycle_time_s"] == pytest.approx(
        sum(m["move_time_s"] + m["settling_time_s"] for m in out["moves"]) + 0.1608, rel=1e-12)
    assert sorted(p.name for p in tmp_path.iterdir()) == [f"{i}_{n}.json" for i, n in enumerate(NAMES, start=1)]
    # warm start from the directory reproduces the move times
    rc = main(["cycle", str(quick_problem_file), "--plant", "linear", "--json", "--warm-start", str(tmp_path)])
    again = json.loads(capsys.readouterr().out)
    assert rc == 0
    for a, b in zip(out["moves"], again["moves"]):
        assert b["move_time_s"] == pytest.approx(a["move_time_s"], rel=1e-6)


def test_cli_cycle_threads(quick_problem_file, tmp_path, capsys):
    # --threads 1 and 2 design the same moves (the thread count changes no number); 0 is refused, naming the flag
    outs = []
    for n in ("1", "2"):
        assert main(["cycle", str(quick_problem_file), "--plant", "linear", "--json", "--threads", n]) == 0
        outs.append(json.loads(capsys.readouterr().out))
    assert [m["move_time_s"] for m in outs[0]["moves"]] == [m["move_time_s"] for m in outs[1]["moves"]]
    assert [m["switch_times_s"] for m in outs[0]["moves"]] == [m["switch_times_s"] for m in outs[1]["moves"]]
    assert main(["cycle", str(quick_problem_file), "--threads", "0", "--out", str(tmp_path / "o")]) == 2
    assert "--threads: must be an integer >= 1, got 0" in capsys.readouterr().err
    assert not (tmp_path / "o").exists()  # refused before any design: nothing written


def test_cli_cycle_workers(quick_problem_file, tmp_path, capsys):
    # --workers 2 designs the moves in two processes: the same move times and switch times as in this process
    # (the designs are deterministic; the processes only run them side by side); bad values are refused, naming
    # the flag, before any design
    outs = []
    for extra in ([], ["--workers", "2"]):
        assert main(["cycle", str(quick_problem_file), "--plant", "linear", "--json", *extra]) == 0
        outs.append(json.loads(capsys.readouterr().out))
    assert [m["move_time_s"] for m in outs[0]["moves"]] == [m["move_time_s"] for m in outs[1]["moves"]]
    assert [m["switch_times_s"] for m in outs[0]["moves"]] == [m["switch_times_s"] for m in outs[1]["moves"]]
    for bad in ("0", "two", "65"):
        assert main(["cycle", str(quick_problem_file), "--workers", bad, "--out", str(tmp_path / "o")]) == 2
        assert f"--workers: must be an integer in 1..64 or 'auto', got '{bad}'" in capsys.readouterr().err
    assert main(["cycle", str(quick_problem_file), "--workers", "2", "--threads", "2"]) == 2
    assert "give one of them" in capsys.readouterr().err
    assert not (tmp_path / "o").exists()


def test_cli_cycle_needs_a_cycle(capsys):
    rc = main(["cycle", str(PROBLEMS / "thesis" / "ascent_loop.toml"), "--json"])
    assert rc == 2
    assert "[cycle]" in capsys.readouterr().err
