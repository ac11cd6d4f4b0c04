"""System identification (issue 14): fit omega, zeta, J, b (and mP, tau) to a logged move, design on the fit.

Logs are synthesised from plants with known off-nominal parameters (the issue's "Must show": omega x1.04,
zeta x1.3, J x1.07, b x0.9, with the amplifier lag; 17-bit encoder, 0.5 m/s^2 RMS accelerometer noise,
20 kHz) by :func:`wb_ocp.identification.synthesize_log`, whose truth is scipy DOP853
(:func:`wb_ocp.analysis.simulate`) -- the fit integrates with the plant's RK4 step instead. The tolerances
are the issue's: omega 0.2 %, J 1 %, zeta and b 10 %; the 95 % intervals must hold the truth.
"""

from __future__ import annotations

import json
import math

import casadi as ca
import numpy as np
import pytest

import wb_ocp
from wb_ocp.cli import main
from wb_ocp.command import Command
from wb_ocp.errors import ProblemError
from wb_ocp.identification import (
    MoveLog,
    identify,
    linear_wire_bonder_ode,
    parametric_model,
    read_log,
    synthesize_log,
    write_log,
)
from wb_ocp.io import loads_problem, replace_plant_table

DESCENT = wb_ocp.Move(start=0.5288, end=0.0)  # thesis descent to first bond (Table 7.1/7.3)
SCALES = {"omega_scale": 1.04, "zeta_scale": 1.3, "inertia_scale": 1.07, "damping_scale": 0.9}
NOISE = {"encoder_bits": 17, "tip_noise_m_s2": 0.5, "rate_hz": 20000.0}
TOL = {"omega": 0.002, "J": 0.01, "zeta": 0.10, "b": 0.10}  # the recovery tolerances


def _assert_recovered(res, truth: dict[str, float]) -> None:
    for i, n in enumerate(res.names):
        if n in TOL:
            assert abs(res.estimate[i] / truth[n] - 1) < TOL[n], (n, res.estimate[i], truth[n])
        lo, hi = res.interval95[i]
        assert lo <= truth[n] <= hi, f"95 % interval of {n} [{lo:.6g}, {hi:.6g}] misses the truth {truth[n]:.6g}"
    assert res.identifiable.all() and res.status == "identified"


# ---------------------------------------------------------------------------------------------
# the symbolic-parameter models are the plants' own


@pytest.mark.parametrize("lag", [False, True])
def test_linear_parametric_ode_equals_the_plant_matrices(lag):
    # Source: LinearWireBonder's A, B, tip_row (the OCP's model); the fit's ODE must be the same function.
    plant = wb_ocp.LinearWireBonder(inertia_factor=1.15, amplifier_lag=lag, omega_scale=1.02, damping_scale=0.8)
    P = plant.params.to_dict()
    x, u = ca.SX.sym("x", plant.nx), ca.SX.sym("u")
    xdot, tip = linear_wire_bonder_ode(plant, P, x, u)
    f = ca.Function("f", [x, u], [xdot, tip])
    rng = np.random.default_rng(0)
    for _ in range(5):
        xv, uv = rng.standard_normal(plant.nx), float(rng.standard_normal())
        d, a = (np.asarray(v).ravel() for v in f(xv, uv))
        np.testing.assert_allclose(d, plant.A @ xv + plant.B * uv, rtol=1e-13, atol=1e-9)
        np.testing.assert_allclose(a, plant.tip_row @ xv, rtol=1e-13, atol=1e-9)


def test_nonlinear_parametric_model_is_the_plant_code():
    # Source: NonlinearWireBonder.ode/tip (Lagrangian EOM): the same expressions with omega, J, mP, tau as symbols.
    plant = wb_ocp.NonlinearWireBonder(amplifier_lag=True)
    names = ("omega", "J", "mP", "tau")
    p = ca.SX.sym("p", len(names))
    x, u = ca.SX.sym("x", plant.nx), ca.SX.sym("u")
    xdot, tip = parametric_model(plant, names, p, x, u)
    f = ca.Function("f", [x, u, p], [xdot, tip])
    p0 = [getattr(plant.params, n) for n in names]
    xv = plant.rest_state(0.3) + np.array([0.01, 5.0, 1e-4, 0.02, 0.1])
    d, a = f(xv, 0.7, p0)
    np.testing.assert_allclose(np.asarray(d).ravel(), np.asarray(plant.ode(xv, 0.7)).ravel(), rtol=1e-12)
    assert float(a) == pytest.approx(float(plant.tip_acceleration(xv, 0.7)), rel=1e-12)


# ---------------------------------------------------------------------------------------------
# Must show: recovery on the machine


@pytest.fixture(scope="module")
def linear_case():
    plant = wb_ocp.LinearWireBonder(inertia_factor=1.08, amplifier_lag=True)  # thesis defaults, with the lag
    truth = plant.scaled(**SCALES)
    sol = wb_ocp.solve(plant, DESCENT, "bang-bang", robust=1)  # the command the machine runs today
    log = synthesize_log(sol, truth, NOISE["rate_hz"], encoder_bits=NOISE["encoder_bits"],
                         tip_noise_m_s2=NOISE["tip_noise_m_s2"], seed=1)
    res = identify(log, plant, "omega,zeta,J,b")
    return plant, truth, sol, log, res


def test_linear_fit_recovers_the_machine(linear_case):
    plant, truth, _, log, res = linear_case
    p = plant.params
    _assert_recovered(res, {"omega": p.omega * 1.04, "zeta": p.zeta * 1.3, "J": p.J * 1.07, "b": p.b * 0.9})
    # the noise estimate finds the synthesised levels: 0.5 m/s^2 and a 17-bit quantum / sqrt(12)
    assert res.noise["tip"] == pytest.approx(0.5, rel=0.15)
    assert res.noise["theta"] == pytest.approx(2 * math.pi / 2**17 / math.sqrt(12), rel=0.25)
    assert res.rms == res.noise  # estimated: the weights are the final residual RMS (to the 10 % stopping rule)
    assert log.t_s.size < 400  # a few hundred samples: 1 ms rest, the move, 10 ms after


RESET_TO_FIRST_BOND = wb_ocp.Move(math.radians(30.3), math.radians(0.0))  # SPEC 4.2 cycle, reset -> first bond


@pytest.fixture(scope="module")
def nonlinear_case():
    # The bond head itself: slider-crank with the lag. J x1.07 is the motor+cam inertia; the slider mass stays
    # (it is seen through gravity and J1, see the mP tests below).
    plant = wb_ocp.NonlinearWireBonder(amplifier_lag=True)
    P = plant.params
    tp = P.replace(omega=P.omega * 1.04, zeta=P.zeta * 1.3, J=P.J * 1.07, b=P.b * 0.9, mP=P.mP)
    truth = wb_ocp.NonlinearWireBonder(tp, amplifier_lag=True)
    sol = wb_ocp.solve(plant, RESET_TO_FIRST_BOND, "bang-bang", robust=1)
    log = synthesize_log(sol, truth, 20000.0, encoder_bits=17, tip_noise_m_s2=0.5, seed=4)
    res = identify(log, plant, ["omega", "zeta", "J", "b"])
    return plant, truth, tp, sol, res


def test_nonlinear_fit_recovers_the_machine(nonlinear_case):
    _, _, tp, _, res = nonlinear_case
    _assert_recovered(res, {"omega": tp.omega, "zeta": tp.zeta, "J": tp.J, "b": tp.b})


def test_nonlinear_design_on_the_fitted_plant_meets_the_limit(nonlinear_case):
    """The same loop on the slider-crank (reset -> first bond, robust order 1, lag in the design): the design on
    the defaults leaves 18 m/s^2 on the true machine (when written), the design on the fitted plant 0.03 m/s^2."""
    _, truth, _, sol_default, res = nonlinear_case
    sol_fitted = wb_ocp.solve(res.plant, RESET_TO_FIRST_BOND, "bang-bang", robust=1)
    assert wb_ocp.evaluate(sol_default, truth)[0].residual_vibration_m_s2 > 10.0
    assert wb_ocp.evaluate(sol_fitted, truth)[0].residual_vibration_m_s2 < 10.0


def _pulse_log(truth, encoder: bool, seed: int) -> MoveLog:
    th0 = math.radians(6.6)
    hold = truth.hold_input(th0)
    cmd = Command([0, 5e-4, 1e-3], [hold + 1.0, hold - 1.0], "zoh", hold_after=hold, hold_before=hold)
    log = synthesize_log(cmd, truth, 20000.0, start=th0, encoder_bits=17, tip_noise_m_s2=0.5, seed=seed)
    assert math.degrees(np.ptp(log.theta_rad)) < 0.5  # a tiny move
    return log if encoder else MoveLog(log.t_s, log.torque_Nm, None, log.tip_acc_m_s2)


def test_slider_mass_from_a_tiny_move_is_not_identifiable():
    """mP enters the slider-crank twice: in J1(theta) = J + mP r1^2 shape(theta), which over a tiny move is
    a constant that J can trade against, and in the gravity torque. With the accelerometer alone the log
    sees only the first: mP must be flagged, not returned as a confident number."""
    plant = wb_ocp.NonlinearWireBonder(amplifier_lag=True)
    P = plant.params
    truth = wb_ocp.NonlinearWireBonder(P.replace(omega=P.omega * 1.04, J=P.J * 1.07, mP=P.mP), amplifier_lag=True)
    res = identify(_pulse_log(truth, encoder=False, seed=2), plant, "omega,zeta,J,b,mP", theta0=math.radians(6.6))
    i = res.names.index("mP")
    assert not res.identifiable[i] and res.status == "not_identifiable"
    assert any(w.startswith("mP is not identifiable") for w in res.warnings)
    assert abs(res.correlation[i, res.names.index("J")]) > 0.99


def test_slider_mass_is_seen_through_the_holding_torque_with_an_encoder():
    """The same tiny move with the encoder: a wrong mP would not hold the logged rest torque against gravity
    and the encoder would see the drift, so mP is identified (a finding: the issue expected it not to be)."""
    plant = wb_ocp.NonlinearWireBonder(amplifier_lag=True)
    P = plant.params
    truth = wb_ocp.NonlinearWireBonder(P.replace(mP=P.mP * 1.1), amplifier_lag=True)
    res = identify(_pulse_log(truth, encoder=True, seed=3), plant, "omega,zeta,J,mP")
    i = res.names.index("mP")
    assert res.identifiable[i]
    lo, hi = res.interval95[i]
    assert lo <= P.mP * 1.1 <= hi and hi / lo < 1.01


def test_product_of_gains_is_flagged():
    # Source: the linear tip output is gain * Kk * ydd (eq. 4.1): only the product is in the log.
    plant = wb_ocp.LinearWireBonder(inertia_factor=1.08)
    sol = wb_ocp.solve(plant, DESCENT, "bang-bang")
    log = synthesize_log(sol, plant.scaled(omega_scale=1.01), 20000.0, tip_noise_m_s2=0.5, seed=5)
    res = identify(log, plant, "omega,gain,Kk")
    assert list(res.identifiable) == [True, False, False]
    assert np.isinf(res.std_log[1:]).all() and res.interval95[1, 1] == np.inf
    assert abs(res.estimate[0] / (plant.params.omega * 1.01) - 1) < TOL["omega"]


# ---------------------------------------------------------------------------------------------
# end to end: design on the fitted plant


def test_design_on_the_fitted_plant_meets_the_limit_on_the_true_machine(linear_case):
    """Robust order 1, thesis descent (0.5288 rad, 1.08 J) with the lag. On the true machine (the issue's
    off-nominal parameters) the design on the thesis defaults rings above the 10 m/s^2 limit (37 m/s^2 when
    written); the same design on the fitted plant is within it. (On the ascent to clamp the defaults design
    stays at ~7 m/s^2 -- below the limit -- so the descent is the move that shows the contrast.)"""
    _, truth, sol_default, _, res = linear_case
    limit = 10.0  # SPEC 2 / Table 7.2
    on_truth_default = wb_ocp.evaluate(sol_default, truth)[0]
    sol_fitted = wb_ocp.solve(res.plant, DESCENT, "bang-bang", robust=1)
    on_truth_fitted = wb_ocp.evaluate(sol_fitted, truth)[0]
    assert on_truth_default.residual_vibration_m_s2 > limit
    assert on_truth_fitted.residual_vibration_m_s2 < limit
    assert abs(on_truth_fitted.end_position_error) < 1e-4 < abs(on_truth_default.end_position_error)


# ---------------------------------------------------------------------------------------------
# files and CLI


def test_cli_log_identify_plant_file_solve(tmp_path, capsys):
    from pathlib import Path

    problem = Path(__file__).resolve().parent.parent / "problems" / "thesis" / "descent_first_bond.toml"
    sol, log, fitted = tmp_path / "d.json", tmp_path / "log.csv", tmp_path / "fitted.toml"
    assert main(["solve", str(problem), "--robust", "1", "--out", str(sol), "--quiet"]) == 0
    machine = problem.parent.parent / "machines" / "rehearsal.toml"  # the off-nominal machine
    assert main(["simulate", str(sol), "--plant-file", str(machine), "--log", str(log), "--rate", "20000",
                 "--encoder-bits", "17", "--tip-noise", "0.5", "--seed", "7", "--quiet"]) == 0
    head = log.read_text().splitlines()[0]
    assert head == "t_s,torque_Nm,theta_rad,tip_acc_m_s2"
    capsys.readouterr()
    assert main(["identify", str(log), "--plant", "wire-bonder-linear", "--inertia-factor", "1.08",
                 "--amplifier-lag", "--out", str(fitted), "--plot", str(tmp_path / "fit.png"), "--json"]) == 0
    assert (tmp_path / "fit.png").stat().st_size > 0
    out = json.loads(capsys.readouterr().out)
    assert out["status"] == "identified"
    P = wb_ocp.THESIS_MACHINE
    assert out["parameters"]["omega"]["estimate"] == pytest.approx(P.omega * 1.04, rel=0.002)
    assert out["parameters"]["J"]["estimate"] == pytest.approx(P.J * 1.07, rel=0.01)
    assert set(out["residual_rms"]) == {"theta", "tip"}
    # the fitted [plant] replaces the problem's
    designed = tmp_path / "fitted.json"
    assert main(["solve", str(problem), "--plant-file", str(fitted), "--robust", "1", "--out", str(designed),
                 "--quiet"]) == 0
    # check: the design on the fitted plant, run on the machine, is within the 10 m/s^2 limit (the command
    # designed today, on the problem's own plant, rings at hundreds of m/s^2 there)
    for solution, within in ((designed, True), (sol, False)):
        capsys.readouterr()
        assert main(["simulate", str(solution), "--plant-file", str(machine), "--json"]) == 0
        rep = json.loads(capsys.readouterr().out)
        assert (rep["residual_vibration_m_s2"] < 10.0) is within, rep["residual_vibration_m_s2"]
    fitted_plant = wb_ocp.io.read_plant_file(fitted)
    assert fitted_plant.amplifier_lag and fitted_plant.params.omega == pytest.approx(P.omega * 1.04, rel=0.002)


def test_replace_plant_table_keeps_the_rest(tmp_path):
    text = ('title = "x"\n[plant]\nkind = "wire-bonder-linear"\ninertia_factor = 1.08\n'
            '[move]\nunit = "rad"\nstart = 0.5288\nend = 0.0\n[front_end]\nrobust = 1\n')
    pf = tmp_path / "p.toml"
    pf.write_text('# fitted\n[plant]\nkind = "wire-bonder-nonlinear"\nomega = 4300.0\namplifier_lag = true\n')
    prob = loads_problem(replace_plant_table(text, pf))
    assert prob.plant.kind == "wire-bonder-nonlinear" and prob.plant.params.omega == 4300.0
    assert prob.move.start == 0.5288 and prob.robust == 1
    pf.write_text('[plant]\nkind = "wire-bonder-linear"\nomegga = 1.0\n')
    with pytest.raises(ProblemError, match=r"p\.toml.*omegga"):
        replace_plant_table(text, pf)


def _good_log(tmp_path):
    plant = wb_ocp.LinearWireBonder(inertia_factor=1.08)
    cmd = Command([0, 1e-3, 2e-3], [1.0, -1.0], "zoh")
    path = tmp_path / "good.csv"
    write_log(synthesize_log(cmd, plant, 20000.0, start=0.1, after_s=2e-3), path)
    return path


def _edit(path, fn):
    lines = path.read_text().splitlines()
    path.write_text("\n".join(fn(lines)) + "\n")
    return path


BAD_LOGS = [
    ("non-monotone time", lambda ls: ls[:5] + [ls[6], ls[5]] + ls[7:], "'t_s'.*increase"),
    ("missing time", lambda ls: [ls[0].replace("t_s", "time")] + ls[1:], "unknown column 'time'"),
    ("NaN row", lambda ls: ls[:9] + [ls[9].split(",")[0] + ",nan," + ",".join(ls[9].split(",")[2:])] + ls[10:],
     "'torque_Nm'.*NaN"),
    ("constant torque", lambda ls: [ls[0]] + [",".join([r.split(",")[0], "0.5"] + r.split(",")[2:]) for r in ls[1:]],
     "'torque_Nm'.*constant"),
    ("unknown column", lambda ls: [ls[0] + ",current_A"] + [r + ",0" for r in ls[1:]], "unknown column 'current_A'"),
]


@pytest.mark.parametrize("what, edit, message", BAD_LOGS, ids=[b[0] for b in BAD_LOGS])
def test_bad_log_exit_2_one_line_no_output(tmp_path, capsys, what, edit, message):
    path = _edit(_good_log(tmp_path), edit)
    out = tmp_path / "fitted.toml"
    assert main(["identify", str(path), "--plant", "linear", "--out", str(out), "--json"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and __import__("re").search(message, err), err
    assert not out.exists()


@pytest.mark.parametrize("fit, message", [("omega,stiffness", "'stiffness': unknown parameter"),
                                          ("omega,mP", "'mP': does not enter the 'wire-bonder-linear' model"),
                                          ("omega,omega", "twice")])
def test_bad_fit_parameter_exit_2(tmp_path, capsys, fit, message):
    out = tmp_path / "fitted.toml"
    assert main(["identify", str(_good_log(tmp_path)), "--plant", "linear", "--fit", fit, "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and message in err, err
    assert not out.exists()


@pytest.mark.parametrize("args, message", [(["--noise", "theta=1e-5,accel=0.5"], "--noise: unknown channel 'accel'"),
                                           (["--noise", "theta=1e-5"], "missing tip"),
                                           (["--fit", "omega,tau"], "'tau' needs the amplifier lag"),
                                           (["--columns", "speed=v"], "--columns: unknown column 'speed'")])
def test_bad_options_exit_2(tmp_path, capsys, args, message):
    out = tmp_path / "fitted.toml"
    assert main(["identify", str(_good_log(tmp_path)), "--plant", "linear", "--out", str(out), *args]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and message in err, err
    assert not out.exists()


def test_given_noise_is_one_pass(tmp_path):
    log = read_log(_good_log(tmp_path))
    res = identify(log, wb_ocp.LinearWireBonder(inertia_factor=1.08), "J", noise={"theta": 1e-5, "tip": 0.5})
    assert res.passes == 1 and res.noise == {"theta": 1e-5, "tip": 0.5}


def test_columns_map_and_encoder_only_log(tmp_path):
    path = _edit(_good_log(tmp_path), lambda ls: [ls[0].replace("theta_rad", "enc")] + ls[1:])
    with pytest.raises(ProblemError, match="unknown column 'enc'"):
        read_log(path)
    log = read_log(path, "theta_rad=enc")
    assert log.theta_rad is not None and log.tip_acc_m_s2 is not None
    with pytest.raises(ProblemError, match="'nope'"):
        read_log(path, "theta_rad=enc,tip_acc_m_s2=nope")
    enc_only = MoveLog(log.t_s, log.torque_Nm, log.theta_rad, None)
    plant = wb_ocp.LinearWireBonder(inertia_factor=1.08)
    res = identify(enc_only, plant, "J,b")  # the encoder alone sees the rigid body
    np.testing.assert_allclose(res.estimate, [plant.params.J, plant.params.b], rtol=1e-6)
    assert set(res.rms) == {"theta"}


def test_sweep_and_api_take_the_plant_file(tmp_path):
    # one [plant] replacement serves every command: the sweep's workers get the replaced problem text
    from pathlib import Path

    from wb_ocp.sweep import sweep

    problem = Path(__file__).resolve().parent.parent / "problems" / "thesis" / "ascent_clamp.toml"
    pf = tmp_path / "fitted.toml"
    pf.write_text('[plant]\nkind = "wire-bonder-linear"\ninertia_factor = 1.6\nomega = 4324.0\n')
    out = sweep(problem, "omega_scale", [1.0], workers=1, plant_file=pf)
    prob = wb_ocp.load_problem(problem, plant_file=pf)
    assert prob.plant.params.omega == 4324.0
    direct = wb_ocp.solve(prob.plant, prob.move, prob.front_end, robust=prob.robust, **prob.front_end_options)
    assert out["results"][0]["move_time_s"] == pytest.approx(direct.move_time_s, rel=1e-9)
    assert wb_ocp.identify is wb_ocp.identification.identify


def test_lti_plant_entries():
    # A generic LTI plant (the linear wire bonder's matrices): fit A[1][1] = -b/J_eff and B[1] = 1/J_eff.
    # Source: eq. 6.22 with b x0.9, J x1.07 -> A[1][1] x 0.9/1.07, B[1] x 1/1.07; the tip row has neither.
    lin = wb_ocp.LinearWireBonder(inertia_factor=1.08)
    true_lin = lin.scaled(damping_scale=0.9, inertia_scale=1.07)

    def lti(p):
        return wb_ocp.LTIPlant(p.A, p.B, p.tip_row, position_index=0, position_unit="rad", input_unit="N*m")

    sol = wb_ocp.solve(lin, DESCENT, "bang-bang")
    log = synthesize_log(sol, lti(true_lin), 20000.0, encoder_bits=17, tip_noise_m_s2=0.5, seed=6)
    res = identify(log, lti(lin), "A[1][1],B[1]")
    np.testing.assert_allclose(res.estimate / res.start, [0.9 / 1.07, 1 / 1.07], rtol=1e-3)
    truth = [true_lin.A[1, 1], true_lin.B[1]]
    assert all(lo <= t <= hi for (lo, hi), t in zip(res.interval95, truth))
    assert res.plant_table()["A"][1][1] == pytest.approx(truth[0], rel=1e-3)
