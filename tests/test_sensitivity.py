"""Sensitivity curves and insensitivity (SPEC 5.5): vectorised modal method against the simulator."""

import json

import numpy as np
import pytest

from tests.conftest import PROBLEMS
from wb_ocp.analysis import evaluate
from wb_ocp.analysis.sensitivity import LEVELS, band_truncated, insensitivity, sensitivity_curve
from wb_ocp.baselines.shapers import shaped_bang_bang
from wb_ocp.cli import main
from wb_ocp.design import solve
from wb_ocp.errors import ProblemError
from wb_ocp.io import load_problem, save_solution


@pytest.fixture(scope="module")
def clamp_bb():
    prob = load_problem(PROBLEMS / "thesis" / "ascent_clamp.toml")
    return prob, solve(prob.plant, prob.move, robust=0)


def test_insensitivity_of_a_v_shaped_curve():
    # Source: analytic; y = 100 |x - 1| is <= L on |x - 1| <= L / 100, width L / 50
    x = np.linspace(0.5, 1.5, 1001)
    y = 100 * np.abs(x - 1)
    for level in (1.0, 5.0, 20.0):
        assert insensitivity(x, y, level) == pytest.approx(level / 50, abs=1e-9)
    assert insensitivity(x, y + 2.0, 1.0) == 0.0  # above the level at the nominal ratio
    assert band_truncated(x, y, 60.0) and not band_truncated(x, y, 20.0)


def test_range_must_contain_one():
    with pytest.raises(ProblemError, match="range"):
        insensitivity(np.array([1.1, 1.2]), np.array([0.0, 0.0]))


@pytest.mark.parametrize("parameter,ratios", [("omega", [0.9, 0.97, 1.0, 1.04, 1.2]), ("zeta", [0.5, 2.0])])
def test_modal_curve_matches_simulation(clamp_bb, parameter, ratios):
    prob, sol = clamp_bb
    curve = sensitivity_curve(sol, prob.plant, parameter, (0.5, 2.0), 1501)
    key = f"{parameter}_scale"
    for r in ratios:
        rep, _ = evaluate(sol, prob.plant.scaled(**{key: r}))
        # both sample the tip at 64 points per period: agree to 0.5 % of the value (or 1e-6 % near zero)
        assert curve.at(r) == pytest.approx(rep.percentage_residual, rel=5e-3, abs=1e-6)


def test_modal_curve_on_zoh_shaped_command(clamp_bb):
    prob, _ = clamp_bb
    plant, move = prob.plant, prob.move
    cmd = shaped_bang_bang(plant, move.start, move.end, move.torque_limit, "zvd")
    curve = sensitivity_curve(cmd, plant, "omega", (0.8, 1.2), 201, start=move.start, end=move.end)
    for r in (0.85, 1.0, 1.1):
        rep, _ = evaluate(cmd, plant.scaled(omega_scale=r), target=move.end, start=move.start)
        assert curve.at(r) == pytest.approx(rep.percentage_residual, rel=5e-3, abs=1e-3)
    # Source: Singer & Seering 1990, ZVD: residual below 5 % for about +-14 % frequency error (undamped);
    # here checked loosely (> +-5 %): the rigid-body bang-bang it shapes is not an impulse
    assert curve.insensitivity(5.0) > 0.1


def test_unknown_parameter(clamp_bb):
    prob, sol = clamp_bb
    with pytest.raises(ProblemError, match="parameter"):
        sensitivity_curve(sol, prob.plant, "mass")


def test_cli_sensitivity_json(tmp_path, capsys, clamp_bb):
    prob, sol = clamp_bb
    path = tmp_path / "clamp.json"
    save_solution(sol, path)
    png = tmp_path / "curve.png"
    assert main(["sensitivity", str(path), "--range", "0.8:1.2", "--points", "400", "--plot", str(png), "--json",
                 "--curve"]) == 0  # the arrays are opt-in (issue 12 item 14)
    out = json.loads(capsys.readouterr().out)
    assert set(out["insensitivity_by_level"]) == {f"{lv:g}" for lv in LEVELS}
    assert out["insensitivity_1pct"] == out["insensitivity_by_level"]["1"] > 0
    assert out["points"] == 400 == len(out["ratio"]) == len(out["percentage_residual"])
    assert png.stat().st_size > 0
    assert main(["sensitivity", str(path), "--parameter", "zeta", "--no-curve", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert "ratio" not in out and out["parameter"] == "zeta"


def test_cli_sensitivity_bad_range(tmp_path, capsys, clamp_bb):
    _, sol = clamp_bb
    path = tmp_path / "clamp.json"
    save_solution(sol, path)
    assert main(["sensitivity", str(path), "--range", "0.8-1.2"]) == 2
    assert "--range" in capsys.readouterr().err
