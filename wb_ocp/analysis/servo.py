"""The 2-DOF servo loop at the drive's sample rate (README "From a design to a drive"). Numerics only.

Discrete time at ``rate_hz`` (period ``Ts``). At each sample ``t_k = k Ts``:

* the encoder reads the motor angle ``theta(t_k)``, quantised to ``2 pi / 2^encoder_bits`` if
  ``encoder_bits`` is set (round to the nearest count; counts per revolution ``2^bits``);
* the reference is the **design plant's** response to the designed command (the solution's
  nominal design plant without robust copies, driven by ``sol.command`` exactly as designed),
  taken exactly at ``t_k`` (:func:`wb_ocp.analysis.drive.reference_at`);
* error ``e_k = theta_ref(t_k) - theta_meas_k``; feedback
  ``u_fb_k = KP e_k + KD (e_k - e_{k-1}) / Ts + u_I_k``, ``u_I_k = u_I_{k-1} + KI Ts e_k``
  (backward difference; the integral is frozen while the actuator saturates: anti-windup);
* feedforward: row ``k`` of the drive table at ``rate_hz`` (:func:`~wb_ocp.analysis.drive.drive_table`:
  the designed samples at the design rate, else the impulse-preserving resample), then
  ``hold_after``; ``feedforward="none"`` drops it;
* actuator: ``u_k = sat_Tm(ff_k + u_fb_{k-d})`` held on ``[t_k, t_{k+1})``, with ``Tm`` the
  move's full ``torque_limit`` (the design used ``design_torque_limit = (1 - torque_reserve) Tm``,
  so the reserve is the feedback's headroom) and ``d = delay_samples`` (0 or 1: with one sample
  of computation delay the feedback computed from the reading at ``t_k`` acts on
  ``[t_{k+1}, t_{k+2})``; the feedforward rows are known ahead and are not delayed).

The plant is propagated exactly over each hold for an LTI plant (matrix exponential), or by
DOP853 (rtol 1e-10; one step per hold where it passes scipy's acceptance test, else scipy's adaptive
``solve_ivp``: :class:`_Stepper`) for a nonlinear one, with output points at least 64 per period of the
fastest flexible mode; the vibration metrics are :mod:`wb_ocp.analysis.vibration`'s. The loop
keeps running after the move over the same window as :func:`wb_ocp.analysis.simulate`.

PD gains: :func:`wb_ocp.analysis.closed_loop.pd_gains` (default critically damped at 100 Hz on
the reference's rigid body), the same as the continuous loop's.

Saturation is counted where the actuator cannot deliver the demand,
``|ff_k + u_fb_{k-d}| > Tm (1 + SATURATION_RTOL)``; as ``|ff_k| <= Tm`` that needs a feedback
torque above ``SATURATION_RTOL Tm``, so a saturated loop never reports zero feedback effort.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from ..errors import ProblemError
from ..plants.base import Plant
from .closed_loop import (
    DEFAULT_BANDWIDTH_HZ,
    SATURATION_RTOL,
    LoopReport,
    PDGains,
    closed_loop_plant,
    loop_metrics,
    pd_rest_angle,
)
from .drive import MAX_ROWS, check_rate, drive_table, reference_at
from .report import nominal_plant
from .simulate import SAMPLES_PER_PERIOD, Trajectory, _tip, default_window_s

SERVO_FEEDFORWARDS = ("command", "none")
#: DOP853's tolerances over each hold (``atol`` per state, times ``max(|x|, 1)`` at the hold's start).
RTOL_ATOL = (1e-10, 1e-12)


@dataclass
class ServoReport(LoopReport):
    """Discrete servo-loop evaluation (SI units; angles rad, torques N*m).

    ``saturated_fraction`` is over the move's samples, ``saturated_samples`` over the whole run
    (move and window after it); ``rows``/``table_move_time_s`` are the drive table's
    (``feedforward_resampled``: not the designed samples but their impulse-preserving resample);
    ``peak_pd_torque_Nm``/``rms_pd_torque_Nm`` are of the feedback torque ``u_fb`` (PD plus
    integral) over the move. ``within_limit``/``at_rest``: as :class:`LoopReport`, with "never
    saturated" meaning no sample of the run saturated.
    """

    servo_rate_hz: float
    saturated_samples: int
    torque_limit_Nm: float
    design_torque_limit_Nm: float
    ki_Nm_rad_s: float
    encoder_bits: int | None
    delay_samples: int
    rows: int
    table_move_time_s: float
    feedforward_resampled: bool

    def never_saturated(self) -> bool:
        """No sample of the whole run saturated."""
        return self.saturated_samples == 0


class _Stepper:
    """Propagates the plant over one hold ``Ts`` with ``sub`` output points.

    A non-LTI plant: one DOP853 step over the hold (scipy's tableau, evaluated in one CasADi call:
    :func:`wb_ocp.analysis.simulate._grid_step`), the points inside it from DOP853's dense output, kept when the
    step passes the acceptance test scipy's adaptive DOP853 applies to its own steps (the same ``rtol``, ``atol``);
    else scipy's adaptive ``solve_ivp`` over the hold, as :mod:`wb_ocp.analysis.simulate` does. On the bond cycle
    at 20 kHz every hold passes (a few us a sample instead of ~0.35 ms through ``solve_ivp``)."""

    def __init__(self, plant: Plant, Ts: float, sub: int) -> None:
        self.plant, self.Ts, self.sub = plant, Ts, sub
        self.lti = plant.is_lti
        self.dop = None
        if self.lti:
            self.Phi, self.Gam = plant.exact_step(Ts / sub)
        else:
            self.f = plant.ode_numeric
            ode = plant.ode
            if ode.n_in() == 2 and ode.numel_in(1) == 1:  # (x, u) -> xdot with a scalar input
                from ..numeric import Buffered
                from .simulate import _grid_step

                self.dop = Buffered(_grid_step(ode)[1])
                self.n_u = self.dop.f.numel_in(1)  # the input at the step's stages (constant over a hold)
                self.theta = np.arange(1, sub) / sub  # the points inside the hold, as fractions of it

    def step(self, x: np.ndarray, u: float, t0: float) -> np.ndarray:
        """(sub, nx) states at ``t0 + j Ts / sub``, ``j = 1..sub``."""
        if self.lti:
            out = np.empty((self.sub, x.size))
            for j in range(self.sub):
                x = self.Phi @ x + self.Gam * u
                out[j] = x
            return out
        scale = np.maximum(np.abs(x), 1.0)
        if self.dop is not None:
            from .simulate import _dense

            x1, err, F = self.dop(x, np.full(self.n_u, u), self.Ts, RTOL_ATOL[1] * scale, RTOL_ATOL[0])
            if err[0] < 1.0 and np.all(np.isfinite(x1)):
                out = np.empty((self.sub, x.size))
                m = self.sub - 1
                if m:
                    out[:m] = _dense(np.broadcast_to(F.reshape(1, -1, x.size), (m, F.size // x.size, x.size)),
                                     np.broadcast_to(x, (m, x.size)), self.theta)
                out[m] = x1
                return out
        f = self.f
        t_eval = t0 + self.Ts * np.arange(1, self.sub + 1) / self.sub
        from scipy.integrate import solve_ivp  # lazy (issue 11 item 4)

        r = solve_ivp(lambda t, y: f(y, u), (t0, t0 + self.Ts), x, method="DOP853",
                      t_eval=t_eval, rtol=RTOL_ATOL[0], atol=RTOL_ATOL[1] * scale)
        if not r.success:
            raise ProblemError(f"servo simulation failed at t = {t0:g} s: {r.message}")
        return r.y.T


def simulate_servo(sol: Any, plant: Plant | None = None, rate_hz: float = 20000.0, *,
                   gains: str | PDGains = "bandwidth", bandwidth_hz: float = DEFAULT_BANDWIDTH_HZ,
                   ki: float = 0.0, encoder_bits: int | None = None, delay_samples: int = 0,
                   feedforward: str = "command", after_s: float | None = None,
                   position_tol: float | None = None, velocity_tol: float | None = None,
                   ) -> tuple[ServoReport, Trajectory, dict[str, np.ndarray]]:
    """Run ``sol``'s command through the discrete 2-DOF servo loop at ``rate_hz`` on ``plant``.

    Parameters
    ----------
    sol : the solution (its move gives start, end, ``torque_limit`` and the vibration limit)
    plant : the controlled plant; default the solution's nominal design plant
    rate_hz : servo (and drive-table) rate, Hz
    gains, bandwidth_hz : PD gains, as in :func:`wb_ocp.analysis.closed_loop.pd_gains`
    ki : integral gain, N*m/(rad*s) (0: PD)
    encoder_bits : encoder resolution, ``2^bits`` counts per revolution (``None``: exact angle)
    delay_samples : 0 or 1 sample of computation delay on the feedback
    feedforward : ``"command"`` (the drive table) or ``"none"``
    after_s : time simulated after the move (default :func:`wb_ocp.analysis.simulate.default_window_s`)
    position_tol, velocity_tol : end-state tolerances of the verdict (plant position units; defaults of
        :func:`~wb_ocp.analysis.vibration.end_tolerances`)

    Returns
    -------
    report, trajectory (plant states; ``move_end_s`` = the table's end), signals sampled per servo
    sample ``{"t", "theta_ref", "theta_meas", "u_ff", "u_fb", "u_act", "saturated"}`` (length ``K``).
    """
    rate = check_rate(rate_hz, "servo_rate")
    Ts = 1.0 / rate
    if feedforward not in SERVO_FEEDFORWARDS:
        raise ProblemError(f"feedforward: unknown {feedforward!r} for the servo loop; "
                           f"valid: {', '.join(SERVO_FEEDFORWARDS)}")
    if not (isinstance(ki, (int, float)) and math.isfinite(ki) and ki >= 0):
        raise ProblemError(f"ki: must be a finite number >= 0, got {ki!r}")
    if delay_samples not in (0, 1) or isinstance(delay_samples, bool):
        raise ProblemError(f"delay_samples: must be 0 or 1, got {delay_samples!r}")
    ref_plant = nominal_plant(sol)
    plant = plant if plant is not None else ref_plant
    if encoder_bits is not None:
        if isinstance(encoder_bits, bool) or not isinstance(encoder_bits, int) or not 1 <= encoder_bits <= 48:
            raise ProblemError(f"encoder_bits: must be an integer in [1, 48], got {encoder_bits!r}")
        if plant.position_unit != "rad":
            raise ProblemError(f"encoder_bits: a rotary encoder needs an angle; the plant's position is in "
                               f"{plant.position_unit}")
    q = 2 * math.pi / 2.0**encoder_bits if encoder_bits is not None else 0.0

    move = sol.move
    Tm = float(move.torque_limit)
    table = drive_table(sol, rate, resample=True, key="servo_rate")
    N = table.rows
    after = default_window_s(plant, table.move_time_s) if after_s is None else float(after_s)
    if not (after >= 0 and math.isfinite(after)):
        raise ProblemError(f"after_s: must be a finite number >= 0, got {after_s!r}")
    K = N + int(math.ceil(after * rate - 1e-9))
    if K > MAX_ROWS:
        raise ProblemError(f"servo_rate: {rate:g} Hz gives {K} samples with the window; at most {MAX_ROWS}")
    gains_ = closed_loop_plant(sol, plant, "none", gains, bandwidth_hz, reference=ref_plant).gains
    kp, kd = gains_.kp, gains_.kd

    t_k = np.arange(K + 1) / rate
    xr = reference_at(sol, t_k, ref_plant)
    th_ref = xr[:, ref_plant.position_index]
    ff = np.full(K, table.hold_after)
    ff[:N] = table.values
    if feedforward == "none":
        ff[:] = 0.0
    ff_before = table.hold_before if feedforward == "command" else 0.0

    # start in equilibrium: the integral (if any) or a PD offset holds what the feedforward does not
    pi = plant.position_index
    u_I = plant.hold_input(move.start) - ff_before if ki > 0 else 0.0
    theta0 = move.start if ki > 0 else pd_rest_angle(plant, kp, th_ref[0], ff_before, 1e-12 * Tm)
    x = plant.rest_state(theta0)

    modes = plant.flexible_modes()
    w_max = max((m[0] for m in modes), default=0.0)
    sub = max(1, math.ceil(Ts * w_max * SAMPLES_PER_PERIOD / (2 * math.pi))) if w_max > 0 else 1
    stepper = _Stepper(plant, Ts, sub)

    def measure(th: float) -> float:
        return q * round(th / q) if q > 0 else th

    e_prev = th_ref[0] - measure(x[pi])
    fb_prev = kp * e_prev + u_I  # the feedback holding the start equilibrium
    th_meas = np.empty(K)
    u_fb = np.empty(K)
    u_act = np.empty(K)
    sat = np.zeros(K, dtype=bool)
    X = np.empty((K * sub + 1, plant.nx))
    X[0] = x
    for k in range(K):
        th_meas[k] = measure(x[pi])
        e = th_ref[k] - th_meas[k]
        fb_now_pd = kp * e + kd * (e - e_prev) / Ts
        fb_now = fb_now_pd + u_I + ki * Ts * e
        fb = fb_prev if delay_samples == 1 else fb_now
        demand = ff[k] + fb
        u = min(max(demand, -Tm), Tm)
        sat[k] = abs(demand) > Tm * (1 + SATURATION_RTOL)
        if ki > 0 and not (sat[k] and np.sign(e) == np.sign(demand)):
            u_I += ki * Ts * e
        u_fb[k], u_act[k] = fb_now, u
        X[1 + k * sub: 1 + (k + 1) * sub] = stepper.step(x, u, k * Ts)
        x = X[(k + 1) * sub]
        e_prev, fb_prev = e, fb_now

    t = np.arange(K * sub + 1) * (Ts / sub)
    u_pts = np.append(np.repeat(u_act, sub), u_act[-1])
    traj = Trajectory(t, X, u_pts, _tip(plant, X, u_pts), table.move_time_s, plant)
    err = th_ref - X[::sub, pi]
    during = slice(0, N)
    report = ServoReport(
        servo_rate_hz=rate, feedforward=feedforward, plant=plant.name,
        **loop_metrics(traj, move.vibration_limit, err, err[N], u_fb[during], move, position_tol, velocity_tol),
        peak_torque_Nm=float(np.max(np.abs(u_act))), saturated_fraction=float(np.mean(sat[during])),
        saturated_samples=int(np.count_nonzero(sat)), torque_limit_Nm=Tm,
        design_torque_limit_Nm=float(move.design_torque_limit), kp_Nm_rad=kp, kd_Nm_s_rad=kd,
        ki_Nm_rad_s=float(ki), gains=gains_.source, encoder_bits=encoder_bits, delay_samples=int(delay_samples),
        rows=N, table_move_time_s=table.move_time_s, feedforward_resampled=table.resampled,
    )
    signals = {"t": t_k[:K], "theta_ref": th_ref[:K], "theta_meas": th_meas, "u_ff": ff, "u_fb": u_fb,
               "u_act": u_act, "saturated": sat}
    return report, traj, signals
