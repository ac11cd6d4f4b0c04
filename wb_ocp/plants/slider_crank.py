"""Nonlinear slider-crank model of the wire-bonder Z-axis (thesis sections 4.2-4.5).

The crank (angle ``theta``, rad) drives the bond head (slider, mass ``mP``) through a connecting
rod; ``x_P(theta)`` is the slider's distance below the crank pivot (m, positive downwards,
:mod:`wb_ocp.kinematics`). The equation of motion is not written by hand: it is derived by
:class:`~wb_ocp.plants.lagrangian.LagrangianSystem` from

    T = 1/2 J thd^2 + 1/2 mP xPd^2,   U = -mP g x_P,   R = 1/2 b thd^2,   Q = u,

which gives eq. 4.25, ``J1(theta) thdd + 1/2 J1'(theta) thd^2 + b thd + dU/dtheta = u`` with
``J1 = J + mP r1^2 sin^2(theta+Phi)/cos^2(Phi)`` (eq. 4.15). The flexible mode acts in series on
the slider, ``ydd + 2 zeta omega yd + omega^2 y = omega^2 x_P`` (``y``: capillary-tip position,
m), and the tip acceleration is ``ydd`` in m/s^2 -- no bode-matching gain, unlike the linear
model (see :meth:`NonlinearWireBonder.linearize`).

State ``[theta, theta_dot, y, y_dot]`` (rad, rad/s, m, m/s), plus ``torque_acting`` (N*m) with
the amplifier lag ``1/(tau s + 1)``, plus ``mode0_copyK``, ``mode0_copyK_rate`` (m, m/s) for the
robust copies of thesis eq. 6.26. Input: motor torque (N*m). At rest the motor holds the gravity torque
:meth:`NonlinearWireBonder.hold_input`.
"""

from __future__ import annotations

from typing import Any

import casadi as ca
import numpy as np

from .. import kinematics
from ..errors import ProblemError
from ..params import THESIS_MACHINE, MachineParams, symbolic_params
from ..validation import boolean, finite, integer, positive
from .base import Plant, RigidBody
from .lagrangian import LagrangianSystem
from .linear import SCALE_KEYS, LinearWireBonder, scaled_scales, wire_bonder_spec_args, wire_bonder_table_args
from .lti import MAX_ROBUST_ORDER

BASE_STATES = ("theta", "theta_dot", "y", "y_dot")
#: Derived Lagrangian systems of numeric machines, by parameters and scales
#: (:meth:`NonlinearWireBonder._crank_lagrangian`).
_LAGRANGIANS: dict[tuple, LagrangianSystem] = {}
#: The parameter family plants (:meth:`NonlinearWireBonder.parameter_family`), by their spec (at most
#: 2 lags x (MAX_ROBUST_ORDER + 1) orders).
_FAMILIES: dict[str, NonlinearWireBonder] = {}
#: The machine parameters the slider crank's equations (ODE, tip acceleration, rigid motion) use: symbols of its
#: parameter family (:meth:`NonlinearWireBonder.parameter_family`); the others (gains, limits, range) only
#: describe the machine.
FAMILY_PARAMS = ("omega", "zeta", "J", "mP", "b", "tau", "r1", "r2", "l", "g")
#: Gauss-Legendre nodes for the move-averaged inertia (~1e-15 relative even over the whole operating range).
_AVERAGE_NODES = 32


class NonlinearWireBonder(Plant):
    """Nonlinear slider-crank wire-bonder plant with a series flexible mode.

    Parameters
    ----------
    params : machine parameters (``mP`` derived unless given)
    amplifier_lag : filter the torque by ``1/(tau s + 1)`` (full model, an evaluation plant)
    omega_scale, zeta_scale : multiply the flexible mode's ``omega`` and ``zeta``
    inertia_scale : multiply the whole inertia, ``J`` and ``mP`` (so the gravity torque scales too:
        a heavier bond head is heavier in every sense)
    damping_scale : multiply the viscous damping ``b``
    """

    series_modes = True  # the flexible mode is driven by the crank and does not act back
    kind = "wire-bonder-nonlinear"
    position_index = 0
    position_unit = "rad"
    input_unit = "N*m"

    @classmethod
    def from_spec(cls, spec: dict[str, Any]) -> NonlinearWireBonder:
        params, lag, scales = wire_bonder_spec_args(spec)
        return cls(params, lag, **scales)

    @classmethod
    def from_table(cls, t: dict[str, Any], section: str = "plant") -> NonlinearWireBonder:
        params, lag, scales = wire_bonder_table_args(t, section)
        return cls(params, lag, **scales)

    def __init__(
        self,
        params: MachineParams = THESIS_MACHINE,
        amplifier_lag: bool = False,
        omega_scale: float = 1.0,
        zeta_scale: float = 1.0,
        inertia_scale: float = 1.0,
        damping_scale: float = 1.0,
    ) -> None:
        if not isinstance(params, MachineParams):
            raise ProblemError(f"params: expected a MachineParams, got {type(params).__name__}")
        self.params = params
        self.amplifier_lag = boolean("amplifier_lag", amplifier_lag)
        values = (omega_scale, zeta_scale, inertia_scale, damping_scale)
        # SX scales: the plant of a parameter family (parameter_family), its Functions taking them as inputs
        self.scales = {k: v if isinstance(v, ca.SX) else positive(k, v)
                       for k, v in zip(SCALE_KEYS, values, strict=True)}
        self.omega_eff = params.omega * self.scales["omega_scale"]
        self.zeta_eff = params.zeta * self.scales["zeta_scale"]
        if isinstance(self.zeta_eff, float) and self.zeta_eff >= 1.0:  # symbolic: wb_ocp.identification
            raise ProblemError(f"zeta_scale: scaled damping ratio {self.zeta_eff:g} must stay below 1")
        self.J_eff = params.J * self.scales["inertia_scale"]
        self.mP_eff = params.mP * self.scales["inertia_scale"]
        self.b_eff = params.b * self.scales["damping_scale"]
        self.robust_order = 0
        self.state_names = self._base_states()
        self.name = "wire-bonder-nonlinear" + ("+lag" if self.amplifier_lag else "")
        self.lagrangian = self._crank_lagrangian()

    def _crank_lagrangian(self) -> LagrangianSystem:
        # derived once per machine and inertia/damping scale: every robust order, scenario and move of a
        # design builds a plant object, and the derivation was a third of a warm re-solve (issue 11)
        p = self.params
        numeric = (*vars(p).values(), self.J_eff, self.mP_eff, self.b_eff)
        if all(isinstance(v, (int, float)) for v in numeric):
            key = (repr(sorted(p.to_dict().items())), float(self.J_eff), float(self.mP_eff), float(self.b_eff))
            if key not in _LAGRANGIANS:
                if len(_LAGRANGIANS) >= 64:
                    _LAGRANGIANS.pop(next(iter(_LAGRANGIANS)))
                _LAGRANGIANS[key] = self._derive_lagrangian()
            return _LAGRANGIANS[key]
        return self._derive_lagrangian()

    def _derive_lagrangian(self) -> LagrangianSystem:
        p = self.params
        theta, theta_dot, torque = ca.SX.sym("theta"), ca.SX.sym("theta_dot"), ca.SX.sym("torque")
        x_P = kinematics.slider_position(theta, p.r1, p.r2, p.l, ca)
        x_P_dot = ca.jacobian(x_P, theta) * theta_dot
        T = 0.5 * self.J_eff * theta_dot**2 + 0.5 * self.mP_eff * x_P_dot**2
        U = -self.mP_eff * p.g * x_P
        R = 0.5 * self.b_eff * theta_dot**2
        # machine parameters (wb_ocp.identification) and scales (parameter_family) given as SX symbols stay free
        symbols = [v for v in (*vars(p).values(), *self.scales.values()) if isinstance(v, ca.SX)]
        return LagrangianSystem(theta, theta_dot, T, U, R, torque, torque,
                                parameters=ca.vertcat(*symbols) if symbols else None)

    # --- Plant interface -------------------------------------------------------------
    def _mode_rhs(self, drive: Any, pos: Any, rate: Any) -> Any:
        w, z = self.omega_eff, self.zeta_eff
        return w**2 * (drive - pos) - 2 * z * w * rate

    def ode_expr(self, x: ca.SX, u: ca.SX) -> ca.SX:
        p = self.params
        theta, theta_dot, y, y_dot = x[0], x[1], x[2], x[3]
        torque = x[4] if self.amplifier_lag else u
        x_P = kinematics.slider_position(theta, p.r1, p.r2, p.l, ca)
        rates = [theta_dot, self.lagrangian.acceleration(theta, theta_dot, torque), y_dot,
                 self._mode_rhs(x_P, y, y_dot)]
        if self.amplifier_lag:
            rates.append((u - x[4]) / p.tau)
        drive, i = y, len(self._base_states())
        for _ in range(self.robust_order):
            rates += [x[i + 1], self._mode_rhs(drive, x[i], x[i + 1])]
            drive, i = x[i], i + 2
        return ca.vertcat(*rates)

    def tip_expr(self, x: ca.SX, u: ca.SX) -> ca.SX:
        p = self.params
        x_P = kinematics.slider_position(x[0], p.r1, p.r2, p.l, ca)
        return self._mode_rhs(x_P, x[2], x[3])

    def _base_states(self) -> tuple[str, ...]:
        return BASE_STATES + (("torque_acting",) if self.amplifier_lag else ())

    def rest_state(self, position: float) -> np.ndarray:
        """``[theta, 0, x_P(theta), 0 (, hold torque), x_P, 0, ...]``: every mode rests on the slider."""
        theta = finite("position", position)
        x_P = self.slider_position(theta)
        return np.array(self._riding(theta, 0.0, x_P, 0.0, self.hold_input(theta)), dtype=float)

    def _riding(self, theta: Any, rate: Any, x_P: Any, v_P: Any, torque: Any) -> list[Any]:
        """The state layout of the crank moving rigidly (numbers or SX): ``[theta, rate, x_P, v_P
        (, acting torque), x_P, v_P, ...]``, every mode and robust copy riding undeflected on the slider."""
        x = [theta, rate, x_P, v_P]
        if self.amplifier_lag:
            x.append(torque)
        return x + [x_P, v_P] * self.robust_order

    def rigid_motion_expr(self, x: ca.SX) -> ca.SX:
        """``[theta, thd, x_P, x_P' thd (, gravity torque), x_P, x_P' thd, ...]`` of the crank angle and rate of
        ``x``: the modes (and robust copies) ride on the slider, the acting torque holds the crank."""
        p = self.params
        theta, rate = x[0], x[1]
        q = ca.SX.sym("q")
        x_P = kinematics.slider_position(q, p.r1, p.r2, p.l, ca)
        fx = ca.Function("x_P", [q], [x_P, ca.jacobian(x_P, q)])
        pos, lever = fx(theta)
        return ca.vertcat(*self._riding(theta, rate, pos, lever * rate, self.lagrangian.gravity(theta)))

    def moving_state(self, position: float, velocity: float) -> np.ndarray:
        """Arrival state of a terminal-velocity move (thesis 8.2): crank at ``position``, turning at ``velocity``.

        The slider-crank has no exact steady motion (``x_P`` is not linear in ``theta``), so the
        arrival state is defined as: ``theta = position``, ``theta_dot = velocity``, and every mode
        (and robust copy) in its quasi-steady lag behind the slider, from the low-frequency
        expansion of ``G(s)^k = (omega^2/(s^2 + 2 zeta omega s + omega^2))^k`` acting on
        ``x_P(t)`` with ``xPd = x_P' v``, ``xPdd = x_P'' v^2`` (``theta_dd = 0``):
        ``y_k = x_P + c1 xPd + c2 xPdd``, ``yd_k = xPd + c1 xPdd`` with ``c1 = -2 k zeta/omega``,
        ``c2 = k (4 zeta^2 - 1)/omega^2 + k (k - 1)/2 (2 zeta/omega)^2``. The acting torque (with the
        amplifier lag) is :meth:`moving_input`.
        """
        theta, v = finite("position", position), finite("move.terminal_velocity", velocity)
        x_P = float(self.slider_position(theta))
        d1 = float(self.slider_lever(theta))
        h = 1e-6
        d2 = float(self.slider_lever(theta + h) - self.slider_lever(theta - h)) / (2 * h)
        xd, xdd = d1 * v, d2 * v**2
        w, z = self.omega_eff, self.zeta_eff

        def lagged(k: int) -> list[float]:
            c1 = -2 * k * z / w
            c2 = k * (4 * z**2 - 1) / w**2 + k * (k - 1) / 2 * (2 * z / w) ** 2
            return [x_P + c1 * xd + c2 * xdd, xd + c1 * xdd]

        x = [theta, v] + lagged(1)
        if self.amplifier_lag:
            x.append(self.moving_input(theta, v))
        for r in range(self.robust_order):
            x += lagged(r + 2)
        return np.array(x, dtype=float)

    def moving_input(self, position: float, velocity: float) -> float:
        """Torque that keeps the crank turning at ``velocity`` through ``position`` with ``theta_dd = 0``:
        ``1/2 J1'(theta) v^2 + b v + dU/dtheta`` (eq. 4.25), N*m."""
        theta, v = finite("position", position), finite("move.terminal_velocity", velocity)
        return float(self.lagrangian.inverse_dynamics(theta, v, 0.0))

    def hold_input(self, position: float) -> float:
        """Gravity torque ``dU/dtheta`` (N*m) that holds the crank at rest at ``position`` (rad)."""
        return float(self.lagrangian.gravity(finite("position", position)))

    def position_range(self) -> tuple[float, float]:
        return self.params.theta_range_rad

    @property
    def input_lag_s(self) -> float:
        return self.params.tau if self.amplifier_lag else 0.0

    def flexible_modes(self) -> list[tuple[float, float]]:
        """The series mode ``(omega, zeta)`` (scaled): it is driven by the slider and does not act
        back, so it is the linearisation's mode at every angle."""
        return [(float(self.omega_eff), float(self.zeta_eff))]

    def linear_model(self, start: float, end: float) -> LinearWireBonder:
        """The thesis's linear model with this move's averaged inertia (:meth:`effective_inertia`)."""
        # J_eff, not params.J: the inertia scale is applied once
        return self.linearize(start, self.effective_inertia(start, end) / self.J_eff)

    def computed_torque_model(self) -> NonlinearWireBonder:
        """The nominal slider-crank of the same machine (no lag, no scales)."""
        return NonlinearWireBonder(self.params)

    def inverse_dynamics(self, position: Any, velocity: Any, acceleration: Any) -> Any:
        """Computed torque of eq. 4.25 (inertia, velocity terms, damping, gravity) from the Lagrangian
        (SX or numbers; numpy arrays of any length, through one mapped call)."""
        f = self.lagrangian.inverse_dynamics
        if isinstance(position, np.ndarray) and position.size > 1:
            q, qd, qdd = (np.broadcast_to(np.asarray(v, float), position.shape).ravel()
                          for v in (position, velocity, acceleration))
            return np.asarray(f.map(q.size)(q[None], qd[None], qdd[None])).ravel()
        return f(position, velocity, acceleration)

    def rigid_body(self) -> RigidBody:
        """``RigidBody(J, b)`` (scaled): ``J1(theta) >= J`` everywhere, so bounds built on it stay lower bounds.

        The gravity torque (below 1 % of the peak torque) is left out; for a move-specific
        approximation use :meth:`effective_inertia`.
        """
        return RigidBody(self.J_eff, self.b_eff)

    def spec(self) -> dict[str, Any]:
        return {
            "kind": self.kind,
            "params": self.params.to_dict(),
            "amplifier_lag": self.amplifier_lag,
            **self.scales,
            "robust_order": self.robust_order,
        }

    # --- geometry and inertia (numpy) ------------------------------------------------
    def slider_position(self, theta: Any) -> Any:
        """Slider position ``x_P(theta)`` (m, positive downwards), eq. 4.5."""
        p = self.params
        return kinematics.slider_position(np.asarray(theta, dtype=float), p.r1, p.r2, p.l, np)

    def J1(self, theta: Any) -> Any:
        """Configuration-dependent inertia ``J + mP r1^2 sin^2(theta+Phi)/cos^2(Phi)`` (kg*m^2), eq. 4.15."""
        p = self.params
        shape = kinematics.inertia_ratio_shape(np.asarray(theta, dtype=float), p.r1, p.r2, p.l, np)
        return self.J_eff + self.mP_eff * p.r1**2 * shape

    def effective_inertia(self, theta_start: float, theta_end: float) -> float:
        """Move-averaged inertia (kg*m^2): the mean of ``J1`` over the crank-angle interval.

        The average is over angle, not time: it does not depend on the (yet unknown) trajectory,
        and for a rigid rest-to-rest move it is the inertia whose kinetic energy ``1/2 J_eff thd^2``
        matches on average along the path. Divide by ``params.J`` for a Table 7.3 inertia factor.
        """
        a, b = finite("theta_start", theta_start), finite("theta_end", theta_end)
        if a == b:
            return float(self.J1(a))
        nodes, weights = np.polynomial.legendre.leggauss(_AVERAGE_NODES)
        theta = 0.5 * (a + b) + 0.5 * (b - a) * nodes
        return float(0.5 * np.dot(weights, self.J1(theta)))

    # --- linearisation -----------------------------------------------------------------
    def linearize_matrices(self, theta0: float) -> tuple[np.ndarray, np.ndarray]:
        """Jacobians ``(A (nx, nx), B (nx,))`` of this plant's ODE at rest at ``theta0`` under the hold torque."""
        A, B = self.ode_jacobian(self.rest_state(theta0), self.hold_input(theta0))
        return np.array(A), np.array(B).ravel()

    def linearize(self, theta0: float, inertia_factor: float | None = None) -> LinearWireBonder:
        """The thesis's linear model tied to this plant at ``theta0`` (rad).

        ``inertia_factor`` defaults to ``J1(theta0) / J`` (pass e.g. ``effective_inertia(a, b) / J``
        for a move); ``b``, ``omega``, ``zeta``, the scales, the amplifier lag and the robust order
        carry over. It is the thesis's model, not the exact Jacobian (see :meth:`linearize_matrices`):
        it drops the gravity stiffness ``d2U/dtheta2``, and its flexible mode acts on ``theta`` with tip
        acceleration ``gain * Kk * ydd`` (crank-angle units times a bode-matching gain), whereas here the
        mode acts on the slider in metres, so locally the tip acceleration is ``dx_P/dtheta(theta0) * ydd``
        (``dx_P/dtheta < 0`` on the bond-cycle side: the signs are opposite too).
        """
        theta0 = finite("theta0", theta0)
        factor = float(self.J1(theta0)) / self.J_eff if inertia_factor is None else inertia_factor
        plant = LinearWireBonder(self.params, factor, self.amplifier_lag, **self.scales)
        return plant.robustified(self.robust_order)

    def slider_lever(self, theta: Any) -> Any:
        """``dx_P/dtheta = -r1 sin(theta+Phi)/cos(Phi)`` (m/rad), the local crank-to-slider gain."""
        p = self.params
        theta = np.asarray(theta, dtype=float)
        phi = kinematics.rod_angle(theta, p.r1, p.r2, p.l, np)
        return -p.r1 * np.sin(theta + phi) / np.cos(phi)

    # --- variants ----------------------------------------------------------------------
    def robustified(self, order: int) -> NonlinearWireBonder:
        """``order`` extra copies of the flexible mode in series (thesis eq. 6.26), all resting on the slider."""
        order = integer("robust", order, 0, MAX_ROBUST_ORDER)
        plant = NonlinearWireBonder(self.params, self.amplifier_lag, **self.scales)
        plant.robust_order = order
        plant.family_symbols = self.family_symbols
        names = [f"mode0_copy{r + 1}{suffix}" for r in range(order) for suffix in ("", "_rate")]
        plant.state_names = plant._base_states() + tuple(names)
        return plant

    def _scaled(self, **scales: float) -> NonlinearWireBonder:
        """Copy with the scales multiplied (keys: omega_scale, zeta_scale, inertia_scale, damping_scale)."""
        return NonlinearWireBonder(self.params, self.amplifier_lag, **scaled_scales(self.scales, scales)).robustified(
            self.robust_order)

    def parameter_family(self) -> tuple[dict[str, Any], NonlinearWireBonder, np.ndarray]:
        """The plants of this kind, lag and robust order at any machine numbers: the family plant's
        :data:`FAMILY_PARAMS` (the machine parameters its equations use) and scales (:data:`SCALE_KEYS`) are
        SX symbols, in that order; ``values`` are this plant's. Another machine (a fitted one,
        :mod:`wb_ocp.identification`) or another scenario of a robust design is the same family."""
        spec = {"kind": self.kind, "amplifier_lag": self.amplifier_lag, "robust_order": self.robust_order,
                "family": FAMILY_PARAMS + SCALE_KEYS}
        key = repr(sorted(spec.items()))
        if key not in _FAMILIES:  # one symbolic derivation per family and process
            symbols = [ca.SX.sym(k) for k in FAMILY_PARAMS + SCALE_KEYS]
            # the other fields (gains, limits, range) enter no equation: the thesis machine's, whoever asks first
            params = symbolic_params(THESIS_MACHINE, dict(zip(FAMILY_PARAMS, symbols)))
            family = NonlinearWireBonder(params, self.amplifier_lag, *symbols[len(FAMILY_PARAMS):])
            family.family_symbols = ca.vertcat(*symbols)
            _FAMILIES[key] = family.robustified(self.robust_order)
        values = [getattr(self.params, k) for k in FAMILY_PARAMS] + [self.scales[k] for k in SCALE_KEYS]
        return spec, _FAMILIES[key], np.array(values, float)

    def with_amplifier_lag(self) -> NonlinearWireBonder:
        """The same plant with the amplifier lag ``1/(tau s + 1)``: an evaluation plant."""
        return NonlinearWireBonder(self.params, True, **self.scales).robustified(self.robust_order)
