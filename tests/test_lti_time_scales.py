"""Slow, stiff, undamped and moving-start LTI plants (issue 12 item 2): each reproducer from the issue is
solved and evaluated, with its number derived here (analytic, or an LP on a fine grid that shares nothing with
the OCP: :func:`tests.test_two_mass_model._lp_minimum_time`).
"""

from __future__ import annotations

import importlib
import math

import pytest

from tests.test_two_mass_model import _lp_minimum_time
from wb_ocp import solve
from wb_ocp.analysis import evaluate, simulate
from wb_ocp.baselines.rigid_body import time_from_amplitude
from wb_ocp.errors import ProblemError
from wb_ocp.ocp.problem import Move
from wb_ocp.plants import LTIPlant, TwoMassPlant

# the module (wb_ocp.analysis.simulate is also the name of its function)
sim_mod = importlib.import_module("wb_ocp.analysis.simulate")



def _undamped(k: float) -> LTIPlant:
    # two unit masses, spring k, no damper at all (zeta = 0), force on mass 1, the move is mass 2's
    A = [[0, 1, 0, 0], [-k, 0, k, 0], [0, 0, 0, 1], [k, 0, -k, 0]]
    return LTIPlant(A, [0, 1, 0, 0], [k, 0, -k, 0], position_index=2, flexible_output=[0, 0, 1, 0])


def test_seconds_scale_undamped_lti_solved_and_evaluated():
    # the reproducer: evaluation died in numpy.linspace ("array is too big"): round-off gave the
    # undamped mode zeta = +5e-17 (a window of 1e17 s) and split the rigid double zero into a "mode" at 2e-9 rad/s
    k = 0.3
    p = _undamped(k)
    (w, z), = p.flexible_modes()
    assert w == pytest.approx(math.sqrt(2 * k), rel=1e-12) and z == 0.0  # omega^2 = k (1/m1 + 1/m2)
    period = 2 * math.pi / w  # 8.1 s
    sol = solve(p, Move(0.0, 1.0, torque_limit=1.0))
    rep, traj = evaluate(sol, p)
    window = traj.t[-1] - sol.move_time_s
    assert 10 * period <= window <= sim_mod.MAX_WINDOW_PERIODS * period * (1 + 1e-12)
    assert len(traj.t) <= sim_mod.MAX_SAMPLES + 10
    assert abs(rep.end_position_error) < 1e-8 and rep.residual_vibration_m_s2 < 1e-6 and rep.within_limit
    # minimum time: an LP on a 400-step grid bounds it from above, the rigid body (2 kg) from below
    rigid = time_from_amplitude(1.0, 1.0, 2.0, 0.0).move_time_s
    N = 400
    T_lp, _ = _lp_minimum_time(p, p.rest_state(0.0), p.rest_state(1.0), 1.0, rigid, 3 * rigid, N)
    assert rigid < sol.move_time_s <= T_lp + 1e-9
    assert T_lp - sol.move_time_s < 0.01 * T_lp / N


def test_samples_are_bounded(monkeypatch):
    # a fast mode in a long window is sampled more coarsely, not exhaust memory
    p = TwoMassPlant(omega_n=1e4)
    monkeypatch.setattr(sim_mod, "MAX_SAMPLES", 1000)
    cmd = time_from_amplitude(1e-3, 100.0, 4.0, 0.5).command()
    traj = simulate(cmd, p, after_s=0.05)
    unbounded = (cmd.duration_s + 0.05) * 1e4 / (2 * math.pi) * sim_mod.SAMPLES_PER_PERIOD  # 5300 samples
    assert unbounded > 5 * 1000 and len(traj.t) <= 1000 + 4


def test_stiff_two_mass_is_controllable():
    # omega_n = 1e5 was rejected as "not controllable" (a row-scaled PBH with an absolute tolerance)
    for wn in (1e5, 1e7, 0.01):
        (w, z), = TwoMassPlant(omega_n=wn, b=0.0).flexible_modes()
        assert w == pytest.approx(wn, rel=1e-8) and z == pytest.approx(0.05, rel=1e-6)


@pytest.mark.parametrize("A,B", [
    ([[0, 1, 0, 0], [-1e4, 0, 0, 0], [0, 0, 0, 1], [0, 0, -1e4, 0]], [0, 1, 0, 1]),  # two equal modes, one input
    ([[0, 1], [0, 0]], [1, 0]),  # input on the position: the velocity is out of reach
    ([[0, 1, 0, 0], [0, 0, 0, 0], [0, 0, 0, 1], [0, 0, -1e10, -1e3]], [0, 1, 0, 0]),  # a fast mode, not driven
])
def test_uncontrollable_plants_are_still_refused(A, B):
    with pytest.raises(ProblemError, match="not controllable"):
        LTIPlant(A, B, [0.0] * len(B))


def test_double_integrator_from_a_moving_start():
    # x'' = u, |u| <= 1 from (1, 5) to rest at 0 ("Infeasible" before): brake for v0 = 5 s (u = -1, reaching
    # x = 1 + v0^2/2 = 13.5), then rest to rest over d = 13.5 in 2 sqrt(d): T = v0 + 2 sqrt(x0 + v0^2/2)
    # = 12.348 s, one switch at v0 + sqrt(d) (the arcs u = -1 merge). (The brief's "5 + sqrt(2 (25/2 + 1))" = 10.20
    # drops the factor 2 of the rest-to-rest time 2 sqrt(d).)
    x0, v0 = 1.0, 5.0
    d = x0 + v0**2 / 2
    T = v0 + 2 * math.sqrt(d)
    p = LTIPlant([[0, 1], [0, 0]], [0, 1], [0, 0], 1.0, 0, state_names=("x", "v"))
    sol = solve(p, Move(x0, 0.0, torque_limit=1.0, start_state=(x0, v0), end_state=(0.0, 0.0)))
    assert sol.move_time_s == pytest.approx(T, abs=1e-7)
    assert sol.switch_times_s == pytest.approx([v0 + math.sqrt(d)], abs=1e-6)
    rep, _ = evaluate(sol, p)  # simulated from the move's own start state, not from rest
    assert abs(rep.end_position_error) < 1e-8 and abs(rep.end_velocity) < 1e-8


def test_very_soft_two_mass():
    # omega_n = 0.01 rad/s ("Infeasible" before): the tip moves through a spring of 1e-4 N/m, far longer
    # than the old search box (20 x the 0.4 s rigid bound = 8 s); checked against an LP on a 500-step grid
    p = TwoMassPlant(omega_n=0.01)
    sol = solve(p, Move(0.0, 1.0, torque_limit=100.0))
    assert sol.move_time_s > 20 * time_from_amplitude(1.0, 100.0, 4.0, 0.5).move_time_s
    N = 500
    T_lp, _ = _lp_minimum_time(p, p.rest_state(0.0), p.rest_state(1.0), 100.0, 10.0, 40.0, N)
    assert sol.move_time_s <= T_lp + 1e-9 and T_lp - sol.move_time_s < 0.01 * T_lp / N
    rep, _ = evaluate(sol, p)
    assert abs(rep.end_position_error) < 1e-7 and rep.within_limit


def test_single_integrator():
    # x' = u, |u| <= 1 ("no rigid-body mode" before): a first-order rigid body, one arc of d / |u|max = 1 s
    p = LTIPlant([[0.0]], [1.0], [0.0])
    sol = solve(p, Move(0.0, 1.0, torque_limit=1.0))
    assert sol.move_time_s == pytest.approx(1.0, abs=1e-9) and sol.switch_times_s == []
    rep, _ = evaluate(sol, p)
    assert abs(rep.end_position_error) < 1e-9


def test_stiff_zero_order_hold_is_propagated_exactly_and_agrees_with_dop853(monkeypatch):
    # A stiff LTI plant (more than 2000 turns of its fastest mode over the simulated span) is propagated
    # exactly on the output grid: at omega_n = 1e5 DOP853 took 4.5 million right-hand sides (40 s).
    # Source for the exact path: DOP853 itself (rtol 1e-10) on a plant where both run (omega_n = 1e3, a
    # 0.4 s bang-bang move and its window): states within 1e-9 of their scale, tip acceleration within 1e-6
    # of its peak.
    import numpy as np

    mv = Move(0.0, 1.0, torque_limit=100.0, vibration_limit=10.0)
    p = TwoMassPlant(omega_n=1e3)
    sol = solve(p, mv)
    ref = simulate(sol, p)
    monkeypatch.setattr(sim_mod, "STIFF_RADIANS", 0.0)
    exact = simulate(sol, p)
    assert (ref.method, exact.method) == ("DOP853 grid", "exact zoh")
    assert np.array_equal(ref.t, exact.t)
    scale = np.abs(ref.x).max(axis=0)
    assert np.abs(exact.x - ref.x).max(axis=0) == pytest.approx(0.0, abs=1e-9 * scale.max())
    assert np.abs(exact.tip - ref.tip).max() <= 1e-6 * np.abs(ref.tip).max()
    monkeypatch.undo()
    stiff = TwoMassPlant(omega_n=1e5)
    assert simulate(time_from_amplitude(1.0, 100.0, 4.0, 0.5).command(), stiff).method == "exact zoh"
