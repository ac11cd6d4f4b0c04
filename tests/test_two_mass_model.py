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


_STIFF_TIMES: dict[float, float] = {}


@pytest.mark.parametrize("omega_n", [1e3, 1e4, 1e5])
def test_stiff_mode_is_certified_and_bounded_by_an_lp(omega_n):
    # A stiff mode (hundreds to thousands of periods per 0.4 s move): the switching function oscillates inside
    # the long arcs and the end correction is two arcs shorter than a period (0.055 and 0.125 ms at 1e4 rad/s).
    # The LP + Newton path works in block-modal coordinates with a structure LP of 8 points per period and
    # certifies all three (before: 1e4 "unverified" at 0.40336 s, 1e5 a SolveError).
    # Sources: an upper bound from the LP of _lp_minimum_time on 4000 zero-order-hold steps (0.401109, 0.400135,
    # 0.400144 s: within 1e-6 and 5e-6 s of the design at 1e3 and 1e4; at 1e5 a step is 1.6 periods and the bound
    # loose), and the rigid body's minimum time (thesis 6.6: 0.4000208 s) as a lower bound.
    p = TwoMassPlant(m1=2.0, m2=2.0, b=0.5, omega_n=omega_n, zeta=0.05)
    mv = Move(0.0, 1.0, torque_limit=100.0, vibration_limit=10.0)
    sol = solve(p, mv)
    rigid = time_from_amplitude(1.0, 100.0, 4.0, 0.5).move_time_s
    T_lp, _ = _lp_minimum_time(p, p.rest_state(0.0), p.rest_state(1.0), 100.0, rigid, 1.02 * rigid, 4000, iters=18)
    assert sol.status == "optimal" and sol.stats["solver"] == "highs, newton"
    assert sol.checks["switching_function"]["sign_agreement"] == 1.0
    assert rigid < sol.move_time_s <= T_lp * (1 + 1e-9)
    assert len(sol.switch_times_s) == 3
    _STIFF_TIMES[omega_n] = sol.move_time_s


def test_stiff_limit_end_correction_scales_as_one_over_omega():
    # In the stiff limit the end correction is the same problem in the mode's own time omega t, so the
    # excess over the rigid body's time goes as c / omega: c = 1.0874, 1.0921, 1.0930 s*rad/s at 1e3, 1e4, 1e5.
    # Source: that self-similarity (an O(1/omega) relative change of c per decade); tolerance 1 % from 1e4 on.
    rigid = time_from_amplitude(1.0, 100.0, 4.0, 0.5).move_time_s
    mv = Move(0.0, 1.0, torque_limit=100.0, vibration_limit=10.0)
    c = {}
    for w in (1e4, 1e5):
        T = _STIFF_TIMES.get(w) or solve(TwoMassPlant(omega_n=w), mv).move_time_s
        c[w] = (T - rigid) * w
    assert 0.5 < c[1e4] < 2.0
    assert c[1e5] == pytest.approx(c[1e4], rel=0.01)


def test_stiff_two_mass_solves_and_evaluates_from_the_cli(tmp_path, problems_dir):
    # issue 12 item 2: two-mass with omega_n = 1e5 ("not controllable", then a SolveError before) solved and
    # judged by the CLI; the evaluation propagates the stiff plant exactly (40 s of DOP853 steps otherwise)
    import json
    import subprocess
    import sys

    prob = tmp_path / "stiff.toml"
    prob.write_text((problems_dir / "two_mass.toml").read_text().replace("omega_n = 100.0", "omega_n = 1e5"))
    out = subprocess.run([sys.executable, "-m", "wb_ocp.cli", "solve", str(prob), "--json"], capture_output=True,
                         text=True, timeout=300)
    assert out.returncode == 0, out.stderr
    d = json.loads(out.stdout)
    assert d["status"] == "optimal" and d["within_limit"] and d["at_rest"]
    assert 0.40002 < d["move_time_s"] < 0.40004  # between the rigid body's 0.4000208 s and the 1/omega law's 0.40003
