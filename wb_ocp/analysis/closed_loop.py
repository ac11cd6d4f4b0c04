"""Two-degree-of-freedom closed loop (thesis section 6.5, Fig. 6.5; section 7.4).

The shaped command ``u(t)`` drives a *reference model* (the design model of the solution:
the linear design model for the thesis's designs, the nonlinear plant for in-the-loop
designs), whose motor angle ``theta_ref(t)`` is the reference. The actuator torque is

    u_act = sat_Tm( u_ff + KP (theta_ref - theta) + KD (theta_ref_dot - theta_dot) )

with the feedforward ``u_ff``

* ``"linear"``: ``J_eff theta_ref_dd + b theta_ref_dot`` (the linear inverse; ``J_eff`` is the
  linear design model's inertia, or the move-averaged inertia for a nonlinear reference; for a
  command designed on the linear model this *is* the shaped command);
* ``"nonlinear"``: the computed torque of eq. 6.28 plus gravity,
  ``J1(theta_ref) theta_ref_dd + 1/2 J1'(theta_ref) theta_ref_dot^2 + b theta_ref_dot + dU/dtheta``,
  from the nominal slider-crank Lagrangian (:meth:`LagrangianSystem.inverse_dynamics`);
* ``"none"``: PD feedback alone.

On a machine with the amplifier lag, a command designed through the lag (its reference model has the
lag state) gets a feedforward that inverts the lag, ``tau + T_lag dtau/dt`` (:attr:`ClosedLoopPlant.ff_lead_s`):
the torque above is the *acting* torque the reference motion needs, and the design already compensated
the lag once.

The closed loop is itself a :class:`~wb_ocp.plants.base.Plant` (state = plant states followed
by reference-model states, input = the shaped command), so it is simulated by the one
integrator helper, :func:`wb_ocp.analysis.simulate`, and judged by the one set of vibration
metrics, :mod:`wb_ocp.analysis.vibration`.

PD gains
--------
Default (``gains="bandwidth"``): critically damped at ``omega_c = 2 pi bandwidth_hz`` on the
rigid body ``J_eff theta_dd + b theta_dot`` of the feedback model,
``KP = J_eff omega_c^2`` and ``KD = 2 J_eff omega_c - b`` (closed-loop characteristic
polynomial ``J_eff (s + omega_c)^2``); ``bandwidth_hz`` defaults to 100 Hz, a decade below the
flexible mode (662 Hz) and below the amplifier-lag pole (350 Hz, 16 degrees of phase at 100 Hz).
PD on the motor angle is colocated with the torque, and in these models the flexible mode
does not act back on the crank, so the loop stays stable for any positive gains on the
lag-free plant.

Thesis gains (``gains="thesis"``): Table 4.3 gives ``KP = 36, KD = 59.5`` and Table 7.4 the
same numbers swapped (``gains="thesis-7.4"``); neither states units. wb_ocp reads them as
``KP`` in N*m/rad and ``KD`` in N*m*ms/rad (i.e. 0.0595 N*m*s/rad): on ``J_eff = 1.15 J`` that is
a 155 Hz loop with damping ratio 0.8, a plausible servo; read literally in SI, ``KD = 59.5
N*m*s/rad`` would put a closed-loop pole near 1.6e6 rad/s, which no 10 kHz servo realises.
This reading is an assumption, not the thesis's statement.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from functools import cached_property
from typing import Any

import casadi as ca
import numpy as np

from ..errors import ProblemError
from ..plants.base import Plant, RigidBody
from ..plants.slider_crank import NonlinearWireBonder
from .report import nominal_plant
from .simulate import Trajectory, simulate
from .vibration import end_tolerances, end_verdict, peak_tip_acceleration, residual_vibration, settling_time

FEEDFORWARDS = ("linear", "nonlinear", "none")
GAIN_SETS = ("bandwidth", "thesis", "thesis-7.4")
#: Default closed-loop bandwidth of the PD design, Hz.
DEFAULT_BANDWIDTH_HZ = 100.0
#: Thesis PD gains (Table 4.3; Table 7.4 swaps them), read as KP in N*m/rad, KD in N*m*ms/rad.
THESIS_GAINS = {"thesis": (36.0, 59.5e-3), "thesis-7.4": (59.5, 36.0e-3)}
#: A demand ``|u_ff + u_fb|`` beyond ``torque_limit (1 + SATURATION_RTOL)`` counts as saturated.
SATURATION_RTOL = 1e-6


@dataclass(frozen=True)
class PDGains:
    """PD feedback gains on the motor angle: ``kp`` N*m/rad, ``kd`` N*m*s/rad."""

    kp: float
    kd: float
    source: str = ""

    def __post_init__(self) -> None:
        for k in ("kp", "kd"):
            v = getattr(self, k)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v >= 0):
                raise ProblemError(f"gains.{k}: must be a finite number >= 0, got {v!r}")


def pd_gains(gains: str | PDGains = "bandwidth", inertia: float = 1.0, damping: float = 0.0,
             bandwidth_hz: float = DEFAULT_BANDWIDTH_HZ) -> PDGains:
    """PD gains by name: ``"bandwidth"`` (critically damped at ``bandwidth_hz`` on ``inertia``,
    ``damping``), ``"thesis"`` (Table 4.3) or ``"thesis-7.4"`` (Table 7.4), or a :class:`PDGains`."""
    if isinstance(gains, PDGains):
        return gains
    if gains == "bandwidth":
        if not (isinstance(bandwidth_hz, (int, float)) and 0 < bandwidth_hz < 1e5):
            raise ProblemError(f"bandwidth: must be in (0, 1e5) Hz, got {bandwidth_hz!r}")
        wc = 2 * math.pi * bandwidth_hz
        kd = max(2 * inertia * wc - damping, 0.0)
        return PDGains(inertia * wc**2, kd, f"critically damped at {bandwidth_hz:g} Hz")
    if gains in THESIS_GAINS:
        kp, kd = THESIS_GAINS[gains]
        return PDGains(kp, kd, "thesis Table 4.3" if gains == "thesis" else "thesis Table 7.4")
    raise ProblemError(f"gains: unknown gain set {gains!r}; valid: {', '.join(GAIN_SETS)}")


class ClosedLoopPlant(Plant):
    """Plant + reference model + 2-DOF controller, as one plant driven by the shaped command.

    Parameters
    ----------
    plant : the controlled (evaluation) plant
    reference : the reference model the shaped command drives (motor angle = reference)
    feedforward : ``"linear"``, ``"nonlinear"`` or ``"none"``
    gains : :class:`PDGains`
    torque_limit : actuator saturation ``|u_act| <= torque_limit`` (N*m)
    ff_inertia, ff_damping : ``J_eff``, ``b`` of the linear feedforward
    ff_model : nonlinear plant whose Lagrangian gives the computed torque (nominal parameters)
    """

    kind = "closed-loop"

    def __init__(self, plant: Plant, reference: Plant, feedforward: str, gains: PDGains, torque_limit: float,
                 ff_inertia: float, ff_damping: float, ff_model: NonlinearWireBonder | None = None) -> None:
        if feedforward not in FEEDFORWARDS:
            raise ProblemError(f"feedforward: unknown {feedforward!r}; valid: {', '.join(FEEDFORWARDS)}")
        if feedforward == "nonlinear" and ff_model is None:
            raise ProblemError("feedforward: 'nonlinear' needs a slider-crank model (wire-bonder plants only)")
        self.plant, self.reference, self.feedforward, self.gains = plant, reference, feedforward, gains
        self.torque_limit = float(torque_limit)
        self.ff_inertia, self.ff_damping, self.ff_model = float(ff_inertia), float(ff_damping), ff_model
        self.n_plant = plant.nx
        self.state_names = tuple(plant.state_names) + tuple(f"ref_{n}" for n in reference.state_names)
        self.position_index = plant.position_index
        self.position_unit, self.input_unit = plant.position_unit, plant.input_unit
        self.name = f"closed-loop({plant.name}, ff={feedforward})"

    # --- the controller ----------------------------------------------------------------
    @property
    def ff_lead_s(self) -> float:
        """Time constant of the amplifier lag the feedforward inverts: the reference model's, when both the
        reference (the design model) and the machine have one (0 otherwise)."""
        lag = self.reference.input_lag_s
        return float(lag) if lag > 0 and self.plant.input_lag_s > 0 else 0.0

    @cached_property
    def _feedforward(self) -> ca.Function:
        """``(x_ref, u) -> u_ff``: the model torque of the reference motion; through a lag ``T`` (see
        :attr:`ff_lead_s`) the amplifier input whose lagged response is that torque, ``tau + T dtau/dt``
        along the reference's own motion (``dtau/dt`` by AD; the command is constant between its knots).
        Sending the acting torque itself through the lag would lag it twice: the design already did."""
        xr, u = ca.SX.sym("xr", self.reference.nx), ca.SX.sym("u")
        ri = self.reference.position_index
        th_r, thd_r = xr[ri], xr[ri + 1]
        xdot_r = self.reference.ode_expr(xr, u)
        thdd_r = xdot_r[ri + 1]
        if self.feedforward == "linear":
            tau = self.ff_inertia * thdd_r + self.ff_damping * thd_r
        elif self.feedforward == "nonlinear":
            tau = self.ff_model.lagrangian.inverse_dynamics(th_r, thd_r, thdd_r)
        else:
            tau = 0.0 * u
        if self.ff_lead_s > 0 and self.feedforward != "none":
            tau = tau + self.ff_lead_s * ca.jtimes(tau, xr, xdot_r)
        return ca.Function("feedforward", [xr, u], [tau])

    def _control(self, x: Any, u: Any) -> tuple[Any, Any, Any]:
        """``(u_ff, u_fb, u_act)`` for closed-loop state ``x`` and shaped command ``u``."""
        xp, xr = x[: self.n_plant], x[self.n_plant:]
        pi, ri = self.plant.position_index, self.reference.position_index
        th_r, thd_r = xr[ri], xr[ri + 1]
        u_ff = self._feedforward(xr, u)
        u_fb = self.gains.kp * (th_r - xp[pi]) + self.gains.kd * (thd_r - xp[pi + 1])
        lim = self.torque_limit
        u_act = ca.fmin(ca.fmax(u_ff + u_fb, -lim), lim)
        return u_ff, u_fb, u_act

    def ode_expr(self, x: ca.SX, u: ca.SX) -> ca.SX:
        xp, xr = x[: self.n_plant], x[self.n_plant:]
        _, _, u_act = self._control(x, u)
        return ca.vertcat(self.plant.ode_expr(xp, u_act), self.reference.ode_expr(xr, u))

    def tip_expr(self, x: ca.SX, u: ca.SX) -> ca.SX:
        _, _, u_act = self._control(x, u)
        return self.plant.tip_expr(x[: self.n_plant], u_act)

    @cached_property
    def control(self) -> ca.Function:
        """``(x, u) -> (u_ff, u_fb, u_act, error)``: the controller's signals (N*m; error in rad)."""
        x, u = ca.SX.sym("x", self.nx), ca.SX.sym("u")
        u_ff, u_fb, u_act = self._control(x, u)
        err = x[self.n_plant + self.reference.position_index] - x[self.plant.position_index]
        return ca.Function("control", [x, u], [u_ff, u_fb, u_act, err], ["x", "u"], ["u_ff", "u_fb", "u_act", "error"])

    # --- Plant interface -----------------------------------------------------------------
    def rest_state(self, position: float) -> np.ndarray:
        """The closed loop's equilibrium with the reference at rest at ``position``.

        Without gravity feedforward the PD must hold the gravity torque itself, so the plant
        rests a little off the reference, where ``KP (theta_ref - theta) + u_ff = u_hold(theta)``.
        """
        xr = self.reference.rest_state(position)
        u_ref = self.reference.hold_input(position)
        x_probe = np.concatenate([self.plant.rest_state(position), xr])
        u_ff = float(self._control(ca.DM(x_probe), u_ref)[0])
        theta = pd_rest_angle(self.plant, self.gains.kp, position, u_ff, 1e-12)
        return np.concatenate([self.plant.rest_state(theta), xr])

    def hold_input(self, position: float) -> float:
        return self.reference.hold_input(position)

    def position_range(self) -> tuple[float, float] | None:
        return self.plant.position_range()

    def rigid_body(self) -> RigidBody:
        return self.plant.rigid_body()

    def spec(self) -> dict[str, Any]:
        return {"kind": self.kind, "plant": self.plant.spec(), "reference": self.reference.spec(),
                "feedforward": self.feedforward, "kp": self.gains.kp, "kd": self.gains.kd,
                "torque_limit": self.torque_limit}


def pd_rest_angle(plant: Plant, kp: float, position: float, u_ff: float, tol: float) -> float:
    """Where ``plant`` rests under the PD holding the reference at ``position`` with feedforward ``u_ff``:
    ``KP (position - theta) + u_ff = u_hold(theta)`` (``position`` itself if that is within ``tol``)."""
    def imbalance(th: float) -> float:
        return kp * (position - th) + u_ff - plant.hold_input(th)

    if abs(imbalance(position)) <= tol:
        return position
    if kp <= 0:
        raise ProblemError("gains.kp: zero stiffness cannot hold the plant at rest")
    span = 2 * abs(imbalance(position)) / kp + 1e-12
    from scipy.optimize import brentq  # lazy (issue 11 item 4)

    return brentq(imbalance, position - span, position + span, xtol=1e-15)


def loop_metrics(traj: Trajectory, limit: float, error: np.ndarray, end_error: float,
                 u_fb_move: np.ndarray, move: Any, position_tol: float | None = None,
                 velocity_tol: float | None = None) -> dict[str, float]:
    """The report keys both loops share: vibration, tracking ``error`` (rad), feedback effort over the move,
    and the end state (the plant's position and velocity at the end of the window, against ``move.end``,
    with the tolerances of :func:`~wb_ocp.analysis.vibration.end_tolerances`)."""
    res, peak = residual_vibration(traj), peak_tip_acceleration(traj)
    plant, xe = traj.plant, traj.at_end()
    pi = plant.position_index
    ptol, vtol = end_tolerances(move, traj.move_end_s, position_tol, velocity_tol)
    return {"residual_vibration_m_s2": res, "percentage_residual": 100.0 * res / peak if peak > 0 else 0.0,
            "settling_time_s": settling_time(traj, limit), "peak_tip_acceleration_m_s2": peak,
            "max_tracking_error_rad": float(np.max(np.abs(error))), "end_tracking_error_rad": float(end_error),
            "peak_pd_torque_Nm": float(np.max(np.abs(u_fb_move))),
            "rms_pd_torque_Nm": float(np.sqrt(np.mean(u_fb_move ** 2))), "vibration_limit_m_s2": float(limit),
            "end_position_error": float(xe[pi] - move.end), "end_velocity": float(xe[pi + 1]),
            "position_tol": ptol, "velocity_tol": vtol}


@dataclass
class LoopReport:
    """The fields both loop reports share (SI units; angles rad, torques N*m) and their verdict.

    ``end_position_error``/``end_velocity``: the plant's motor position minus the move's end, and its
    velocity, at the end of the simulated window. ``within_limit``: residual <= limit,
    ``|end_position_error| <= position_tol`` and the actuator never saturated (:meth:`never_saturated`);
    ``at_rest``: that, and ``|end_velocity| <= velocity_tol`` (the rule of
    :func:`~wb_ocp.analysis.vibration.end_verdict`, which open-loop simulations and drive tables use too).
    """

    feedforward: str
    plant: str
    residual_vibration_m_s2: float
    percentage_residual: float
    settling_time_s: float
    peak_tip_acceleration_m_s2: float
    max_tracking_error_rad: float
    end_tracking_error_rad: float
    peak_pd_torque_Nm: float
    rms_pd_torque_Nm: float
    peak_torque_Nm: float
    saturated_fraction: float
    kp_Nm_rad: float
    kd_Nm_s_rad: float
    gains: str
    vibration_limit_m_s2: float
    end_position_error: float
    end_velocity: float
    position_tol: float
    velocity_tol: float

    def never_saturated(self) -> bool:
        """The actuator delivered every demand during the move."""
        return self.saturated_fraction == 0.0

    def _verdict(self) -> tuple[bool, bool]:
        within, at_rest = end_verdict(self.residual_vibration_m_s2, self.end_position_error, self.end_velocity,
                                      self.vibration_limit_m_s2, self.position_tol, self.velocity_tol)
        ok = self.never_saturated()
        return within and ok, at_rest and ok

    @property
    def within_limit(self) -> bool:
        return self._verdict()[0]

    @property
    def at_rest(self) -> bool:
        return self._verdict()[1]

    def to_dict(self) -> dict[str, Any]:
        d = dataclasses.asdict(self)
        d["within_limit"], d["at_rest"] = self._verdict()
        return d


@dataclass
class ClosedLoopReport(LoopReport):
    """Closed-loop evaluation (the fields of :class:`LoopReport`, and the feedforward alone: its peak, and
    the share of the move it exceeds the torque limit, so that a small PD effort next to a large
    saturated share is explained)."""

    peak_feedforward_torque_Nm: float
    feedforward_saturated_fraction: float


def closed_loop_plant(sol: Any, plant: Plant, feedforward: str = "nonlinear", gains: str | PDGains = "bandwidth",
                      bandwidth_hz: float = DEFAULT_BANDWIDTH_HZ, reference: Plant | None = None) -> ClosedLoopPlant:
    """Build the 2-DOF closed loop of solution ``sol`` around ``plant``.

    ``J_eff, b`` of the linear feedforward and the bandwidth gain design come from the
    reference model's rigid body (a linear wire bonder) or the move-averaged inertia (nonlinear).
    """
    ref = reference if reference is not None else nominal_plant(sol)
    move = sol.move
    # the move-averaged inertia on the nonlinear model (its linear model), the rigid body on a linear one
    rb = (ref if ref.is_lti else ref.linear_model(move.start, move.end) or ref).rigid_body()
    J_eff, b = rb.inertia, rb.damping
    g = pd_gains(gains, J_eff, b, bandwidth_hz)
    ff_model = ref.computed_torque_model() or plant.computed_torque_model()
    return ClosedLoopPlant(plant, ref, feedforward, g, move.torque_limit, J_eff, b, ff_model)


def simulate_closed_loop(sol: Any, plant: Plant, feedforward: str = "nonlinear", gains: str | PDGains = "bandwidth",
                         bandwidth_hz: float = DEFAULT_BANDWIDTH_HZ, after_s: float | None = None,
                         reference: Plant | None = None, *, position_tol: float | None = None,
                         velocity_tol: float | None = None
                         ) -> tuple[ClosedLoopReport, Trajectory, dict[str, np.ndarray]]:
    """Simulate ``sol``'s command through the 2-DOF loop on ``plant``.

    ``position_tol``/``velocity_tol`` are the end-state tolerances of the verdict (plant position units;
    defaults of :func:`~wb_ocp.analysis.vibration.end_tolerances`).

    Returns the report, the trajectory (of the closed loop; ``traj.x[:, :plant.nx]`` are the
    plant states) and the controller signals ``{"u_ff", "u_fb", "u_act", "error"}`` sampled on
    ``traj.t``.
    """
    cl = closed_loop_plant(sol, plant, feedforward, gains, bandwidth_hz, reference)
    traj = simulate(sol.command, cl, x0=cl.rest_state(sol.move.start), after_s=after_s)
    f = cl.control.map(traj.t.size)
    u_ff, u_fb, u_act, err = (np.asarray(v).ravel() for v in f(traj.x.T, traj.u[None, :]))
    during = traj.t <= traj.move_end_s
    end = traj.at_end()
    report = ClosedLoopReport(
        feedforward=feedforward, plant=plant.name,
        **loop_metrics(traj, sol.move.vibration_limit, err,
                       end[cl.n_plant + cl.reference.position_index] - end[plant.position_index], u_fb[during],
                       sol.move, position_tol, velocity_tol),
        peak_torque_Nm=float(np.max(np.abs(u_act[during]))),
        # saturated = the actuator cannot deliver the demand (not: the command sits at the limit)
        saturated_fraction=float(np.mean(np.abs(u_ff[during] + u_fb[during])
                                         > cl.torque_limit * (1 + SATURATION_RTOL))),
        kp_Nm_rad=cl.gains.kp, kd_Nm_s_rad=cl.gains.kd, gains=cl.gains.source,
        peak_feedforward_torque_Nm=float(np.max(np.abs(u_ff[during]))),
        feedforward_saturated_fraction=float(np.mean(np.abs(u_ff[during]) > cl.torque_limit * (1 + SATURATION_RTOL))),
    )
    return report, traj, {"u_ff": u_ff, "u_fb": u_fb, "u_act": u_act, "error": err}


#: The thesis's four closed-loop cases (section 7.5): (name, evaluation plant kind, feedforward).
CASES = (
    ("nonlinear plant, nonlinear FF", "nonlinear", "nonlinear"),
    ("nonlinear plant, linear FF", "nonlinear", "linear"),
    ("linear plant, linear FF", "linear", "linear"),
    ("nonlinear plant, no FF", "nonlinear", "none"),
)


def closed_loop_cases(sol: Any, gains: str | PDGains = "bandwidth", bandwidth_hz: float = DEFAULT_BANDWIDTH_HZ,
                      amplifier_lag: bool = False) -> list[dict[str, Any]]:
    """The four cases of thesis section 7.5 for a wire-bonder solution (reports as dicts, with ``case``)."""
    from ..plants import convert

    nominal = nominal_plant(sol)
    out = []
    for name, kind, ff in CASES:
        plant = convert(nominal, kind, sol.move.start, sol.move.end)
        if amplifier_lag:
            plant = plant.with_amplifier_lag()
        rep, _, _ = simulate_closed_loop(sol, plant, ff, gains, bandwidth_hz)
        out.append({"case": name, **rep.to_dict()})
    return out
