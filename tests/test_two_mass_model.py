"""The two-mass example of thesis section 6.6 (issue 12 item 1): its spring, its mode, and its minimum time
checked independently of the bang-bang front end.

Sources: thesis 6.6 / Table 6.2 (M1 = M2 = 2 kg, b = 0.5 N*s/m, omega_n = 100 rad/s, zeta = 0.05, with
``omega_n = sqrt(k (1/M1 + 1/M2))``), SPEC 3.4 (k = 1e4 N/m, c = 10 N*s/m); the minimum time from a linear
program on a fine zero-order-hold grid written here (scipy's HiGHS), which shares nothing with the OCP.
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy.linalg import expm
from scipy.optimize import linprog

from wb_ocp import Move, load_problem, solve, solve_problem
from wb_ocp.baselines.rigid_body import time_from_amplitude
from wb_ocp.plants import TwoMassPlant


def _spring_damper(p: TwoMassPlant) -> tuple[float, float]:
    # A[3] = [k/m2, c/m2, -k/m2, -c/m2]
    m2 = p.parameters["m2"]
    return p.A[3, 0] * m2, p.A[3, 1] * m2


def _mode(A: np.ndarray) -> tuple[float, float]:
    lam = max(np.linalg.eigvals(A), key=lambda v: v.imag)
    return abs(lam), -lam.real / abs(lam)


def test_spring_and_damper_are_spec_numbers():
    # SPEC 3.4: k = 1e4 N/m, c = 10 N*s/m for M1 = M2 = 2 kg, omega_n = 100 rad/s, zeta = 0.05
    k, c = _spring_damper(TwoMassPlant())
    assert k == pytest.approx(1e4, rel=1e-12)
    assert c == pytest.approx(10.0, rel=1e-12)


@pytest.mark.parametrize("m1,m2", [(2.0, 2.0), (1.0, 3.0), (5.0, 0.5)])
def test_flexible_mode_is_omega_n_and_zeta(m1, m2):
    # without the damper to ground the relative coordinate is exactly a mode at omega_n, zeta
    # (omega_n^2 = k (1/m1 + 1/m2), thesis eq. 6.25)
    w, z = _mode(TwoMassPlant(m1=m1, m2=m2, b=0.0).A)
    assert w == pytest.approx(100.0, rel=1e-10)
    assert z == pytest.approx(0.05, rel=1e-9)


def test_default_plant_mode_with_damper_to_ground():
    # b couples in weakly: to first order the mode gains b (m2/(m1+m2))^2 / (2 mu omega_n) = 0.000625
    # of damping (mu = 1 kg) and keeps omega_n to 1e-6
    p = TwoMassPlant()
    w, z = _mode(p.A)
    assert w == pytest.approx(100.0, rel=1e-6)
    assert z == pytest.approx(0.05 + 0.5 * 0.25 / (2 * 1.0 * 100.0), abs=1e-6)
    (wf, zf), = p.flexible_modes()
    assert (wf, zf) == pytest.approx((w, z), rel=1e-12)


def _lp_minimum_time(plant, x0, x1, limit, lo, hi, N, iters=22) -> tuple[float, np.ndarray]:
    """Shortest ``T`` in ``[lo, hi]`` for which ``N`` zero-order-hold steps of ``|u| <= limit`` reach
    ``x1`` from ``x0`` exactly (bisection on LP feasibility). An upper bound of the continuous optimum
    that converges to it as N grows."""
    n = plant.nx

    def lp(T):
        M = np.zeros((n + 1, n + 1))
        M[:n, :n], M[:n, n] = plant.A * T / N, plant.B * T / N
        E = expm(M)
        Phi, G = E[:n, :n], E[:n, n]
        cols, v = np.empty((n, N)), G.copy()
        for k in range(N - 1, -1, -1):
            cols[:, k] = v
            v = Phi @ v
        rhs = x1 - np.linalg.matrix_power(Phi, N) @ x0
        s = np.abs(cols).max(axis=1)
        return linprog(np.zeros(N), A_eq=cols / s[:, None], b_eq=rhs / s, bounds=[(-limit, limit)] * N,
                       method="highs")

    assert lp(hi).status == 0 and lp(lo).status != 0
    for _ in range(iters):
        mid = 0.5 * (lo + hi)
        lo, hi = (lo, mid) if lp(mid).status == 0 else (mid, hi)
    return hi, lp(hi).x


def test_minimum_time_and_switches_match_an_lp_on_a_fine_grid(problems_dir):
    prob = load_problem(problems_dir / "two_mass.toml")
    sol = solve_problem(prob)
    p, mv = prob.plant, prob.move
    rigid = time_from_amplitude(1.0, 100.0, 4.0, 0.5).move_time_s  # thesis 6.6: 0.4000 s, a lower bound
    N = 1000
    T_lp, u = _lp_minimum_time(p, p.rest_state(mv.start), p.rest_state(mv.end), 100.0, rigid, 1.05 * rigid, N)
    # the grid optimum bounds the continuous one from above and is within a small fraction of a step of it
    assert sol.move_time_s <= T_lp + 1e-9
    assert T_lp - sol.move_time_s < 0.01 * T_lp / N
    assert sol.move_time_s > rigid
    # same switch structure: the LP's sign changes sit within two grid steps of the exact switches
    sw = (np.flatnonzero(np.diff(np.sign(np.round(u / 100.0, 6))) != 0) + 1) * T_lp / N
    assert len(sw) == len(sol.switch_times_s) == 3
    assert np.asarray(sol.switch_times_s) == pytest.approx(sw, abs=2 * T_lp / N)
    assert sol.checks["switching_function"]["sign_agreement"] == 1.0


@pytest.mark.parametrize("omega_n", [1e3, 1e4])
def test_stiff_mode_is_never_a_false_optimum(omega_n):
    # A stiff mode (hundreds of periods per 0.4 s move): the switching function oscillates inside the long
    # arcs and the end correction is a few periods long. The check samples sigma at 8 points per period of
    # the fastest mode and looks inside short arcs too; before, the 1e4 rad/s design (0.40336 s) and the
    # 1e3 rad/s one (0.401481 s) passed it although an LP on a grid reaches the target sooner.
    # Source: the LP of _lp_minimum_time on 2000 zero-order-hold steps, an upper bound of the optimum.
    p = TwoMassPlant(m1=2.0, m2=2.0, b=0.5, omega_n=omega_n, zeta=0.05)
    mv = Move(0.0, 1.0, torque_limit=100.0, vibration_limit=10.0)
    sol = solve(p, mv)
    rigid = time_from_amplitude(1.0, 100.0, 4.0, 0.5).move_time_s
    T_lp, _ = _lp_minimum_time(p, p.rest_state(0.0), p.rest_state(1.0), 100.0, rigid, 1.02 * rigid, 2000, iters=18)
    if sol.status == "optimal":
        assert sol.move_time_s <= T_lp * (1 + 1e-6)
        assert sol.checks["switching_function"]["sign_agreement"] == pytest.approx(1.0)
    else:  # an honest "unverified", with the failed check on record
        assert sol.status == "unverified" and sol.checks["switching_function"]["sign_agreement"] < 0.99
    if omega_n == 1e3:  # the LP + Newton path certifies this one
        assert sol.status == "optimal"
