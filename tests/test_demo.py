"""``wb-ocp demo`` runs (issue 5): the bond cycle designed the thesis's way and in the loop.

CI runs the demo with ``--fast --no-box`` (a coarser transcription, the same code path; the box row's
exchange is tested in ``test_box_robustness.py``). The in-the-loop moves it saves are re-simulated
here, independently, on the evaluation plant.
"""

import json

import pytest

from wb_ocp.analysis import evaluate
from wb_ocp.cli import main
from wb_ocp.demo import THESIS_CYCLE_MS
from wb_ocp.io import load_solution
from wb_ocp.plants import NonlinearWireBonder

NAMES = ["descent_first_bond", "ascent_loop", "descent_second_bond", "ascent_clamp", "rise_reset"]


@pytest.fixture(scope="module")
def demo(tmp_path_factory):
    out = tmp_path_factory.mktemp("demo")
    import contextlib
    import io

    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        rc = main(["demo", "--fast", "--no-box", "--json", "--out-dir", str(out)])
    assert rc == 0
    return out, json.loads(buf.getvalue())


def test_demo_outputs(demo):
    out, d = demo
    assert [r["design"].split(":")[0] for r in d["designs"]] == ["thesis way", "in the loop"]
    # Source: thesis Table 7.6/7.7 cycle times (ms), printed beside ours
    assert THESIS_CYCLE_MS["bang-bang (robust, linear model)"] == 191.9
    assert d["thesis_cycle_ms"]["current command"] == 285.6
    for f in d["figures"]:
        assert (out / f.split("/")[-1]).stat().st_size > 10_000
    for r in d["designs"]:
        assert [m["move"] for m in r["moves"]] == NAMES
        assert r["cycle_time_s"] == pytest.approx(
            sum(m["move_time_s"] + m["settling_time_s"] for m in r["moves"]) + 0.1608, rel=1e-12)


def test_in_the_loop_meets_the_limit_resimulated(demo):
    out, d = demo
    loop = d["designs"][1]
    assert loop["evaluation_plant"] == "wire-bonder-nonlinear+lag"
    plant = NonlinearWireBonder(amplifier_lag=True)
    files = sorted((out / "in_the_loop").glob("*.json"))
    assert [f.name for f in files] == [f"{i}_{n}.json" for i, n in enumerate(NAMES, start=1)]
    for f in files:
        sol = load_solution(f)
        rep, _ = evaluate(sol, plant)  # independent re-simulation on the evaluation plant
        assert rep.residual_vibration_m_s2 <= 10.0, f.name
        assert abs(rep.end_position_error) < 1e-4, f.name  # lands at its waypoint (rad)
    assert loop["within_limit"]
    assert loop["settling_time_total_s"] == 0.0


def test_demo_designs_at_the_drive_rate(demo):
    # the demo designs for a drive at 20 kHz (demo.DEFAULT_DRIVE_RATE_HZ, also problems/bond_cycle.toml)
    _, d = demo
    assert d["drive_rate_hz"] == 20000.0
    for r in d["designs"]:
        for m in r["moves"]:
            assert m["drive_rate_hz"] == 20000.0
            assert m["move_time_s"] == pytest.approx(m["samples"] / 20000.0, abs=1e-15)
        assert r["sampling_cost_s"] == pytest.approx(r["move_time_total_s"] - r["continuous_move_time_total_s"],
                                                     abs=1e-15)
    # thesis way (linear model): every sampled command is a continuous one, so sampling never shortens a move
    assert d["designs"][0]["sampling_cost_s"] >= -1e-12


def test_demo_reports_the_designs_in_the_servo_loop(demo):
    # the servo columns re-run each in-the-loop move in the 20 kHz servo loop (analysis.servo) on the
    # evaluation plant; recomputed here for the first move with the demo's own settings
    from wb_ocp import demo as demo_module
    from wb_ocp.analysis.servo import simulate_servo

    out, d = demo
    loop = d["designs"][1]
    sol = load_solution(sorted((out / "in_the_loop").glob("*.json"))[0])
    rep, _, _ = simulate_servo(sol, NonlinearWireBonder(amplifier_lag=True), 20000.0,
                               encoder_bits=demo_module.SERVO_ENCODER_BITS, delay_samples=1)
    assert loop["servo_worst_residual_m_s2"] >= rep.residual_vibration_m_s2 * (1 - 1e-12)
    assert loop["servo_saturated_fraction"] >= rep.saturated_fraction
    assert 0.0 <= loop["servo_saturated_fraction"] <= 1.0
