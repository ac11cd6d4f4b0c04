"""Nonlinear slider-crank wire bonder (SPEC 3.3): EOM, energy, geometry, rest, linearisation, variants."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from wb_ocp import kinematics
from wb_ocp.errors import ProblemError
from wb_ocp.params import THESIS_MACHINE, MachineParams
from wb_ocp.plants.linear import LinearWireBonder
from wb_ocp.plants.slider_crank import NonlinearWireBonder

P = THESIS_MACHINE
LO, HI = P.theta_range_rad


def x_P(theta: float | np.ndarray) -> np.ndarray:
    return kinematics.slider_position(np.asarray(theta, float), P.r1, P.r2, P.l, np)


def fd(f, theta: float, h: float = 1e-5) -> float:
    return float((f(theta + h) - f(theta - h)) / (2 * h))


@pytest.mark.parametrize("scales", [{}, {"inertia_scale": 1.3, "damping_scale": 0.6}])
def test_derived_eom_equals_eq_4_25(scales: dict[str, float]) -> None:
    plant = NonlinearWireBonder(**scales)
    J = P.J * scales.get("inertia_scale", 1.0)
    mP = P.mP * scales.get("inertia_scale", 1.0)
    b = P.b * scales.get("damping_scale", 1.0)

    def J1(theta: float) -> float:  # eq. 4.15, written out independently of the plant
        phi = math.asin((P.r1 * math.sin(theta) + P.l) / P.r2)
        return J + mP * P.r1**2 * math.sin(theta + phi) ** 2 / math.cos(phi) ** 2

    rng = np.random.default_rng(0)
    for _ in range(50):
        theta, theta_dot = rng.uniform(LO, HI), rng.uniform(-300, 300)
        u = rng.uniform(-P.torque_limit, P.torque_limit)
        dU = -mP * P.g * fd(x_P, theta)
        # Source: thesis eq. 4.25, J1 thdd + 1/2 J1' thd^2 + b thd + dU/dtheta = u (SPEC 3.3)
        expected = (u - 0.5 * fd(J1, theta) * theta_dot**2 - b * theta_dot - dU) / J1(theta)
        x = np.array([theta, theta_dot, 0.0, 0.0])
        thdd = float(plant.ode(x, u)[1])
        # tolerance: central differences with h = 1e-5 rad are good to ~1e-9 relative
        assert thdd == pytest.approx(expected, rel=1e-7, abs=1e-6)
        assert float(plant.J1(theta)) == pytest.approx(J1(theta), rel=1e-12)


def test_energy_is_conserved_without_damping_and_input() -> None:
    plant = NonlinearWireBonder(P.replace(b=0.0))
    energy = plant.lagrangian.energy

    def rhs(t: float, x: np.ndarray) -> np.ndarray:
        return np.array(plant.ode(x, 0.0)).ravel()

    x0 = plant.rest_state(0.2)
    x0[1] = 40.0  # rad/s
    sol = solve_ivp(rhs, (0.0, 0.02), x0, method="DOP853", rtol=1e-10, atol=1e-12, dense_output=False)
    assert sol.success
    assert abs(sol.y[0, -1] - sol.y[0, 0]) > 0.3  # it really moved (through the nonlinear region)
    E = np.array([float(energy(x[0], x[1])) for x in sol.y.T])
    # Source: T + U is a first integral of an undamped, unforced Lagrangian system
    assert np.max(np.abs(E - E[0])) / abs(E[0]) < 1e-8


def test_power_balance_with_damping_and_torque() -> None:
    plant = NonlinearWireBonder()
    x = np.array([0.4, 25.0, 0.0, 0.0])
    u = 0.3
    xdot = np.array(plant.ode(x, u)).ravel()
    h = 1e-7
    dE = (float(plant.lagrangian.energy(x[0] + h * xdot[0], x[1] + h * xdot[1]))
          - float(plant.lagrangian.energy(x[0] - h * xdot[0], x[1] - h * xdot[1]))) / (2 * h)
    # Source: dE/dt = (u - b thd) thd for a Lagrangian system with R = 1/2 b thd^2
    assert dE == pytest.approx((u - P.b * x[1]) * x[1], rel=1e-6)


def test_peak_inertia_is_1_6_J_at_50_deg() -> None:
    plant = NonlinearWireBonder()
    # Source: thesis Fig. 4.7 / section 4.9, SPEC 2: J1 peaks at 1.6 J at theta = 50 deg
    assert float(plant.J1(math.radians(50.0))) / P.J == pytest.approx(1.600, abs=1e-3)
    grid = np.radians(np.linspace(-30.0, 120.0, 15001))
    ratio = plant.J1(grid) / P.J
    assert math.degrees(grid[np.argmax(ratio)]) == pytest.approx(50.0, abs=0.5)
    assert ratio.max() == pytest.approx(1.600, abs=1e-3)
    # J1 >= J everywhere: rigid_body() = (J, b) gives lower bounds
    assert ratio.min() >= 1.0 - 1e-12
    assert plant.rigid_body().inertia == P.J and plant.rigid_body().damping == P.b


def test_slider_descends_as_crank_angle_decreases() -> None:
    plant = NonlinearWireBonder()
    # Source: SPEC 3.3 says dx_P/dtheta < 0 for -30..105 deg. With the Table 4.2 geometry the
    # slider actually turns round at theta + Phi = 180 deg, i.e. at 103.4 deg: check -30..103 deg
    # and that the turn lies just below 105 deg.
    grid = np.radians(np.linspace(-30.0, 103.0, 2001))
    lever = plant.slider_lever(grid)
    assert np.all(lever < 0)
    np.testing.assert_allclose(lever, [fd(x_P, t, 1e-6) for t in grid], rtol=1e-6, atol=1e-12)
    fine = np.radians(np.linspace(100.0, 110.0, 10001))
    turn = math.degrees(fine[np.argmax(plant.slider_lever(fine) >= 0)])
    assert 103.0 < turn < 105.0


@pytest.mark.parametrize("lag", [False, True])
@pytest.mark.parametrize("theta_deg", [-30.0, 0.0, 16.5, 50.0, 100.0, 120.0])
def test_hold_torque_holds_the_plant_at_rest(lag: bool, theta_deg: float) -> None:
    plant = NonlinearWireBonder(amplifier_lag=lag)
    theta = math.radians(theta_deg)
    u_hold = plant.hold_input(theta)
    # Source: dU/dtheta = -mP g dx_P/dtheta (U = -mP g x_P, SPEC 3.3)
    assert u_hold == pytest.approx(-P.mP * P.g * fd(x_P, theta), rel=1e-7)
    x = plant.rest_state(theta)
    np.testing.assert_allclose(np.array(plant.ode(x, u_hold)).ravel(), 0.0, atol=1e-9)
    assert abs(float(plant.tip_acceleration(x, u_hold))) < 1e-9
    # without the hold torque the crank falls (the slider goes down: theta decreases where dx_P/dtheta < 0)
    if not lag and theta_deg < 100.0:
        assert float(plant.ode(x, 0.0)[1]) < 0


@pytest.mark.parametrize("order", [1, 2, 3])
@pytest.mark.parametrize("lag", [False, True])
def test_robustified_rest_state_is_an_equilibrium(order: int, lag: bool) -> None:
    plant = NonlinearWireBonder(amplifier_lag=lag).robustified(order)
    assert plant.robust_order == order
    n0 = 5 if lag else 4
    assert plant.nx == n0 + 2 * order
    assert plant.state_names[n0:n0 + 2] == ("mode0_copy1", "mode0_copy1_rate")
    theta = 0.3
    x = plant.rest_state(theta)
    np.testing.assert_allclose(x[n0::2], float(x_P(theta)), rtol=1e-15)
    np.testing.assert_allclose(np.array(plant.ode(x, plant.hold_input(theta))).ravel(), 0.0, atol=1e-9)


def test_robust_copies_are_in_series() -> None:
    plant = NonlinearWireBonder().robustified(2)
    x = plant.rest_state(0.0)
    x[2] += 1e-6  # displace the first mode only: copy 1 feels it, copy 2 does not (yet)
    xdot = np.array(plant.ode(x, plant.hold_input(0.0))).ravel()
    w = P.omega
    assert xdot[5] == pytest.approx(w**2 * 1e-6, rel=1e-9)
    assert xdot[7] == pytest.approx(0.0, abs=1e-12)


def test_tip_acceleration_is_ydd_without_gain() -> None:
    plant = NonlinearWireBonder()
    x = np.array([0.5, 10.0, 0.0241, 0.02])
    a = float(plant.tip_acceleration(x, 0.1))
    # Source: SPEC 3.3, tip acceleration = ydd (m/s^2), ydd = omega^2 (x_P - y) - 2 zeta omega yd
    expected = P.omega**2 * (float(x_P(0.5)) - x[2]) - 2 * P.zeta * P.omega * x[3]
    assert a == pytest.approx(expected, rel=1e-12)
    assert a == pytest.approx(float(plant.ode(x, 0.1)[3]), rel=1e-12)


@pytest.mark.parametrize("lag", [False, True])
def test_linearize_matrices_match_finite_differences(lag: bool) -> None:
    plant = NonlinearWireBonder(amplifier_lag=lag).robustified(1)
    theta0 = math.radians(20.0)
    A, B = plant.linearize_matrices(theta0)
    x0, u0 = plant.rest_state(theta0), plant.hold_input(theta0)
    f = lambda x, u: np.array(plant.ode(x, u)).ravel()  # noqa: E731
    A_fd = np.zeros_like(A)
    for j in range(plant.nx):
        h = 1e-6 * max(1.0, abs(x0[j]))
        e = np.eye(plant.nx)[j] * h
        A_fd[:, j] = (f(x0 + e, u0) - f(x0 - e, u0)) / (2 * h)
    B_fd = (f(x0, u0 + 1e-6) - f(x0, u0 - 1e-6)) / 2e-6
    # tolerance: central differences, relative to each row's scale (omega^2 ~ 1.7e7 entries)
    scale = np.maximum(np.abs(A).max(axis=1, keepdims=True), 1.0)
    np.testing.assert_allclose(A / scale, A_fd / scale, atol=1e-7)
    np.testing.assert_allclose(B, B_fd, rtol=1e-7, atol=1e-6)


def test_linearize_ties_to_the_linear_plant() -> None:
    plant = NonlinearWireBonder(damping_scale=1.2).robustified(1)
    theta0 = math.radians(50.0)
    lin = plant.linearize(theta0)
    assert isinstance(lin, LinearWireBonder)
    # Source: SPEC 2 / Table 4.4, linearised default inertia factor 1.6 (at the J1 peak, 50 deg)
    assert lin.inertia_factor == pytest.approx(1.600, abs=1e-3)
    assert lin.robust_order == 1 and lin.scales["damping_scale"] == 1.2
    A, B = plant.linearize_matrices(theta0)
    # rigid-body rows agree (damping and input gain); the linear model drops the gravity stiffness
    assert lin.A[1, 1] == pytest.approx(A[1, 1], rel=1e-12)
    assert lin.B[1] == pytest.approx(B[1], rel=1e-12)
    assert plant.linearize(theta0, inertia_factor=1.08).inertia_factor == 1.08


def test_effective_inertia_is_the_angle_average() -> None:
    from scipy.integrate import quad

    plant = NonlinearWireBonder()
    a, b = math.radians(30.3), 0.0
    expected = quad(lambda t: float(plant.J1(t)), b, a, epsabs=0, epsrel=1e-13)[0] / (a - b)
    assert plant.effective_inertia(a, b) == pytest.approx(expected, rel=1e-12)
    assert plant.effective_inertia(b, a) == pytest.approx(expected, rel=1e-12)
    assert plant.effective_inertia(0.4, 0.4) == pytest.approx(float(plant.J1(0.4)), rel=1e-15)


def test_spec_round_trip_rebuilds_the_plant() -> None:
    plant = NonlinearWireBonder(P.replace(J=4e-5), amplifier_lag=True, omega_scale=1.1,
                                zeta_scale=0.9, inertia_scale=1.05, damping_scale=0.8).robustified(2)
    spec = plant.spec()
    assert spec["kind"] == "wire-bonder-nonlinear" and spec["robust_order"] == 2
    scales = {k: spec[k] for k in ("omega_scale", "zeta_scale", "inertia_scale", "damping_scale")}
    again = NonlinearWireBonder(params=MachineParams(**spec["params"]), amplifier_lag=spec["amplifier_lag"],
                                **scales).robustified(spec["robust_order"])
    assert again.spec() == spec
    x = plant.rest_state(0.2) + 1e-4
    np.testing.assert_array_equal(np.array(plant.ode(x, 0.5)), np.array(again.ode(x, 0.5)))


def test_scaled_multiplies_and_keeps_variants() -> None:
    plant = NonlinearWireBonder(omega_scale=1.1).with_amplifier_lag().robustified(1)
    s = plant.scaled(omega_scale=2.0, inertia_scale=1.5)
    assert s.amplifier_lag and s.robust_order == 1 and s.nx == plant.nx
    assert s.scales["omega_scale"] == pytest.approx(2.2) and s.scales["inertia_scale"] == 1.5
    assert s.omega_eff == pytest.approx(2.2 * P.omega)
    assert float(s.J1(0.0)) == pytest.approx(1.5 * float(plant.J1(0.0)), rel=1e-12)
    with pytest.raises(ProblemError, match="omega_scal"):
        plant.scaled(omega_scal=1.0)
    with pytest.raises(ProblemError, match="damping_scale"):
        plant.scaled(damping_scale=-1.0)


def test_scaled_plants_are_made_once_per_scales() -> None:
    # Plant.scaled keeps the plants it made (SCALED_MEMO): the same scales give the same object, other scales
    # another; each is the plant a fresh construction gives (its spec). Source: NonlinearWireBonder built directly.
    import wb_ocp.plants.base as base

    plant = NonlinearWireBonder(amplifier_lag=True).robustified(2)
    a, b = plant.scaled(omega_scale=1.05, inertia_scale=0.9), plant.scaled(inertia_scale=0.9, omega_scale=1.05)
    c = plant.scaled(omega_scale=0.95)
    assert a is b and a is not c
    fresh = NonlinearWireBonder(amplifier_lag=True, omega_scale=1.05, inertia_scale=0.9).robustified(2)
    assert a.spec() == fresh.spec() and c.spec()["omega_scale"] == 0.95
    for k in range(base.SCALED_MEMO + 1):  # the oldest is dropped beyond the memo's size, and made again
        plant.scaled(damping_scale=1.0 + 1e-3 * (k + 1))
    assert plant.scaled(omega_scale=1.05, inertia_scale=0.9) is not a
    assert plant.scaled(omega_scale=1.05, inertia_scale=0.9).spec() == fresh.spec()


def test_bad_arguments_name_the_key() -> None:
    with pytest.raises(ProblemError, match="robust"):
        NonlinearWireBonder().robustified(-1)
    with pytest.raises(ProblemError, match="zeta_scale"):
        NonlinearWireBonder(zeta_scale=40.0)
    with pytest.raises(ProblemError, match="params"):
        NonlinearWireBonder(params={"J": 1.0})  # type: ignore[arg-type]


def test_position_range_and_base_rk4_discretisation() -> None:
    plant = NonlinearWireBonder().robustified(1)
    assert plant.position_range() == pytest.approx((math.radians(-30.0), math.radians(120.0)))
    with pytest.raises(ProblemError, match="operating range"):
        plant.check_position(math.radians(130.0))
    F = plant.discretize()
    x = plant.rest_state(0.1)
    u = plant.hold_input(0.1)
    np.testing.assert_allclose(np.array(F(x, u, u, 1e-4)).ravel(), x, atol=1e-12)
