"""The independent simulation's two ways of running DOP853 (:mod:`wb_ocp.analysis.simulate`).

The fast way plans its DOP853 steps on the output grid (up to 16 output intervals a step, filled by DOP853's
dense output; one interval a step after a step fails), evaluates them in CasADi and keeps the result only if
every step passes scipy's own acceptance test; the source it is checked against is scipy's adaptive
``solve_ivp(method="DOP853")`` at the same tolerances (``rtol = 1e-10``, ``atol = 1e-12`` scaled), run by
forcing the fallback, and, on an LTI plant, the exact zero-order-hold propagation (a matrix exponential).
Both are accurate to ~1e-9 of the states' scale, so they must agree to 1e-8 of it (the tip acceleration, a
difference of large terms, to 1e-7 of its peak).
"""

from __future__ import annotations

import importlib
import math

import numpy as np
import pytest

from wb_ocp.command import Command
from wb_ocp.plants import LinearWireBonder, NonlinearWireBonder

sim_mod = importlib.import_module("wb_ocp.analysis.simulate")


def _adaptive(monkeypatch: pytest.MonkeyPatch, cmd: Command, plant, **kw):
    with monkeypatch.context() as m:
        m.setattr(sim_mod, "_grid_dop853", lambda *a, **k: None)
        return sim_mod.simulate(cmd, plant, **kw)


def _agree(a, b) -> None:
    assert np.array_equal(a.t, b.t)  # the same output grid
    scale = np.abs(b.x).max(axis=0)
    assert np.all(np.abs(a.x - b.x).max(axis=0) <= 1e-8 * scale)
    assert np.abs(a.tip - b.tip).max() <= 1e-7 * np.abs(b.tip).max()


def _drive_samples(plant, start: float, n: int, rate: float) -> Command:
    # a sampled command (the shape of a drive-rate design: 1.5 Nm bang-bang with a few intermediate samples),
    # then the gravity hold of the start position
    k = np.arange(n)
    v = np.where(k < n // 2, 1.5, -1.5) * np.cos(0.05 * k) ** 2
    return Command(np.arange(n + 1) / rate, v, "zoh", hold_after=plant.hold_input(start),
                   hold_before=plant.hold_input(start))


def test_grid_dop853_matches_adaptive_on_the_nonlinear_plant_with_lag(monkeypatch):
    plant = NonlinearWireBonder(amplifier_lag=True)
    start = math.radians(30.3)
    cmd = _drive_samples(plant, start, 120, 20e3)
    fast = sim_mod.simulate(cmd, plant, start=start)
    ref = _adaptive(monkeypatch, cmd, plant, start=start)
    assert (fast.method, ref.method) == ("DOP853 grid", "DOP853")
    _agree(fast, ref)


def test_grid_dop853_matches_adaptive_on_a_first_order_hold(monkeypatch):
    # a first-order hold: the input changes within each piece, so each stage sees its own input
    plant = LinearWireBonder()
    knots = np.linspace(0.0, 6e-3, 13)
    cmd = Command(knots, 1.2 * np.sin(2 * math.pi * knots / 6e-3), "foh")
    fast = sim_mod.simulate(cmd, plant)
    ref = _adaptive(monkeypatch, cmd, plant)
    assert (fast.method, ref.method) == ("DOP853 grid", "DOP853")
    _agree(fast, ref)


def test_grid_dop853_matches_the_exact_zero_order_hold(monkeypatch):
    # LTI plant, zero-order hold: the exact propagation (matrix exponential of each output step) is the source
    plant = LinearWireBonder()
    cmd = _drive_samples(plant, 0.0, 100, 10e3)
    fast = sim_mod.simulate(cmd, plant)
    monkeypatch.setattr(sim_mod, "STIFF_RADIANS", 0.0)
    exact = sim_mod.simulate(cmd, plant)
    assert (fast.method, exact.method) == ("DOP853 grid", "exact zoh")
    _agree(fast, exact)


def test_a_coarse_output_grid_fails_the_acceptance_test_and_runs_adaptive(monkeypatch):
    # 200 output samples over the move and its ~40 ms window: steps of ~0.2 ms, a third of a radian of the
    # 660 Hz mode, far outside rtol = 1e-10 for one 8th-order step: the grid is rejected and scipy's adaptive
    # DOP853 runs (its own steps, output on the same coarse grid), still agreeing with the exact propagation
    plant = LinearWireBonder()
    cmd = _drive_samples(plant, 0.0, 100, 10e3)
    monkeypatch.setattr(sim_mod, "MAX_SAMPLES", 200)
    coarse = sim_mod.simulate(cmd, plant)
    assert coarse.method == "DOP853"
    assert np.diff(coarse.t).max() > 1e-4
    monkeypatch.setattr(sim_mod, "STIFF_RADIANS", 0.0)
    _agree(coarse, sim_mod.simulate(cmd, plant))


class _StepLog:
    """Wraps the grid integrator's CasADi call: the length of every step it is given (padding excluded)."""

    def __init__(self, monkeypatch: pytest.MonkeyPatch) -> None:
        self.h: list[float] = []
        build = sim_mod._grid_step

        def logged(ode):
            def wrap(acc):
                def call(x, U, h, atol, rtol):
                    self.h.extend(float(v) for v in np.ravel(h) if v > 0)
                    return acc(x, U, h, atol, rtol)
                return call
            return {ch: wrap(acc) for ch, acc in build(ode).items()}
        monkeypatch.setattr(sim_mod, "_grid_step", logged)


def test_a_quiet_window_is_stepped_16_output_intervals_at_a_time(monkeypatch):
    # a pulse through a zero-vibration input shaper (two steps pi / omega_d apart, amplitudes 1 : K with
    # K = exp(-zeta pi / sqrt(1 - zeta^2))) leaves the LTI plant's flexible mode exactly at rest after it: the
    # move rings (its steps fail the 16-interval test and go on one interval a step), the window after it does
    # not, and is stepped 16 output intervals at a time; the samples inside those steps (DOP853's dense output)
    # agree with the exact zero-order-hold propagation to the same 1e-8 of each state's range
    plant = LinearWireBonder()
    (w, z), = plant.flexible_modes()
    tau = math.pi / (w * math.sqrt(1 - z * z))
    K = math.exp(-z * math.pi / math.sqrt(1 - z * z))
    a1, a2, T1 = 1 / (1 + K), K / (1 + K), 3e-3
    cmd = Command(np.array([0.0, tau, T1, T1 + tau]), 0.5 * np.array([a1, 1.0, a2]), "zoh")
    log = _StepLog(monkeypatch)
    fast = sim_mod.simulate(cmd, plant)
    assert fast.method == "DOP853 grid"
    window = int(np.count_nonzero(fast.t > cmd.duration_s))
    h_out = np.diff(fast.t)[-1]
    coarse = sum(1 for h in log.h if abs(h - 16 * h_out) < 1e-6 * h_out)
    assert coarse >= window // 16 - 1 and len(log.h) < 0.5 * (fast.t.size - 1)
    monkeypatch.setattr(sim_mod, "STIFF_RADIANS", 0.0)
    exact = sim_mod.simulate(cmd, plant)
    assert exact.method == "exact zoh"
    _agree(fast, exact)


def test_a_ringing_window_goes_on_one_output_interval_a_step(monkeypatch):
    # the drive samples above leave the 660 Hz mode ringing at ~1e3 m/s^2: a step of 16 output intervals (1.5
    # rad of it) fails the acceptance test, and the window goes on one interval a step from there; the
    # result still agrees with scipy's adaptive DOP853
    plant = NonlinearWireBonder(amplifier_lag=True)
    start = math.radians(30.3)
    cmd = _drive_samples(plant, start, 120, 20e3)
    log = _StepLog(monkeypatch)
    fast = sim_mod.simulate(cmd, plant, start=start)
    assert fast.method == "DOP853 grid"
    window = int(np.count_nonzero(fast.t > cmd.duration_s))
    h_out = np.diff(fast.t)[-1]
    fine = sum(1 for h in log.h if abs(h - h_out) < 1e-3 * h_out)
    assert fine >= window - 16  # the first coarse step of the window fails
    assert np.abs(fast.tip[fast.t > cmd.duration_s]).max() > 100.0
    _agree(fast, _adaptive(monkeypatch, cmd, plant, start=start))


def test_tip_acceleration_in_chunks_equals_one_map_bit_for_bit():
    """The re-simulation's tip acceleration on a non-LTI plant goes TIP_CHUNK samples a call through one cached
    mapped Function (the last chunk padded); source: the plant's tip Function mapped over all samples at once."""
    sim = sim_mod
    plant = NonlinearWireBonder(amplifier_lag=True).design_plant(2)
    rng = np.random.default_rng(5)
    for n in (1, sim.TIP_CHUNK - 1, sim.TIP_CHUNK, sim.TIP_CHUNK + 1, 3 * sim.TIP_CHUNK + 7):
        X = plant.rest_state(0.3)[None] + 1e-3 * rng.standard_normal((n, plant.nx))
        u = rng.standard_normal(n)
        want = np.asarray(plant.tip_acceleration.map(n)(X.T, u[None, :])).ravel()
        np.testing.assert_array_equal(sim._tip(plant, X, u), want)
