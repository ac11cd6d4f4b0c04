"""Export that is what the drive runs (issue 10 part 2; SPEC 8).

Expectations are computed here independently of ``wb_ocp.analysis.drive``: period means by
scipy ``quad`` and playback by an exact zero-order-hold propagation (scipy ``expm``,
``tests/drive_common.py``), while wb_ocp plays tables with scipy DOP853.
"""

import csv
import json
import math
from types import SimpleNamespace

import numpy as np
import pytest
from scipy.integrate import quad

from tests.drive_common import DESCENT, lsq_solution, play_zoh
from wb_ocp.analysis.drive import MAX_ROWS, drive_table, period_means, play_table
from wb_ocp.cli import main
from wb_ocp.command import Command
from wb_ocp.design import solve_problem
from wb_ocp.errors import ProblemError
from wb_ocp.io import export_csv, load_problem, save_solution
from wb_ocp.ocp.problem import Move
from wb_ocp.plants import from_spec


@pytest.fixture(scope="module")
def robust_descent(tmp_path_factory):
    """The issue's case: the continuous robust (order 1) bang-bang of the thesis descent."""
    path = tmp_path_factory.mktemp("drive") / "d.json"
    assert main(["solve", str(DESCENT), "--robust", "1", "--out", str(path), "--quiet"]) == 0
    return path


@pytest.fixture(scope="module")
def sampled(tmp_path_factory):
    """A design exact on the 20 kHz grid (thesis least squares, Ts = 50 us, 10 % reserve)."""
    sol = lsq_solution(20000.0, 0.1)
    return sol, save_solution(sol, tmp_path_factory.mktemp("drive") / "lsq.json")


def _rows(path):
    with open(path, newline="") as f:
        r = list(csv.reader(f))
    return r[0], np.array([[float(v) for v in row] for row in r[1:]])


def test_continuous_design_at_10khz_is_not_fine(robust_descent, tmp_path, capsys):
    from wb_ocp.io import load_solution

    out = tmp_path / "d.csv"
    capsys.readouterr()
    assert main(["export", str(robust_descent), "--csv", str(out), "--rate", "10000", "--json"]) == 0
    cap = capsys.readouterr()
    info = json.loads(cap.out)
    for k in ("rows", "rate_hz", "hold_after", "move_time_s", "residual_vibration_m_s2", "end_position_error",
              "at_rest", "within_limit"):
        assert k in info
    assert info["within_limit"] is False and info["at_rest"] is False
    assert "warning" in cap.err and "10000 Hz" in cap.err

    sol = load_solution(robust_descent)
    T, rate = sol.move_time_s, 10000.0
    n = math.ceil(T * rate)
    assert info["rows"] == n and info["move_time_s"] == pytest.approx(n / rate, rel=1e-15)
    # independent period means: quad over each period, the command extended by hold_after (0)
    knots = sol.command.knots_s
    means = np.array([quad(lambda t: float(sol.command.torque(np.array([t]))[0]), k / rate, (k + 1) / rate,
                           points=[x for x in knots if k / rate < x < (k + 1) / rate] or None, limit=200)[0] * rate
                      for k in range(n)])
    head, rows = _rows(out)
    assert head == ["t_s", "torque_Nm"]
    np.testing.assert_allclose(rows[:, 0], np.arange(n) / rate, rtol=1e-15, atol=0)
    np.testing.assert_allclose(rows[:, 1], means, rtol=0, atol=1e-12 * 1.6949)
    # independent exact ZOH playback on the nominal design plant
    plant = from_spec({**sol.plant_spec, "robust_order": 0})
    x_end, resid = play_zoh(plant, means, rate, plant.rest_state(sol.move.start))
    # Source: this exact propagation; 0.5 % covers DOP853's 64 output points per mode period
    assert info["residual_vibration_m_s2"] == pytest.approx(resid, rel=5e-3)
    assert info["end_position_error"] == pytest.approx(x_end[plant.position_index] - sol.move.end, rel=1e-6, abs=1e-12)
    assert resid > 2 * sol.move.vibration_limit  # measured ~22 m/s^2
    # the issue's ~340 m/s^2 (Source: issue 10 table) is the old point-sampled table; the impulse-
    # preserving rows ring less but still far above the limit
    _, resid_point = play_zoh(plant, sol.command.torque(np.arange(n) / rate), rate, plant.rest_state(sol.move.start))
    assert 250 < resid_point < 400
    assert resid < resid_point / 5


def test_impulse_preserved_zoh_and_foh():
    # Source: sum(rows) Ts = int_0^{N Ts} u dt with u extended by hold_after (exact integrals below)
    rng = np.random.default_rng(7)
    knots = np.concatenate([[0.0], np.cumsum(rng.uniform(1e-5, 4e-4, 37))])
    for hold in ("zoh", "foh"):
        vals = rng.uniform(-1.7, 1.7, knots.size - (hold == "zoh"))
        cmd = Command(knots, vals, hold, hold_after=0.37)
        h = np.diff(knots)
        integral = float(np.sum(vals * h) if hold == "zoh" else np.sum(0.5 * (vals[1:] + vals[:-1]) * h))
        for rate in (10000.0, 7777.0, 123456.0):
            n = math.ceil(cmd.duration_s * rate)
            rows = period_means(cmd, rate, n)
            expected = integral + 0.37 * (n / rate - cmd.duration_s)
            assert np.sum(rows) / rate == pytest.approx(expected, rel=1e-12), (hold, rate)
            # and each row lies within the command's range on its period (a mean, not a point)
            assert np.all(rows <= max(vals.max(), 0.37) + 1e-12) and np.all(rows >= min(vals.min(), 0.37) - 1e-12)


def test_design_rate_exports_exactly_the_designed_samples(sampled, tmp_path, capsys):
    sol, path = sampled
    out = tmp_path / "s.csv"
    capsys.readouterr()
    assert main(["export", str(path), "--csv", str(out), "--json"]) == 0  # no --rate: the design rate
    cap = capsys.readouterr()
    info = json.loads(cap.out)
    assert cap.err == ""
    head, rows = _rows(out)
    assert rows.shape == (sol.command.values.size, 2)
    assert np.array_equal(rows[:, 1], sol.command.values)  # bit for bit
    assert info["resampled"] is False and info["rate_hz"] == 20000.0 and info["rows"] == sol.command.values.size
    # the same rows land at rest (independent exact propagation; the least squares lands to ~1e-12)
    plant = from_spec(sol.plant_spec)
    x_end, resid = play_zoh(plant, rows[:, 1], 20000.0, plant.rest_state(sol.move.start))
    assert np.max(np.abs(x_end - plant.rest_state(sol.move.end))) < 1e-9
    assert resid < 1e-6
    assert info["within_limit"] is True and info["at_rest"] is True
    assert info["residual_vibration_m_s2"] < 1e-3  # DOP853 at rtol 1e-10 on a ~1000 m/s^2 move
    # the same rate given explicitly is the same table
    assert main(["export", str(path), "--csv", str(out), "--rate", "20000"]) == 0
    assert np.array_equal(_rows(out)[1], rows)


def test_rate_mismatch_needs_resample(sampled, tmp_path, capsys):
    sol, path = sampled
    out = tmp_path / "m.csv"
    capsys.readouterr()
    assert main(["export", str(path), "--csv", str(out), "--rate", "10000"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "10000 Hz" in err[0] and "20000 Hz" in err[0] and "--resample" in err[0]
    assert not out.exists()
    assert main(["export", str(path), "--csv", str(out), "--rate", "10000", "--resample", "--json"]) == 0
    info = json.loads(capsys.readouterr().out)
    assert info["resampled"] is True and info["design_rate_hz"] == 20000.0
    assert info["rows"] == math.ceil(sol.move_time_s * 10000 - 1e-9)
    # pairs of 50 us samples averaged: each 10 kHz row is the mean of two designed samples
    v = np.append(sol.command.values, 0.0)
    pairs = 0.5 * (v[0::2][: info["rows"]] + v[1::2][: info["rows"]])
    np.testing.assert_allclose(_rows(out)[1][:, 1], pairs, rtol=0, atol=1e-14)


@pytest.mark.parametrize("rate", ["0", "-5", "nan", "inf", "200", "2e12"])
def test_bad_rates_exit_2_one_line(robust_descent, tmp_path, capsys, rate):
    out = tmp_path / "bad.csv"
    capsys.readouterr()
    assert main(["export", str(robust_descent), "--csv", str(out), "--rate", rate]) == 2
    cap = capsys.readouterr()
    err = cap.err.strip().splitlines()
    assert len(err) == 1 and "--rate" in err[0] and "Traceback" not in cap.err and cap.out == ""
    assert not out.exists()


def test_row_bounds_and_missing_rate(robust_descent, capsys):
    from wb_ocp.io import load_solution

    sol = load_solution(robust_descent)
    T = sol.move_time_s
    with pytest.raises(ProblemError, match="rate: .*need at least 3"):
        drive_table(sol, 1.9 / T)
    assert drive_table(sol, 3.0 / T).rows == 3
    with pytest.raises(ProblemError, match=f"rate: .*at most {MAX_ROWS}"):
        drive_table(sol, (MAX_ROWS + 1.5) / T)
    with pytest.raises(ProblemError, match="rate: required for a continuous design"):
        drive_table(sol)
    assert main(["export", str(robust_descent), "--csv", "/tmp/never.csv"]) == 2
    assert "--rate: required" in capsys.readouterr().err


def test_api_export_and_verdict_on_a_given_plant(sampled, tmp_path):
    sol, _ = sampled
    table = drive_table(sol)
    path = export_csv(sol, tmp_path / "api.csv", reference=True)
    head, rows = _rows(path)
    assert head == ["t_s", "torque_Nm", "position_ref_rad", "velocity_ref_rad_s"]
    assert np.array_equal(rows[:, 1], table.values)
    # the reference at t_k is the design plant's state there (independent exact propagation)
    plant = from_spec(sol.plant_spec)
    x_k, _ = play_zoh(plant, table.values[:50], 20000.0, plant.rest_state(sol.move.start), after_s=0.0)
    assert rows[50, 2] == pytest.approx(x_k[plant.position_index], abs=1e-9)
    # judged on a plant with a 5 % stiffer mode the same rows ring (the design is not robust)
    off = play_table(table, sol, from_spec({**sol.plant_spec, "omega_scale": 1.05}))
    assert off.within_limit is False and off.residual_vibration_m_s2 > sol.move.vibration_limit
    # a tolerance is configurable and checked
    err = abs(play_table(table, sol).end_position_error)
    assert 0 < err < 1e-12 and play_table(table, sol, position_tol=err / 2).within_limit is False
    with pytest.raises(ProblemError, match="position_tol"):
        play_table(table, sol, position_tol=-1.0)


def test_force_plant_header(tmp_path):
    # a force-driven LTI plant: the column is force_N (the old docstring always said torque_Nm)
    prob = load_problem(DESCENT.parent.parent / "two_mass.toml")
    sol = SimpleNamespace(command=Command(np.array([0.0, 1e-3, 2e-3]), np.array([1.0, -1.0]), "zoh"),
                          move=Move(0.0, 1e-3, torque_limit=2.0),
                          plant_spec=prob.plant.spec())
    head, rows = _rows(export_csv(sol, tmp_path / "f.csv", 5000.0))
    assert head == ["t_s", "force_N"] and rows.shape == (10, 2)


def test_nonlinear_design_holds_gravity_after_the_table(tmp_path, capsys):
    # the nonlinear plant holds the gravity torque after the move: the table's last row averages
    # the command's tail with it, and the verdict is played on the nonlinear plant itself
    import dataclasses

    from scipy.integrate import solve_ivp

    from tests.conftest import PROBLEMS

    prob = load_problem(PROBLEMS / "nonlinear" / "ascent_clamp.toml")
    sol = solve_problem(prob, robust=0)
    path = save_solution(sol, tmp_path / "nl.json")
    rate = 20000.0
    capsys.readouterr()
    assert main(["export", str(path), "--csv", str(tmp_path / "nl.csv"), "--rate", str(rate), "--json"]) == 0
    info = json.loads(capsys.readouterr().out)
    hold = prob.plant.hold_input(prob.move.end)
    assert hold != 0 and info["hold_after"] == pytest.approx(hold, rel=1e-12)
    n = math.ceil(sol.move_time_s * rate)
    rows = _rows(tmp_path / "nl.csv")[1][:, 1]
    assert rows.size == n == info["rows"]
    c = sol.command
    integral = float(np.sum(c.values * np.diff(c.knots_s)))  # zoh bang-bang
    assert np.sum(rows) / rate == pytest.approx(integral + hold * (n / rate - sol.move_time_s), rel=1e-12)
    # independent playback of the rows (scipy Radau, not DOP853) gives the same end state
    plant = from_spec({**sol.plant_spec, "robust_order": 0})
    x = plant.rest_state(prob.move.start)
    for k, u in enumerate(rows):
        r = solve_ivp(lambda t, y, u=u: np.asarray(plant.ode(y, u)).ravel(), (k / rate, (k + 1) / rate), x,
                      method="Radau", rtol=1e-11, atol=1e-13)
        x = r.y[:, -1]
    pi = plant.position_index
    assert info["end_position_error"] == pytest.approx(x[pi] - prob.move.end, abs=1e-8)
    assert info["end_velocity"] == pytest.approx(x[pi + 1], abs=1e-6)
    # the same table as a design at 20 kHz exports bit for bit, and its verdict is the same
    table = drive_table(sol, rate)
    as_designed = dataclasses.replace(sol, command=table.command(), move=sol.move.replace(drive_rate_hz=rate))
    again = play_table(drive_table(as_designed), as_designed)
    assert again.resampled is False
    assert np.array_equal(drive_table(as_designed).values, table.values)
    assert again.end_position_error == pytest.approx(info["end_position_error"], abs=1e-12)
