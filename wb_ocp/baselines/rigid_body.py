"""Analytic rigid-body time-optimal bang-bang (thesis section 6.2, eq. 6.13, 6.14; SPEC 5.1).

``J thdd + b thd = +-Tm`` with one switch at ``x * t_f``, rest to rest:

    exp(-b t_f / J) + 1 - 2 exp(-b (1 - x) t_f / J) = 0        (6.13)
    theta_f = Tm t_f (2 x - 1) / b                              (6.14)

With ``b = 0`` the limit is ``x = 1/2``, ``theta_f = Tm t_f^2 / (4 J)``.
It is the lower bound of every move time on a plant with that rigid body.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
from scipy.optimize import brentq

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
    # exp(-a) + 1 = 2 exp(-a (1 - x))  =>  x = 1 + ln((1 + exp(-a)) / 2) / a
    return 1.0 + math.log((1.0 + math.exp(-a)) / 2.0) / a


def amplitude_from_time(move_time_s: float, torque_limit: float, inertia: float, damping: float) -> RigidBangBang:
    """Move amplitude reached in ``move_time_s`` (eq. 6.13, 6.14)."""
    t = positive("move_time_s", move_time_s)
    Tm, J, b = positive("torque_limit", torque_limit), positive("inertia", inertia), nonnegative("damping", damping)
    x = switch_fraction(t, J, b)
    if b * t / J < 1e-8:
        theta = Tm * t**2 / (4 * J)
    else:
        theta = Tm * t * (2 * x - 1) / b
    return RigidBangBang(t, x, theta, Tm, J, b)


def time_from_amplitude(amplitude: float, torque_limit: float, inertia: float, damping: float) -> RigidBangBang:
    """Minimum rigid-body move time for a rest-to-rest move of ``|amplitude|``."""
    d = positive("amplitude", abs(finite("amplitude", amplitude)))
    Tm, J, b = positive("torque_limit", torque_limit), positive("inertia", inertia), nonnegative("damping", damping)
    t0 = 2.0 * math.sqrt(d * J / Tm)  # b = 0 answer, a lower bound
    hi = t0
    while amplitude_from_time(hi, Tm, J, b).amplitude < d:
        hi *= 2.0
        if hi > 1e6 * t0:
            raise ProblemError("amplitude: not reachable with this torque and damping")
    t = brentq(lambda s: amplitude_from_time(s, Tm, J, b).amplitude - d, t0 * (1 - 1e-12), hi, xtol=1e-15, rtol=1e-14)
    return amplitude_from_time(t, Tm, J, b)
