"""Servo loop at the drive rate (issue 10 part 3; SPEC 8).

The command exact on the 20 kHz grid is the thesis's discrete least squares at Ts = 50 us
(section 6.3.1; ``tests/drive_common.py``), designed within ``(1 - torque_reserve) Tm``. The
loop is checked against an independent discrete loop written here (scipy ``expm`` propagation,
the PD law of the module docstring), and its metrics against an exact ZOH playback.
"""

import json
import math

import numpy as np
import pytest

from tests.conftest import PROBLEMS
from tests.drive_common import DESCENT, lsq_solution, play_zoh, zoh_step, zoh_tip_peak
from wb_ocp.analysis.closed_loop import SATURATION_RTOL, simulate_closed_loop
from wb_ocp.analysis.servo import simulate_servo
from wb_ocp.cli import main
from wb_ocp.design import solve_problem
from wb_ocp.errors import ProblemError
from wb_ocp.io import load_problem, save_solution
from wb_ocp.plants import from_spec

RATE = 20000.0
TM = 1.6949  # Source: thesis Table 7.2 torque limit


@pytest.fixture(scope="module")
def reserved():
    return lsq_solution(RATE, 0.1)


@pytest.fixture(scope="module")
def no_reserve():
    return lsq_solution(RATE, 0.0)


def test_least_squares_lands_exactly_on_its_grid(reserved):
    # precondition of the tests below: exact ZOH propagation ends at rest at the target
    plant = from_spec(reserved.plant_spec)
    x_end, resid = play_zoh(plant, reserved.command.values, RATE, plant.rest_state(reserved.move.start))
    assert np.max(np.abs(x_end - plant.rest_state(reserved.move.end))) < 1e-9
    assert resid < 1e-6
    assert reserved.command.peak() <= 0.9 * TM * (1 + 1e-12)  # 10 % reserve kept out
    assert np.allclose(reserved.command.knots_s, np.arange(reserved.command.values.size + 1) / RATE, rtol=0,
                       atol=1e-15)


def test_20khz_on_the_design_plant_within_limit_without_saturation(reserved):
    rep, traj, sig = simulate_servo(reserved, None, RATE)
    assert rep.saturated_samples == 0 and rep.saturated_fraction == 0.0
    assert rep.within_limit
    # exact model: the feedback does almost nothing (measured ~2e-13 N*m)
    assert rep.peak_pd_torque_Nm < 1e-9 and rep.max_tracking_error_rad < 1e-12
    assert rep.residual_vibration_m_s2 < 1e-6  # the design lands exactly (measured ~6e-11 m/s^2)
    assert rep.peak_torque_Nm <= 0.9 * TM * (1 + 1e-9)
    assert rep.rows == reserved.command.values.size
    np.testing.assert_array_equal(sig["u_ff"][: rep.rows], reserved.command.values)


def _independent_loop(sol, plant, rate, kp, kd, delay, after_s):
    """Discrete PD loop on an LTI plant by exact ZOH steps; the reference by exact ZOH steps of
    the nominal design plant under the designed samples. Returns the applied torques."""
    nominal = from_spec(sol.plant_spec)
    Ts = 1.0 / rate
    N = sol.command.values.size
    K = N + math.ceil(after_s * rate - 1e-9)
    ff = np.concatenate([sol.command.values, np.zeros(K - N)])
    Pn, Gn = zoh_step(np.asarray(nominal.A), np.asarray(nominal.B), Ts)
    P, G = zoh_step(np.asarray(plant.A), np.asarray(plant.B), Ts)
    xr = nominal.rest_state(sol.move.start)
    x = plant.rest_state(sol.move.start)
    pi = plant.position_index
    e_prev, fb_prev, u = 0.0, 0.0, np.empty(K)
    for k in range(K):
        e = xr[pi] - x[pi]
        fb = kp * e + kd * (e - e_prev) / Ts
        u[k] = np.clip(ff[k] + (fb_prev if delay else fb), -sol.move.torque_limit, sol.move.torque_limit)
        x, xr = P @ x + G * u[k], Pn @ xr + Gn * ff[k]
        e_prev, fb_prev = e, fb
    return u


@pytest.mark.parametrize("reserve, delay", [(0.1, 1), (0.0, 0)])
def test_loop_matches_an_independent_discrete_loop(reserve, delay, reserved, no_reserve):
    sol = reserved if reserve else no_reserve
    # a 10 % heavier axis than designed for: the feedback has work to do
    plant = from_spec({**sol.plant_spec, "inertia_scale": 1.1})
    rep, traj, sig = simulate_servo(sol, plant, RATE, delay_samples=delay, after_s=0.01)
    # Source: critically damped 100 Hz PD on the design rigid body J = 1.08 * 3.32e-5, b = 1.494e-3 (SPEC 5.5)
    J, b, wc = 1.08 * 3.32e-5, 1.494e-3, 2 * math.pi * 100.0
    assert rep.kp_Nm_rad == pytest.approx(J * wc**2, rel=1e-12)
    assert rep.kd_Nm_s_rad == pytest.approx(2 * J * wc - b, rel=1e-12)
    u = _independent_loop(sol, plant, RATE, J * wc**2, 2 * J * wc - b, delay, 0.01)
    # the module's reference comes from DOP853 at rtol 1e-10: agreement to ~1e-6 N*m
    np.testing.assert_allclose(sig["u_act"], u, rtol=0, atol=1e-6 * TM)
    dem_sat = np.abs(u[: rep.rows]) >= TM * (1 - 1e-9)
    assert rep.saturated_fraction == pytest.approx(np.mean(dem_sat), abs=2 / rep.rows)
    resid = zoh_tip_peak(plant, u, RATE, plant.rest_state(sol.move.start), rep.rows)
    # Source: this exact playback; 0.5 % covers the module's 64 output points per mode period
    assert rep.residual_vibration_m_s2 == pytest.approx(resid, rel=5e-3)


def test_reserve_is_headroom_for_the_feedback(reserved, no_reserve):
    heavy = {"inertia_scale": 1.1}
    with_res, _, _ = simulate_servo(reserved, from_spec({**reserved.plant_spec, **heavy}), RATE, after_s=0.01)
    without, _, _ = simulate_servo(no_reserve, from_spec({**no_reserve.plant_spec, **heavy}), RATE, after_s=0.01)
    # measured: 10 % reserve saturates 17 % of the move (PD peak 0.21 N*m > the 0.17 N*m reserve),
    # no reserve 78 %; both ring above the limit and say so
    assert 0 < with_res.saturated_fraction < 0.5 < without.saturated_fraction
    assert not with_res.within_limit and not without.within_limit
    for rep in (with_res, without):
        # saturation needs a feedback torque: never "PD effort 0" next to "saturated"
        assert rep.peak_pd_torque_Nm >= SATURATION_RTOL * TM


def test_encoder_and_delay_at_20khz(reserved, no_reserve):
    exact, _, _ = simulate_servo(reserved, None, RATE)
    q = 2 * math.pi / 2**17
    for kw in ({"encoder_bits": 17}, {"encoder_bits": 17, "delay_samples": 1}, {"delay_samples": 1}):
        rep, _, sig = simulate_servo(reserved, None, RATE, **kw)
        # measured: 2.2 m/s^2 (17 bits), 1.6 m/s^2 (17 bits + delay), 1e-10 (delay alone)
        assert rep.within_limit and rep.saturated_samples == 0, kw
        assert rep.residual_vibration_m_s2 < 0.5 * rep.vibration_limit_m_s2, kw
        if "encoder_bits" in kw:
            assert rep.residual_vibration_m_s2 > 1e6 * exact.residual_vibration_m_s2  # it does change
            assert rep.max_tracking_error_rad <= q  # within one count (measured ~q/2)
            assert np.all(np.abs(sig["theta_meas"] / q - np.round(sig["theta_meas"] / q)) < 1e-6)
    # without the reserve the encoder noise alone drives the bang-bang-like command into saturation
    rep, _, _ = simulate_servo(no_reserve, None, RATE, encoder_bits=17)
    assert rep.saturated_samples > 0 and not rep.within_limit  # measured 46 % of the move


def test_pid_starts_in_equilibrium_and_stays_within(reserved):
    rep, _, sig = simulate_servo(reserved, None, RATE, ki=500.0)
    assert rep.within_limit and rep.ki_Nm_rad_s == 500.0 and rep.peak_pd_torque_Nm < 1e-9


def test_continuous_loop_no_longer_calls_the_limit_saturation():
    # the continuous loop used to report "saturated 99.6 %" with PD effort ~1e-15 N*m for a
    # bang-bang at exactly Tm on the exact model: saturated now means the demand exceeds Tm
    sol = solve_problem(load_problem(PROBLEMS / "thesis" / "ascent_loop.toml"))
    rep, _, _ = simulate_closed_loop(sol, from_spec({**sol.plant_spec, "robust_order": 0}), "linear")
    assert rep.peak_pd_torque_Nm < 1e-9 and rep.saturated_fraction == 0.0 and rep.within_limit


def test_cli_servo(reserved, no_reserve, tmp_path, capsys):
    ok = save_solution(reserved, tmp_path / "ok.json")
    bad = save_solution(no_reserve, tmp_path / "bad.json")
    capsys.readouterr()
    assert main(["simulate", str(ok), "--closed-loop", "--servo-rate", "20000", "--encoder-bits", "17",
                 "--delay-samples", "1", "--json"]) == 0
    cap = capsys.readouterr()
    out = json.loads(cap.out)
    assert cap.err == "" and out["within_limit"] is True and out["servo_rate_hz"] == RATE
    for k in ("residual_vibration_m_s2", "saturated_fraction", "peak_pd_torque_Nm", "rms_pd_torque_Nm",
              "encoder_bits", "delay_samples", "torque_limit_Nm", "design_torque_limit_Nm"):
        assert k in out
    assert main(["simulate", str(bad), "--closed-loop", "--servo-rate", "20000", "--encoder-bits", "17"]) == 0
    cap = capsys.readouterr()
    assert "warning" in cap.err and "saturates" in cap.err and "NO" in cap.out
    # a ringing continuous closed loop warns too (a non-robust design on a 5 % stiffer mode)
    assert main(["simulate", str(ok), "--closed-loop", "--feedforward", "linear", "--omega-scale", "1.05",
                 "--json"]) == 0
    cap = capsys.readouterr()
    assert json.loads(cap.out)["within_limit"] is False and "warning" in cap.err and "residual" in cap.err


@pytest.mark.parametrize("extra, key", [
    (["--servo-rate", "0"], "--servo-rate"), (["--servo-rate", "nan"], "--servo-rate"),
    (["--servo-rate", "200"], "--servo-rate"), (["--encoder-bits", "17"], "--encoder-bits: needs --servo-rate"),
    (["--servo-rate", "20000", "--delay-samples", "2"], "--delay-samples"),
    (["--servo-rate", "20000", "--encoder-bits", "0"], "--encoder-bits"),
    (["--servo-rate", "20000", "--ki", "-1"], "--ki"),
    (["--servo-rate", "20000", "--feedforward", "nonlinear"], "--feedforward"),
    (["--servo-rate", "20000", "--gains", "fast"], "--gains"),
])
def test_cli_servo_bad_input(reserved, tmp_path, capsys, extra, key):
    path = save_solution(reserved, tmp_path / "s.json")
    capsys.readouterr()
    assert main(["simulate", str(path), "--closed-loop", *extra]) == 2
    cap = capsys.readouterr()
    err = cap.err.strip().splitlines()
    assert len(err) == 1 and key in err[0] and "Traceback" not in cap.err


def test_servo_options_need_closed_loop(reserved, tmp_path, capsys):
    path = save_solution(reserved, tmp_path / "s.json")
    assert main(["simulate", str(path), "--servo-rate", "20000"]) == 2
    assert "--servo-rate: needs --closed-loop" in capsys.readouterr().err
    with pytest.raises(ProblemError, match="servo_rate"):
        simulate_servo(reserved, None, -1.0)


def test_continuous_design_in_the_servo_loop_saturates_without_reserve():
    # the robust continuous descent, no reserve: at 20 kHz the resampled feedforward leaves the
    # loop work at the torque limit, so it saturates and says so (measured 43 % of the move)
    from wb_ocp.design import solve

    prob = load_problem(DESCENT)
    sol = solve(prob.plant, prob.move, "bang-bang", robust=1)
    rep, _, _ = simulate_servo(sol, from_spec({**sol.plant_spec, "robust_order": 0}), RATE, after_s=0.01)
    assert rep.saturated_samples > 0 and not rep.within_limit
    assert rep.peak_pd_torque_Nm >= SATURATION_RTOL * TM


def test_nonlinear_loop_one_dop853_step_per_hold_equals_scipys_adaptive_run(monkeypatch):
    # on a non-LTI plant the loop propagates each hold by one DOP853 step (scipy's tableau in one CasADi call)
    # with the points inside it from DOP853's dense output, kept when the step passes scipy's own acceptance
    # test. Source: scipy's adaptive solve_ivp(DOP853) over every hold at the same tolerances (the fallback,
    # forced here): the same trajectory to 1e-9 of each state's range (measured 6e-13 on the descent to first
    # bond at r = 2) and the same residual to 1e-6 m/s^2, on the lagged slider crank at 20 kHz, 17-bit encoder,
    # one sample of delay (the demo's loop).
    import wb_ocp.analysis.servo as servo
    from wb_ocp.design import solve
    from wb_ocp.plants import NonlinearWireBonder

    prob = load_problem(PROBLEMS / "nonlinear" / "ascent_clamp.toml")
    plant = NonlinearWireBonder(amplifier_lag=True)
    sol = solve(plant, prob.move.replace(drive_rate_hz=RATE), "bang-bang", robust=1,
                transcription=prob.transcription)
    calls = []
    init = servo._Stepper.__init__

    def counted(self, *a, **k):
        init(self, *a, **k)
        calls.append(self)

    monkeypatch.setattr(servo._Stepper, "__init__", counted)
    rep, traj, _ = simulate_servo(sol, plant, RATE, encoder_bits=17, delay_samples=1)
    assert calls[-1].dop is not None  # the one-step path ran

    def adaptive(self, *a, **k):
        init(self, *a, **k)
        self.dop = None

    monkeypatch.setattr(servo._Stepper, "__init__", adaptive)
    ref, ref_traj, _ = simulate_servo(sol, plant, RATE, encoder_bits=17, delay_samples=1)
    span = np.abs(ref_traj.x).max(axis=0)
    assert traj.x.shape == ref_traj.x.shape
    assert np.max(np.abs(traj.x - ref_traj.x) / span) < 1e-9
    assert rep.residual_vibration_m_s2 == pytest.approx(ref.residual_vibration_m_s2, abs=1e-6)
    assert rep.saturated_samples == ref.saturated_samples
