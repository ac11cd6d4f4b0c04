"""Analytic rigid-body time-optimal bang-bang (thesis section 6.2, eq. 6.13, 6.14).

``J thdd + b thd = +-Tm`` with one switch at ``x * t_f``, rest to rest:

    exp(-b t_f / J) + 1 - 2 exp(-b (1 - x) t_f / J) = 0        (6.13)
    theta_f = Tm t_f (2 x - 1) / b                              (6.14)

With ``b = 0`` the limit is ``x = 1/2``, ``theta_f = Tm t_f^2 / (4 J)``.
It is the lower bound of every move time on a plant with that rigid body.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from ..command import Command
from ..errors import ProblemError
from ..validation import finite, nonnegative, positive


@dataclass(frozen=True)
class RigidBangBang:
    """Rest-to-rest rigid-body bang-bang: move time, switch fraction and amplitude."""

    move_time_s: float
    switch_fraction: float
    amplitude: float  # rad (or m), positive
    torque_limit: float
    inertia: float
    damping: float

    @property
    def switch_time_s(self) -> float:
        return self.switch_fraction * self.move_time_s

    def command(self, direction: float = 1.0) -> Command:
        s = 1.0 if direction >= 0 else -1.0
        if self.switch_fraction >= 1.0:  # first-order body: one arc
            return Command(np.array([0.0, self.move_time_s]), np.array([s * self.torque_limit]),
                           label="rigid bang-bang")
        return Command(
            np.array([0.0, self.switch_time_s, self.move_time_s]),
            np.array([s * self.torque_limit, -s * self.torque_limit]),
            label="rigid bang-bang",
        )


def move_ends(plant: Any, start: float, end: float, check_range: bool = True) -> tuple[float, float]:
    """A baseline's ``(start, end)``, checked: finite, different and (``check_range``) inside the plant's range."""
    start, end = finite("start", start), finite("end", end)
    if start == end:
        raise ProblemError("end: must differ from start")
    if check_range:
        plant.check_position(start, "start")
        plant.check_position(end, "end")
    return start, end


def switch_fraction(move_time_s: float, inertia: float, damping: float) -> float:
    """Switch fraction x of eq. 6.13 for a given move time."""
    a = damping * move_time_s / inertia
    if a < 1e-8:
        return 0.5 + a / 8.0  # series of eq. 6.13 about a = 0
    # exp(-a) + 1 = 2 exp(-a (1 - x))  =>  x = 1 + ln((1 + exp(-a)) / 2) / a = 1/2 + ln(cosh(a/2)) / a
    if a < 1.0:  # ln(cosh(a/2)) = log1p(2 sinh^2(a/4)): no cancellation for small a (moves of 1e-7 rad)
        return 0.5 + math.log1p(2.0 * math.sinh(a / 4.0) ** 2) / a
    return 1.0 + math.log((1.0 + math.exp(-a)) / 2.0) / a


def amplitude_from_time(move_time_s: float, torque_limit: float, inertia: float, damping: float) -> RigidBangBang:
    """Move amplitude reached in ``move_time_s`` (eq. 6.13, 6.14)."""
    t = positive("move_time_s", move_time_s)
    Tm, J, b = positive("torque_limit", torque_limit), positive("inertia", inertia), nonnegative("damping", damping)
    x = switch_fraction(t, J, b)
    a = b * t / J
    if a < 1e-8:
        theta = Tm * t**2 / (4 * J)
    elif a < 1.0:  # 2 x - 1 = 2 ln(cosh(a/2)) / a, as log1p(2 sinh^2(a/4)): no cancellation for small a
        theta = Tm * t**2 * 2.0 * math.log1p(2.0 * math.sinh(a / 4.0) ** 2) / (a * a * J)
    else:
        theta = Tm * t * (2 * x - 1) / b
    return RigidBangBang(t, x, theta, Tm, J, b)


def time_from_amplitude(amplitude: float, torque_limit: float, inertia: float, damping: float) -> RigidBangBang:
    """Minimum rigid-body move time for a rest-to-rest move of ``|amplitude|``.

    ``inertia = 0`` is a first-order body ``b qd = u`` (an integrator): one arc of ``b d / Tm``.
    """
    d = positive("amplitude", abs(finite("amplitude", amplitude)))
    if inertia == 0:
        Tm, b = positive("torque_limit", torque_limit), positive("damping", damping)
        return RigidBangBang(b * d / Tm, 1.0, d, Tm, 0.0, b)
    Tm, J, b = positive("torque_limit", torque_limit), positive("inertia", inertia), nonnegative("damping", damping)
    return _time_from_amplitude(float(d), float(Tm), float(J), float(b))


@functools.lru_cache(maxsize=256)
def _time_from_amplitude(d: float, Tm: float, J: float, b: float) -> RigidBangBang:
    """:func:`time_from_amplitude` of validated numbers, memoised (the result is frozen): every design's context
    asks for its move's rigid-body time (~0.15 ms of a ~2 ms linear warm start)."""
    t0 = 2.0 * math.sqrt(d * J / Tm)  # b = 0 answer, a lower bound
    hi = t0
    while amplitude_from_time(hi, Tm, J, b).amplitude < d:
        hi *= 2.0
        if hi > 1e6 * t0:
            raise ProblemError("amplitude: not reachable with this torque and damping")
    from scipy.optimize import brentq  # lazy (issue 11 item 4)

    t = brentq(lambda s: amplitude_from_time(s, Tm, J, b).amplitude - d, t0 * (1 - 1e-12), hi,
               xtol=1e-15 * t0, rtol=1e-14)  # relative: a 1e-7 rad move lasts microseconds
    return amplitude_from_time(t, Tm, J, b)


def _brake(v: float, Tm: float, J: float, b: float) -> tuple[float, float]:
    """Time and distance to stop from speed ``v >= 0`` at full reverse torque: ``t = (J/b) ln(1 + b v/Tm)``,
    ``d = (J v - Tm t)/b`` (``J v/Tm``, ``J v^2/(2 Tm)`` for ``b = 0``)."""
    if v == 0.0:
        return 0.0, 0.0
    r = b * v / Tm
    if r < 1e-6:
        return J * v / Tm * (1 - r / 2), J * v * v / (2 * Tm) * (1 - 2 * r / 3)
    t = J / b * math.log1p(r)
    return t, (J * v - Tm * t) / b


def _speed_up(v: float, Tm: float, J: float, b: float) -> tuple[float, float]:
    """Time and distance to reach speed ``v >= 0`` from rest at full torque (``inf`` if ``b v >= Tm``):
    ``t = -(J/b) ln(1 - b v/Tm)``, ``d = (Tm t - J v)/b``."""
    if v == 0.0:
        return 0.0, 0.0
    r = b * v / Tm
    if r >= 1.0:
        return math.inf, math.inf
    if r < 1e-6:
        return J * v / Tm * (1 + r / 2), J * v * v / (2 * Tm) * (1 + 2 * r / 3)
    t = -J / b * math.log1p(-r)
    return t, (Tm * t - J * v) / b


def time_between_states(start: float, end: float, v_start: float, v_end: float, torque_limit: float,
                        inertia: float, damping: float) -> float:
    """Time of a feasible rigid-body bang-bang from ``(start, v_start)`` to ``(end, v_end)``: brake to rest,
    the rest-to-rest optimum (eq. 6.13, 6.14), speed up to ``v_end`` (``inf`` if ``v_end`` is out of reach).

    An upper bound of the rigid body's minimum time, and the time scale of a move that does not start or
    end at rest; it is the minimum when the start moves away from the target and the end is at rest
    (``b = 0``, ``J = Tm = 1``: ``|v0| + 2 sqrt(|d| + v0^2 / 2)``, 12.35 s for the double integrator from
    (1, 5) to rest). Rest to rest it is :func:`time_from_amplitude`.
    """
    Tm, J, b = positive("torque_limit", torque_limit), nonnegative("inertia", inertia), nonnegative("damping", damping)
    if J == 0:  # first-order body: the velocity follows the torque, only the distance counts
        d = abs(end - start)
        return b * d / Tm if d > 0 else 0.0
    t0, d0 = _brake(abs(v_start), Tm, J, b)
    t1, d1 = _speed_up(abs(v_end), Tm, J, b)
    if not math.isfinite(t1):
        return math.inf
    a = (end - math.copysign(d1, v_end)) - (start + math.copysign(d0, v_start))
    tm = time_from_amplitude(a, Tm, J, b).move_time_s if a != 0 else 0.0
    return t0 + tm + t1
