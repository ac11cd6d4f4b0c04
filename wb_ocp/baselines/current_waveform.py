"""The "current" waveform and its torque-optimised rescaling (thesis chapter 5, Table 7.7).

The thesis's current command is the machine's measured velocity profile, fitted section by section
(one velocity hump per move) by a constrained least-squares polynomial of degree 10 with zero
velocity and zero acceleration at both ends of each section (eq. 5.2-5.6). The measured data are not
available, so each move is rebuilt as one smooth hump over the move time of Table 7.7's current
command (:data:`CURRENT_MOVE_TIMES_S`).

Shape: the quintic ``theta(s) = theta_0 + dtheta (10 s^3 - 15 s^4 + 6 s^5)``, ``s = t / T``
(velocity ``30 s^2 (1 - s)^2``). Why this one: its velocity is the lowest-degree polynomial
satisfying the thesis's own section constraints (5.3-5.6: zero velocity and zero velocity
derivative at both ends) with the required area, i.e. the simplest member of the family the thesis
fitted; a sin^2 velocity hump would coincide with the first ramped sinusoid, one of the front ends
this baseline is compared against.

Torque: the design model's rigid-body inverse dynamics ``u = J_eff thdd + b thd``
(``plant.rigid_body()``), sampled densely into a first-order-hold :class:`Command` (the exact
peak instants are added as knots, so ``Command.peak()`` is the true peak).

Torque-optimised rescaling: the thesis (section 5.3) scaled the acceleration by
"peak acceleration limit / peak actual acceleration" and then searched the duration that keeps the
displacement; for one fixed shape that is a pure time scaling ``T' = T sqrt(a_peak / a_limit)``.
Here the limit is the actuator's: the shortest ``T`` whose peak ``|u|`` equals ``Tm``, damping
included (``scipy.optimize.brentq``); pass ``acceleration_limit`` to also cap ``|thdd|`` as the
thesis did (50 000 rad/s^2 under Tm, section 5.3.1).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from scipy.optimize import brentq

from ..command import Command
from ..errors import ProblemError
from ..validation import finite, positive
from .rigid_body import move_ends, time_from_amplitude

#: Move times of the current command, s (Table 7.7, "Current command" column).
CURRENT_MOVE_TIMES_S: dict[str, float] = {
    "descent_first_bond": 35.0e-3,
    "ascent_loop": 17.0e-3,
    "descent_second_bond": 34.0e-3,
    "ascent_clamp": 18.6e-3,
    "rise_reset": 20.2e-3,
}
#: Name of the hump shape, stored in ``Command.meta``.
HUMP_SHAPE = "quintic 10s^3-15s^4+6s^5"
#: Peak ``|d^2 p / ds^2|`` of the quintic, at ``s = 1/2 -+ sqrt(3)/6``.
PEAK_SHAPE_ACCELERATION = 10.0 / math.sqrt(3.0)


def hump_shape(s: Any) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Normalised hump ``p(s)`` and its derivatives ``p'``, ``p''`` on ``s in [0, 1]`` (clipped outside)."""
    s = np.clip(np.asarray(s, dtype=float), 0.0, 1.0)
    p = s**3 * (10 - 15 * s + 6 * s * s)
    dp = 30 * s * s * (1 - s) ** 2
    ddp = 60 * s * (1 - s) * (1 - 2 * s)
    return p, dp, ddp


def hump_profile(start: float, end: float, move_time_s: float, t: Any) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Position, velocity and acceleration of the hump move at times ``t`` (s); at rest outside the move."""
    T = positive("move_time_s", move_time_s)
    d = finite("end", end) - finite("start", start)
    p, dp, ddp = hump_shape(np.asarray(t, dtype=float) / T)
    return start + d * p, d * dp / T, d * ddp / T**2


def _peak_instants(inertia: float, damping: float, move_time_s: float) -> np.ndarray:
    """Normalised times where ``J p'' + b T p'`` (the torque shape) has its extrema."""
    J, c = inertia, damping * move_time_s
    # d/ds (J p'' + c p') = J (60 - 360 s + 360 s^2) + c (60 s - 180 s^2 + 120 s^3)
    roots = np.roots([120 * c, 360 * J - 180 * c, -360 * J + 60 * c, 60 * J])
    real = roots[np.abs(roots.imag) < 1e-12].real
    return np.sort(real[(real > 0.0) & (real < 1.0)])


def _peak_torque(amplitude: float, inertia: float, damping: float, move_time_s: float) -> float:
    s = _peak_instants(inertia, damping, move_time_s)
    _, dp, ddp = hump_shape(s)
    h = inertia * ddp + damping * move_time_s * dp
    return abs(amplitude) * float(np.max(np.abs(h), initial=0.0)) / move_time_s**2


def current_command(plant: Any, start: float, end: float, move_time_s: float, samples: int = 400) -> Command:
    """Torque of the hump move of duration ``move_time_s`` by rigid-body inverse dynamics.

    Parameters
    ----------
    plant : plant with ``rigid_body()`` (``J_eff``, ``b``), e.g. :class:`~wb_ocp.plants.linear.LinearWireBonder`
    start, end : positions (plant position units)
    move_time_s : duration, e.g. ``CURRENT_MOVE_TIMES_S["descent_first_bond"]``
    samples : number of uniform first-order-hold pieces (the peak instants are added)

    Returns
    -------
    Command
        First-order hold, zero torque at both ends, ``meta`` with the shape and peak acceleration.
    """
    start, end = move_ends(plant, start, end)
    T = positive("move_time_s", move_time_s)
    if isinstance(samples, bool) or not isinstance(samples, int) or samples < 10:
        raise ProblemError(f"samples: expected an integer >= 10, got {samples!r}")
    rigid = plant.rigid_body()
    J, b = rigid.inertia, rigid.damping
    s = np.union1d(np.linspace(0.0, 1.0, samples + 1), _peak_instants(J, b, T))
    t = s * T
    _, v, a = hump_profile(start, end, T, t)
    u = J * a + b * v
    u[0] = u[-1] = 0.0  # exactly: p' = p'' = 0 at both ends
    return Command(
        t, u, "foh", label=f"current waveform ({T * 1e3:.3g} ms)",
        meta={
            "method": "current-waveform", "shape": HUMP_SHAPE, "move_time_s": T, "amplitude": end - start,
            "peak_acceleration": abs(end - start) * PEAK_SHAPE_ACCELERATION / T**2,
        },
    )


def torque_optimised_move_time(
    plant: Any, start: float, end: float, torque_limit: float, acceleration_limit: float | None = None
) -> float:
    """Shortest hump duration (s) with peak ``|u| <= Tm`` (and ``|thdd| <= acceleration_limit``)."""
    start, end = move_ends(plant, start, end, check_range=False)
    Tm = positive("torque_limit", torque_limit)
    rigid = plant.rigid_body()
    J, b, d = rigid.inertia, rigid.damping, abs(end - start)

    def excess(T: float) -> float:
        return _peak_torque(d, J, b, T) / Tm - 1.0

    # No smooth profile beats the rigid bang-bang, so the peak there exceeds Tm; the b = 0 answer
    # is a starting upper guess (damping only adds torque during the acceleration hump).
    lo = time_from_amplitude(d, Tm, J, b).move_time_s
    hi = math.sqrt(d * J * PEAK_SHAPE_ACCELERATION / Tm)
    while excess(hi) > 0.0:
        lo, hi = hi, 2.0 * hi
    T = brentq(excess, lo, hi, xtol=1e-15, rtol=1e-13, maxiter=200)
    if acceleration_limit is not None:
        a_lim = positive("acceleration_limit", acceleration_limit)
        T = max(T, math.sqrt(d * PEAK_SHAPE_ACCELERATION / a_lim))
    return float(T)


def torque_optimised_command(
    plant: Any, start: float, end: float, torque_limit: float, samples: int = 400,
    acceleration_limit: float | None = None,
) -> Command:
    """The current waveform's shape time-scaled to the shortest duration with peak ``|u| = Tm``.

    Parameters
    ----------
    plant, start, end, samples : as :func:`current_command`
    torque_limit : peak torque ``Tm`` (N*m)
    acceleration_limit : optional cap on ``|thdd|`` (rad/s^2), the thesis's section 5.3 limit;
        if it binds, the peak torque is below ``Tm``

    Returns
    -------
    Command
        As :func:`current_command`, label "torque-optimised".
    """
    T = torque_optimised_move_time(plant, start, end, torque_limit, acceleration_limit)
    cmd = current_command(plant, start, end, T, samples)
    meta = {**cmd.meta, "method": "torque-optimised-waveform", "torque_limit": float(torque_limit)}
    if acceleration_limit is not None:
        meta["acceleration_limit"] = float(acceleration_limit)
    return Command(cmd.knots_s, cmd.values, "foh", label=f"torque-optimised waveform ({T * 1e3:.3g} ms)", meta=meta)
