"""From a design to a drive, end to end (issue 10): a design made on the drive's 20 kHz grid with a
torque reserve, exported at its rate and run in the discrete servo loop at that rate.

Sources: the limits are the move's (10 m/s^2, Tm = 1.6949 N*m, thesis Table 7.2); the playback is
scipy's (``analysis.drive.play_table``), not the design's LP; the servo loop is the discrete PD of
``analysis.servo`` on the design plant (exact model: the feedback has almost nothing to do).
"""

from __future__ import annotations

import numpy as np
import pytest

import wb_ocp
from tests.conftest import PROBLEMS
from wb_ocp.analysis.drive import drive_table, play_table
from wb_ocp.analysis.servo import simulate_servo

RATE = 20000.0


@pytest.fixture(scope="module")
def drive_design():
    prob = wb_ocp.load_problem(PROBLEMS / "thesis" / "descent_first_bond.toml")
    move = prob.move.replace(drive_rate_hz=RATE, torque_reserve=0.1)
    return wb_ocp.solve_problem(prob, robust=1, move=move)


def test_design_at_the_drive_rate_keeps_its_reserve_and_grid(drive_design):
    sol = drive_design
    n = sol.summary()["samples"]
    assert sol.status == "optimal" and sol.move_time_s == pytest.approx(n / RATE, abs=1e-15)
    np.testing.assert_allclose(sol.command.knots_s, np.arange(n + 1) / RATE, rtol=0, atol=1e-15)
    # the design used 90 % of Tm: the reserve is the feedback's
    assert sol.peak_torque_Nm <= 0.9 * sol.move.torque_limit * (1 + 1e-9)


def test_exported_table_is_the_design_and_lands_at_rest(drive_design):
    table = drive_table(drive_design, RATE)
    assert not table.resampled
    np.testing.assert_array_equal(table.values, drive_design.command.values)
    verdict = play_table(table, drive_design)
    assert verdict.within_limit and verdict.at_rest and verdict.residual_vibration_m_s2 < 1e-3


def test_servo_loop_at_the_drive_rate_stays_within_the_limit_without_saturating(drive_design):
    plant = wb_ocp.from_spec({**drive_design.plant_spec, "robust_order": 0})
    report, _, _ = simulate_servo(drive_design, plant, RATE, encoder_bits=17, delay_samples=1)
    # measured 1.6 m/s^2 with a 17-bit encoder and one sample of delay; the limit is 10
    assert report.within_limit and report.saturated_fraction == 0.0
    assert report.residual_vibration_m_s2 < 5.0
