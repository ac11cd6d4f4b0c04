"""Machine parameters of the wire-bonder Z-axis (thesis Tables 4.1, 4.2, 7.2), SI units.

:class:`MachineParams` is frozen and validated; override any value with
``MachineParams(J=4e-5)`` or ``THESIS_MACHINE.replace(omega=4000.0)``.

The slider mass ``mP`` is not stated in the thesis. It says the nonlinear inertia J1(theta)
peaks at ``1.6 J`` at ``theta = 50 deg`` (Fig. 4.7, section 4.9). With the stated geometry
the shape sin^2(theta+Phi)/cos^2(Phi) peaks at 50 deg, so
``mP = 0.6 J / (r1^2 * shape(50 deg))``; :func:`derive_slider_mass` computes it.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from . import kinematics
from .errors import ProblemError
from .validation import finite, positive

#: Thesis statement used to derive mP: J1 peaks at this multiple of J ...
PEAK_INERTIA_FACTOR = 1.6
#: ... at this crank angle (deg).
PEAK_INERTIA_ANGLE_DEG = 50.0


def derive_slider_mass(J: float, r1: float, r2: float, l: float) -> float:
    """Slider mass (kg) from "J1 peaks at 1.6 J at 50 deg" (thesis Fig. 4.7)."""
    shape = float(kinematics.inertia_ratio_shape(math.radians(PEAK_INERTIA_ANGLE_DEG), r1, r2, l, np))
    return (PEAK_INERTIA_FACTOR - 1.0) * J / (r1**2 * shape)


@dataclass(frozen=True)
class MachineParams:
    """Wire-bonder Z-axis parameters. Units are in the field docs; all SI.

    Attributes
    ----------
    Kt : motor torque constant, N*m/A (Table 4.1)
    Ga : amplifier transconductance, A/V (Table 4.1)
    Kk : kinematics gain, m/rad (Table 4.1)
    Ka : accelerometer gain, V/(m/s^2) (Table 4.1)
    gain : bode-matching gain factor of G(s), dimensionless (section 4.1)
    omega : flexible-mode natural frequency, rad/s (Table 4.1)
    zeta : flexible-mode damping ratio (Table 4.1)
    J : motor + cam inertia, kg*m^2 (Table 4.1)
    b : viscous damping, N*m*s/rad (Table 4.1)
    tau : amplifier lag time constant, s (Table 4.1: extra pole at 2200 rad/s)
    r1, r2, l : crank radius, rod length, horizontal offset, m (Table 4.2)
    g : gravity, m/s^2
    torque_limit : peak motor torque Tm, N*m (Table 7.2)
    vibration_limit : residual tip-acceleration limit, m/s^2 (Table 7.2)
    theta_min_deg, theta_max_deg : crank operating range, deg (Z-limit sensor, section 4.3.1)
    mP : slider mass, kg; ``None`` derives it (see module doc)
    """

    Kt: float = 0.0526
    Ga: float = 1.86
    Kk: float = 0.00508
    Ka: float = 0.112
    gain: float = 2.5
    omega: float = 4158.0
    zeta: float = 0.032
    J: float = 3.32e-5
    b: float = 1.494e-3
    tau: float = 1.0 / 2200.0
    r1: float = 0.00508
    r2: float = 0.03772
    l: float = 0.03175
    g: float = 9.81
    torque_limit: float = 1.6949
    vibration_limit: float = 10.0
    theta_min_deg: float = -30.0
    theta_max_deg: float = 120.0
    mP: float | None = field(default=None)

    def __post_init__(self) -> None:
        for f in dataclasses.fields(self):
            v = getattr(self, f.name)
            if f.name == "mP" and v is None:
                continue
            if f.name in ("theta_min_deg", "theta_max_deg", "g"):
                finite(f.name, v)
            elif f.name == "b":
                v = finite(f.name, v)
                if v < 0:
                    raise ProblemError(f"b: must be >= 0, got {v!r}")
            else:
                positive(f.name, v)
        if self.zeta >= 1.0:
            raise ProblemError(f"zeta: must be in (0, 1) for a flexible mode, got {self.zeta!r}")
        if not self.theta_min_deg < self.theta_max_deg:
            raise ProblemError("theta_min_deg: must be below theta_max_deg")
        if self.r1 + self.l >= self.r2:
            raise ProblemError(f"r2: the rod must be longer than r1 + l = {self.r1 + self.l:g} m")
        if self.mP is None:
            object.__setattr__(self, "mP", derive_slider_mass(self.J, self.r1, self.r2, self.l))

    def replace(self, **changes: float) -> "MachineParams":
        """Copy with some fields changed; an unknown name is a :class:`ProblemError`."""
        names = {f.name for f in dataclasses.fields(self)}
        for k in changes:
            if k not in names:
                raise ProblemError(f"unknown machine parameter {k!r}; valid: {', '.join(sorted(names))}")
        if any(k in changes for k in ("J", "r1", "r2", "l")) and "mP" not in changes:
            changes = {**changes, "mP": None}
        return dataclasses.replace(self, **changes)

    def to_dict(self) -> dict[str, float]:
        # every field is a float: a plain comprehension (dataclasses.asdict deep-copies field by field, 5x slower;
        # a plant's spec, and so every cache key, asks for it)
        return {f.name: getattr(self, f.name) for f in dataclasses.fields(self)}

    @property
    def theta_range_rad(self) -> tuple[float, float]:
        return math.radians(self.theta_min_deg), math.radians(self.theta_max_deg)


#: The thesis machine (Tables 4.1, 4.2, 7.2).
THESIS_MACHINE = MachineParams()

#: Per-move inertia factors of Table 7.3 (J_eff / J) and the linearised default of Table 4.4.
INERTIA_FACTORS = {
    "descent_first_bond": 1.08,
    "ascent_loop": 1.15,
    "descent_second_bond": 1.15,
    "ascent_clamp": 1.6,
    "rise_reset": 1.5,
}
DEFAULT_INERTIA_FACTOR = 1.6


def symbolic_params(base: MachineParams, values: dict[str, Any]) -> MachineParams:
    """A :class:`MachineParams` whose fields in ``values`` are CasADi symbols (or expressions).

    Built without ``__post_init__`` (its checks are float comparisons): the one place the
    validation is bypassed, for symbolic evaluation of a plant's equations only.
    """
    p = object.__new__(MachineParams)
    for f in dataclasses.fields(MachineParams):
        object.__setattr__(p, f.name, values.get(f.name, getattr(base, f.name)))
    return p
