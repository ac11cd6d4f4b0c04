"""Robust bang-bang on the linear model, re-simulated independently (issue 2 must-shows)."""

import numpy as np
import pytest

from wb_ocp.analysis import evaluate
from wb_ocp.design import solve, solve_problem
from wb_ocp.io import load_problem
from wb_ocp.ocp import Move
from wb_ocp.plants import LinearWireBonder, TwoMassPlant

MOVES = ["descent_first_bond", "ascent_loop", "descent_second_bond", "ascent_clamp", "rise_reset"]


@pytest.fixture(scope="module")
def designs(request):
    from tests.conftest import PROBLEMS

    out = {}
    for name in MOVES:
        prob = load_problem(PROBLEMS / "thesis" / f"{name}.toml")
        for r in (0, 1):
            out[name, r] = (prob, solve(prob.plant, prob.move, robust=r))
    return out


@pytest.mark.parametrize("name,thesis_ms", [("descent_first_bond", 7.04), ("ascent_loop", 5.52)])
def test_robust_bang_bang_matches_table_7_7(designs, name, thesis_ms):
    # Source: thesis Table 7.7, robust bang-bang shaped command; tolerance 0.5 % (SPEC 6)
    _, sol = designs[name, 1]
    assert sol.move_time_s * 1e3 == pytest.approx(thesis_ms, rel=5e-3)


@pytest.mark.parametrize("name", MOVES)
@pytest.mark.parametrize("robust", [0, 1])
def test_designed_move_resimulated(designs, name, robust):
    prob, sol = designs[name, robust]
    assert sol.status == "optimal"
    # every move time >= its rigid-body bound (SPEC 5.1)
    from wb_ocp.baselines.rigid_body import time_from_amplitude

    rb = prob.plant.rigid_body()
    bound = time_from_amplitude(prob.move.amplitude, prob.move.torque_limit, rb.inertia, rb.damping).move_time_s
    assert sol.move_time_s >= bound
    # re-simulated with scipy DOP853 (not the OCP's matrix exponential): at rest at the target
    rep, traj = evaluate(sol, prob.plant)
    assert abs(rep.end_position_error) <= 2e-4
    assert abs(rep.end_velocity) <= 1e-2
    assert rep.residual_vibration_m_s2 <= prob.move.vibration_limit
    assert np.max(np.abs(traj.u)) <= prob.move.torque_limit * (1 + 1e-12)


@pytest.mark.parametrize("name", MOVES)
def test_switch_times_satisfy_switching_function(designs, name):
    # Pontryagin: u = Tm sign(sigma), sigma = 0 at each switch (costate from the NLP multipliers)
    for r in (0, 1):
        chk = designs[name, r][1].checks["switching_function"]
        assert chk["sign_agreement"] == 1.0
        assert chk["sigma_at_switches"] < 1e-6


def test_robust_is_longer_than_nominal(designs):
    for name in MOVES:
        assert designs[name, 1][1].move_time_s > designs[name, 0][1].move_time_s


def test_robust_design_is_less_sensitive_to_omega(designs):
    # the point of SPEC 3.2: with omega 5 % off, the robust command rings less
    prob, s0 = designs["descent_first_bond", 0]
    _, s1 = designs["descent_first_bond", 1]
    off = prob.plant.scaled(omega_scale=1.05)
    assert evaluate(s1, off)[0].residual_vibration_m_s2 < 0.5 * evaluate(s0, off)[0].residual_vibration_m_s2


def test_two_mass_just_above_rigid_bound(problems_dir):
    # Source: thesis 6.6 -- rigid bound 0.4000 s, flexible time-optimal just above it.
    # 0.401643 s with 3 switches (robust 0): the minimum time of an LP on a 1000-step grid
    # (tests/test_two_mass_model.py, 0.4016438 s, an upper bound within 4e-7 s); rigid bound 0.40002 s.
    # (0.40549 s, pinned here before issue 12, was the optimum of a plant with k = m2 omega_n^2.)
    prob = load_problem(problems_dir / "two_mass.toml")
    sol = solve_problem(prob)
    assert 0.4000 < sol.move_time_s < 0.4100
    assert sol.move_time_s == pytest.approx(0.401643, abs=2e-6)
    assert len(sol.switch_times_s) == 3
    assert sol.checks["switching_function"]["sign_agreement"] == 1.0
    rep, _ = evaluate(sol, prob.plant)
    assert abs(rep.end_position_error) < 1e-6


def test_double_integrator_textbook(problems_dir):
    # Source: Kirk (1970) Example 5.4-1: xdd = u, |u| <= 1, (1, 0) -> (0, 0): t_f = 2 s, switch at 1 s
    sol = solve_problem(load_problem(problems_dir / "double_integrator.toml"))
    assert sol.move_time_s == pytest.approx(2.0, abs=1e-7)
    assert sol.switch_times_s == pytest.approx([1.0], abs=1e-7)
    assert sol.command.values[0] == pytest.approx(-1.0)


def test_solver_is_reused_for_a_second_move():
    from wb_ocp.ocp.cache import CACHE

    # the IPOPT stages' built solvers (the LTI fast path builds none: lti_fast=False selects the stages)
    p = LinearWireBonder(inertia_factor=1.15)
    solve(p, Move(0.0, 0.25), robust=1, lti_fast=False)
    hits = CACHE.hits
    s2 = solve(p, Move(0.0, 0.26), robust=1, lti_fast=False)
    assert CACHE.hits > hits
    assert s2.stats["build_time_s"] == 0.0


def test_two_mass_robust_order_two_is_longer():
    p = TwoMassPlant()
    t = [solve(p, Move(0.0, 1.0, torque_limit=100.0), robust=r).move_time_s for r in (0, 1, 2)]
    assert t[0] < t[1] < t[2]
