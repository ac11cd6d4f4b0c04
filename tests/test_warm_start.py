"""Solution files round trip exactly; warm starts and Newton re-solves reach the NLP's optimum; CSV at the rate."""

import json
import math

import numpy as np
import pytest

from wb_ocp import LinearWireBonder, Move, load_solution, save_solution, simulate, solve
from wb_ocp import resolve as newton_resolve
from wb_ocp.analysis.report import nominal_plant
from wb_ocp.cli import main
from wb_ocp.errors import ProblemError
from wb_ocp.io import solution_from_dict, solution_to_dict

# Source: thesis Table 7.1/7.3 ascent to loop, 0.2882 rad at 1.15 J (SPEC 4.1); r=1 as in Table 7.7
PLANT = LinearWireBonder(inertia_factor=1.15)
MOVE = Move(start=0.0, end=0.2882)
# Source: the "nearby move": omega +2 %, end angle +1 degree
NEAR_PLANT = PLANT.scaled(omega_scale=1.02)
NEAR_MOVE = MOVE.replace(end=MOVE.end + math.radians(1.0))


@pytest.fixture(scope="module")
def cold():
    return solve(PLANT, MOVE, "bang-bang", robust=1)


@pytest.fixture(scope="module")
def saved(cold, tmp_path_factory):
    path = tmp_path_factory.mktemp("warm") / "ascent.json"
    save_solution(cold, path)
    return path


def test_round_trip_is_exact(cold, saved, tmp_path):
    again = tmp_path / "again.json"
    loaded = load_solution(saved)
    save_solution(loaded, again)
    assert again.read_text() == saved.read_text()  # save -> load -> save: identical JSON
    assert solution_to_dict(solution_from_dict(json.loads(saved.read_text()))) == json.loads(saved.read_text())
    np.testing.assert_array_equal(loaded.command.knots_s, cold.command.knots_s)
    np.testing.assert_array_equal(loaded.command.values, cold.command.values)
    np.testing.assert_array_equal(loaded.node_states, cold.node_states)
    assert loaded.decision == cold.decision and loaded.plant_spec == cold.plant_spec


def test_resimulation_identical(cold, saved):
    loaded = load_solution(saved)
    plant = nominal_plant(cold)
    a, b = simulate(cold, plant), simulate(loaded, nominal_plant(loaded))
    np.testing.assert_array_equal(a.t, b.t)
    np.testing.assert_array_equal(a.x, b.x)  # bit-identical inputs give a bit-identical simulation


@pytest.mark.parametrize("as_path", [False, True])
def test_warm_start_same_optimum(cold, saved, as_path):
    warm = solve(PLANT, MOVE, "bang-bang", robust=1, warm_start=str(saved) if as_path else cold)
    # Source: same NLP, same structure; IPOPT tol 1e-10 -> move time within 1e-9 relative
    assert warm.move_time_s == pytest.approx(cold.move_time_s, rel=1e-9)
    # stage 1 skipped: Newton from the arcs (LTI fast path, issue 11), no LP and no grid stage
    assert [s["stage"] for s in warm.stats["stages"]] == ["bang-bang LTI Newton (6 arcs)"]
    assert warm.iterations <= cold.iterations


def test_warm_start_nearby_move(cold):
    ref = solve(NEAR_PLANT, NEAR_MOVE, "bang-bang", robust=1)
    warm = solve(NEAR_PLANT, NEAR_MOVE, "bang-bang", robust=1, warm_start=cold)
    assert warm.move_time_s == pytest.approx(ref.move_time_s, rel=1e-9)
    assert warm.decision["signs"] == ref.decision["signs"]


def test_newton_resolve_matches_nlp(cold, saved):
    same = newton_resolve(saved)  # a path works too
    assert same.move_time_s == pytest.approx(cold.move_time_s, rel=1e-9)
    ref = solve(NEAR_PLANT, NEAR_MOVE, "bang-bang", robust=1)
    near = newton_resolve(cold, NEAR_PLANT, NEAR_MOVE)
    assert near.status == "newton" and near.stats["end_residual"] <= 1e-12
    # Source: both are the root of the same end conditions with the same 6 arcs; NLP tol 1e-10
    assert near.move_time_s == pytest.approx(ref.move_time_s, rel=1e-9)
    np.testing.assert_allclose(near.switch_times_s, ref.switch_times_s, rtol=1e-8)
    traj = simulate(near, NEAR_PLANT)
    end = traj.at_end()
    assert abs(end[0] - NEAR_MOVE.end) < 1e-9 and abs(end[1]) < 1e-6  # at rest on the target


def test_newton_resolve_refuses_other_front_ends(cold):
    grid = solve(PLANT, MOVE, "bang-bang", robust=0, refine=False)
    with pytest.raises(ProblemError, match="decision.signs"):
        newton_resolve(grid)
    with pytest.raises(ProblemError, match="direction"):
        newton_resolve(cold, move=Move(0.3, 0.0))


@pytest.mark.parametrize("rate", [20000.0, 7777.0])
def test_csv_rows_at_rate(saved, tmp_path, capsys, rate):
    csv = tmp_path / "drive.csv"
    assert main(["export", str(saved), "--csv", str(csv), "--rate", str(rate), "--reference"]) == 0
    lines = csv.read_text().splitlines()
    assert lines[0].startswith("t_s,torque_Nm,position_ref_rad,velocity_ref_rad_s")
    rows = np.array([[float(v) for v in ln.split(",")] for ln in lines[1:]])
    T = load_solution(saved).move_time_s
    n = math.floor(T * rate) + 1
    assert rows.shape == (n, 4)
    np.testing.assert_allclose(rows[:, 0], np.arange(n) / rate, rtol=1e-11, atol=0)  # times k / rate
    assert np.all(np.abs(rows[:, 1]) <= MOVE.torque_limit * (1 + 1e-12))


def test_warm_start_from_another_plant_kind_is_ignored_and_said():
    # issue 12 item 4: a linear-model solution seeding the nonlinear plant ended "optimal" at a longer
    # time with fewer switches; now it is ignored (the design is solved cold, with every check) and
    # the stats say why. Source of the expected answer: the cold solve of the same move.
    import math

    from wb_ocp import NonlinearWireBonder

    move = Move(math.radians(6.6), math.radians(30.3))
    linear = solve(LinearWireBonder(inertia_factor=1.3), move, "bang-bang")
    cold = solve(NonlinearWireBonder(), move, "bang-bang")
    seeded = solve(NonlinearWireBonder(), move, "bang-bang", warm_start=linear)
    assert seeded.stats["warm_start"].startswith("ignored: designed on plant kind 'wire-bonder-linear'")
    assert seeded.move_time_s == pytest.approx(cold.move_time_s, rel=1e-9)
    assert seeded.switch_times_s == pytest.approx(cold.switch_times_s, rel=1e-6)
    again = solve(NonlinearWireBonder(), move, "bang-bang", warm_start=cold)
    assert again.stats["warm_start"] == "used"


def test_rescaled_durations_stretch_by_the_rigid_body_times():
    """newton.rescaled_durations: the same move gives the durations back unchanged; another move scales them by
    the ratio of the rigid-body minimum times (baselines.rigid_body.time_from_amplitude, eq. 6.13/6.14) of
    the two moves on the plant's rigid body."""
    from wb_ocp.baselines.rigid_body import time_from_amplitude
    from wb_ocp.front_ends.bang_bang.newton import rescaled_durations

    plant = LinearWireBonder()
    old, new = Move(math.radians(30.3), 0.0), Move(math.radians(30.3), math.radians(-1.0))
    d = np.array([3.0e-3, 0.2e-3, 0.3e-3, 3.0e-3])
    np.testing.assert_array_equal(rescaled_durations(d, plant, old, old), d)
    rb = plant.rigid_body()
    ratio = (time_from_amplitude(new.amplitude, new.design_torque_limit, rb.inertia, rb.damping).move_time_s
             / time_from_amplitude(old.amplitude, old.design_torque_limit, rb.inertia, rb.damping).move_time_s)
    assert ratio > 1.0
    np.testing.assert_allclose(rescaled_durations(d, plant, old, new), d * ratio, rtol=1e-15)
