"""Linear models of the wire-bonder Z-axis (thesis section 4.1, eq. 4.1, 6.22).

Design model: ``J_eff thdd + b thd = u`` with ``J_eff = inertia_factor * J``; the flexible
mode acts in series on the measured motion, ``ydd + 2 zeta omega yd + omega^2 y = omega^2 th``.
State ``[theta, theta_dot, y, y_dot]`` (rad, rad/s); input motor torque (N*m); tip
acceleration ``gain * Kk * ydd`` (m/s^2). The *full* model (``amplifier_lag=True``) filters
the torque by ``1/(tau s + 1)`` and appends the acting torque as a fifth state; use it to
evaluate, as the thesis designed without it.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from ..errors import ProblemError
from ..params import DEFAULT_INERTIA_FACTOR, THESIS_MACHINE, MachineParams
from ..validation import boolean, finite, no_unknown_keys, positive
from .base import RigidBody
from .lti import LTIPlant

SCALE_KEYS = ("omega_scale", "zeta_scale", "inertia_scale", "damping_scale")
PARAM_KEYS = tuple(MachineParams.__dataclass_fields__)


def wire_bonder_spec_args(spec: dict[str, Any]) -> tuple[MachineParams, bool, dict[str, float]]:
    """``(params, amplifier_lag, scales)`` of a wire-bonder plant spec (both models share them)."""
    scales = {k: positive(k, spec.get(k, 1.0)) for k in SCALE_KEYS}
    lag = boolean("amplifier_lag", spec.get("amplifier_lag", False))
    return MachineParams(**spec.get("params", {})), lag, scales


def wire_bonder_table_args(t: dict[str, Any], section: str,
                           extra: tuple[str, ...] = ()) -> tuple[MachineParams, bool, dict[str, float]]:
    """``(params, amplifier_lag, scales)`` of a wire-bonder ``[plant]`` table: any machine parameter
    overrides the thesis default, scales and the lag are optional; ``extra`` keys are allowed too."""
    no_unknown_keys(section, t, {"kind", "amplifier_lag", *PARAM_KEYS, *SCALE_KEYS, *extra})
    overrides = {k: finite(f"{section}.{k}", t[k]) for k in PARAM_KEYS if k in t}
    try:
        params = THESIS_MACHINE.replace(**overrides) if overrides else THESIS_MACHINE
    except ProblemError as exc:
        raise ProblemError(f"{section}.{exc}") from None
    scales = {k: positive(f"{section}.{k}", t[k]) for k in SCALE_KEYS if k in t}
    return params, boolean(f"{section}.amplifier_lag", t.get("amplifier_lag", False)), scales


def scaled_scales(scales: dict[str, float], factors: dict[str, float]) -> dict[str, float]:
    """``scales`` multiplied by ``factors`` (keys :data:`SCALE_KEYS`; an unknown key is an error)."""
    for k in factors:
        if k not in SCALE_KEYS:
            raise ProblemError(f"unknown scale {k!r}; valid: {', '.join(SCALE_KEYS)}")
    return {k: scales[k] * positive(k, factors.get(k, 1.0)) for k in SCALE_KEYS}


def wire_bonder_matrices(w: Any, z: Any, J: Any, b: Any, k_tip: Any, tau: Any = None) -> tuple[list, list, list]:
    """Rows of ``A``, ``B`` and the tip row (eq. 4.1/6.22) for the effective ``omega, zeta, J_eff, b`` and
    ``k_tip = gain * Kk``: floats, or CasADi symbols (the fit, :func:`wb_ocp.identification.linear_wire_bonder_ode`).
    With ``tau`` the amplifier lag acts on the torque, the acting torque being a fifth state."""
    mode = [w**2, 0.0, -w**2, -2 * z * w]
    A = [[0.0, 1.0, 0.0, 0.0], [0.0, -b / J, 0.0, 0.0], [0.0, 0.0, 0.0, 1.0], mode]
    B, tip = [0.0, 1.0 / J, 0.0, 0.0], [k_tip * m for m in mode]
    if tau is not None:
        A = [A[0] + [0.0], A[1] + [1.0 / J], A[2] + [0.0], A[3] + [0.0], [0.0] * 4 + [-1.0 / tau]]
        B, tip = [0.0] * 4 + [1.0 / tau], tip + [0.0]
    return A, B, tip


class LinearWireBonder(LTIPlant):
    """Linear 4th-order wire-bonder model (5th order with the amplifier lag)."""

    series_modes = True  # the flexible mode is driven by the crank and does not act back
    kind = "wire-bonder-linear"

    @classmethod
    def from_spec(cls, spec: dict[str, Any]) -> "LinearWireBonder":
        params, lag, scales = wire_bonder_spec_args(spec)
        return cls(params, float(spec.get("inertia_factor", DEFAULT_INERTIA_FACTOR)), lag, **scales)

    @classmethod
    def from_table(cls, t: dict[str, Any], section: str = "plant") -> "LinearWireBonder":
        params, lag, scales = wire_bonder_table_args(t, section, ("inertia_factor",))
        factor = positive(f"{section}.inertia_factor", t.get("inertia_factor", DEFAULT_INERTIA_FACTOR))
        return cls(params, factor, lag, **scales)

    def __init__(
        self,
        params: MachineParams = THESIS_MACHINE,
        inertia_factor: float = DEFAULT_INERTIA_FACTOR,
        amplifier_lag: bool = False,
        omega_scale: float = 1.0,
        zeta_scale: float = 1.0,
        inertia_scale: float = 1.0,
        damping_scale: float = 1.0,
    ) -> None:
        self.params = params
        self.inertia_factor = positive("inertia_factor", inertia_factor)
        self.amplifier_lag = boolean("amplifier_lag", amplifier_lag)
        values = (omega_scale, zeta_scale, inertia_scale, damping_scale)
        self.scales = {k: positive(k, v) for k, v in zip(SCALE_KEYS, values)}
        w = params.omega * omega_scale
        z = params.zeta * zeta_scale
        J = params.J * inertia_factor * inertia_scale
        b = params.b * damping_scale
        self.J_eff, self.b_eff, self.omega_eff, self.zeta_eff = J, b, w, z
        A, B, tip = (np.array(m, float) for m in wire_bonder_matrices(
            w, z, J, b, params.gain * params.Kk, params.tau if amplifier_lag else None))
        names = ("theta", "theta_dot", "y", "y_dot") + (("torque_acting",) if amplifier_lag else ())
        super().__init__(
            A, B, tip, 0.0, position_index=0, flexible_output=np.eye(len(names))[2],
            state_names=names, name="wire-bonder-linear" + ("+lag" if amplifier_lag else ""),
            position_unit="rad", input_unit="N*m", rigid=RigidBody(J, b),
        )

    def position_range(self) -> tuple[float, float]:
        return self.params.theta_range_rad

    @property
    def input_lag_s(self) -> float:
        return self.params.tau if self.amplifier_lag else 0.0

    def computed_torque_model(self):
        """The nominal slider-crank of the same machine (the thesis's eq. 6.28 feedforward)."""
        from .slider_crank import NonlinearWireBonder

        return NonlinearWireBonder(self.params)

    def spec(self) -> dict[str, Any]:
        return {
            "kind": "wire-bonder-linear",
            "params": self.params.to_dict(),
            "inertia_factor": self.inertia_factor,
            "amplifier_lag": self.amplifier_lag,
            **self.scales,
            "robust_order": self.robust_order,
        }

    def _scaled(self, **scales: float) -> "LinearWireBonder":
        plant = LinearWireBonder(self.params, self.inertia_factor, self.amplifier_lag,
                                 **scaled_scales(self.scales, scales))
        return plant.robustified(self.robust_order)

    def with_amplifier_lag(self) -> "LinearWireBonder":
        """The full linear model (eq. 4.1) with the same parameters: an evaluation plant."""
        plant = LinearWireBonder(self.params, self.inertia_factor, True, **self.scales)
        return plant.robustified(self.robust_order)

    def dimensionless(self) -> tuple[np.ndarray, np.ndarray, dict[str, float]]:
        """Dimensionless design model of eq. 6.22 in time ``t* = omega t``.

        State ``[theta, dtheta/dt*, y, dy/dt*]``, input ``u* = u / (J_eff omega^2)``:
        ``theta'' + tau* theta' = u*``, ``y'' + 2 zeta y' + y = theta``, ``tau* = b / (J_eff omega)``.
        wb_ocp does not need this form for conditioning (it balances the matrix exponential
        and scales its decision variables instead); it is offered for comparison with the thesis.
        Returns ``(A*, B*, scales)`` with the time and input scales.
        """
        w, z = self.omega_eff, self.zeta_eff
        tau_star = self.b_eff / (self.J_eff * w)
        A = np.array([[0, 1, 0, 0], [0, -tau_star, 0, 0], [0, 0, 0, 1], [1, 0, -1, -2 * z]], float)
        B = np.array([0, 1, 0, 0], float)
        return A, B, {"time_s": 1.0 / w, "input_Nm": self.J_eff * w**2, "tau_star": tau_star}
