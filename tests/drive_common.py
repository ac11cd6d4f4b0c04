"""Shared builders for the drive tests (issue 10): a command exact on a drive grid, and an
independent zero-order-hold propagation (scipy expm), neither of which wb_ocp's drive code uses."""

from __future__ import annotations

import numpy as np
from scipy.linalg import expm

from tests.conftest import PROBLEMS
from wb_ocp.baselines.pao_lsq import solve_lsq
from wb_ocp.io import load_problem
from wb_ocp.solution import Solution

DESCENT = PROBLEMS / "thesis" / "descent_first_bond.toml"


def lsq_solution(rate_hz: float = 20000.0, torque_reserve: float = 0.1, problem=DESCENT) -> Solution:
    """The thesis's discrete least squares (section 6.3.1) on the nominal linear plant at
    ``Ts = 1/rate_hz``, with ``torque_reserve`` of Tm kept out, as a solution designed at that rate.

    ``front_end`` says "bang-bang" only so that the solution file reader accepts it (no decision).
    """
    prob = load_problem(problem)
    move = prob.move.replace(drive_rate_hz=float(rate_hz), torque_reserve=float(torque_reserve))
    r = solve_lsq(prob.plant, move.start, move.end, move.design_torque_limit, 1.0 / rate_hz)
    return Solution("optimal", r.command, move, prob.plant.spec(), "bang-bang", stats={"method": "pao-lsq"})


def zoh_step(A: np.ndarray, B: np.ndarray, h: float) -> tuple[np.ndarray, np.ndarray]:
    """Exact ZOH ``(Phi, Gamma)`` of ``x' = A x + B u`` over ``h`` from the augmented exponential."""
    n = A.shape[0]
    M = np.zeros((n + 1, n + 1))
    M[:n, :n], M[:n, n] = A, np.ravel(B)
    E = expm(M * h)
    return E[:n, :n], E[:n, n]


def play_zoh(plant, rows: np.ndarray, rate_hz: float, x0: np.ndarray, hold_after: float = 0.0,
             sub: int = 40, after_s: float = 0.03) -> tuple[np.ndarray, float]:
    """Play ``rows`` (each held 1/rate) then ``hold_after`` on an LTI plant, exactly, with ``sub``
    output points per sample. Returns the state at the end of the rows and the largest |tip
    acceleration| after it (m/s^2)."""
    A, B = np.asarray(plant.A, float), np.asarray(plant.B, float)
    c, d = np.asarray(plant.tip_row, float), float(plant.tip_feedthrough)
    Ts = 1.0 / rate_hz
    Phi, Gam = zoh_step(A, B, Ts)
    x = np.asarray(x0, float).copy()
    for u in rows:
        x = Phi @ x + Gam * u
    x_end = x.copy()
    h = Ts / sub
    Ph, Gh = zoh_step(A, B, h)
    peak = abs(c @ x + d * hold_after)
    for _ in range(int(round(after_s / h))):
        x = Ph @ x + Gh * hold_after
        peak = max(peak, abs(c @ x + d * hold_after))
    return x_end, peak


def zoh_tip_peak(plant, rows: np.ndarray, rate_hz: float, x0: np.ndarray, from_index: int, sub: int = 40) -> float:
    """Largest |tip acceleration| on ``[from_index / rate, len(rows) / rate]`` when ``rows`` are
    played (each held 1/rate) on an LTI plant, exactly, with ``sub`` points per sample."""
    A, B = np.asarray(plant.A, float), np.asarray(plant.B, float)
    c, d = np.asarray(plant.tip_row, float), float(plant.tip_feedthrough)
    Phi, Gam = zoh_step(A, B, 1.0 / rate_hz / sub)
    x = np.asarray(x0, float).copy()
    peak = 0.0
    for k, u in enumerate(rows):
        for _ in range(sub):
            if k >= from_index:
                peak = max(peak, abs(c @ x + d * u))
            x = Phi @ x + Gam * u
    return max(peak, abs(c @ x + d * rows[-1]))
