"""Ramped-sinusoid front end (thesis section 7.1): a smooth motion whose torque is the plant's inverse dynamics.

**The basis is our definition.** The thesis (section 7.1, refs [2], [28]: Meckl & Seering; Meckl &
Kinceler) gives no formula and the papers could not be consulted, so wb_ocp uses its own
definition (README "How it works"). The motion is a sum of ramped sinusoids

    theta(t) = theta_0 + dtheta * sum_n c_n r_n(t / t_f),   r_n(s) = s - sin(2 pi n s) / (2 pi n),

``n = 1 .. harmonics``; every ``r_n`` goes from 0 to 1 with zero velocity and acceleration at both
ends, so ``sum c_n = 1`` is a rest-to-rest move. The torque is the design plant's inverse dynamics
of that motion: ``J_eff thdd + b thd`` for linear plants (``plant.rigid_body()``), the computed
torque ``J1(theta) thdd + 1/2 J1'(theta) thd^2 + b thd + dU/dtheta`` on the nonlinear slider-crank
(``plant.lagrangian.inverse_dynamics``), sampled at ``intervals + 1`` grid nodes and applied as a
first-order-hold command (exact piecewise-linear input on LTI plants). On a plant with the amplifier
lag ``1/(tau s + 1)`` the command is ``u_act + tau du_act/dt`` (:func:`command_torque`), so the lagged
torque is the inverse dynamics.

Excitation over a band: for a series mode ``(omega', zeta)`` driven by the motion, the residual
vibration phasor is ``I(omega') = int_0^t_f thdd(t) exp((zeta omega' - i omega_d')(t - t_f)) dt``,
in closed form ``dtheta / t_f * sum_n c_n k_n^2 (exp(-a) - 1) / (a^2 + k_n^2)`` with
``k_n = 2 pi n``, ``a = (zeta omega' - i omega_d') t_f``. The band measure is the RMS over
``band_points`` frequencies ``omega (1 - band) .. omega (1 + band)`` of ``omega' t_f^2 |I| / dtheta``
(dimensionless; about ``(peak shape acceleration) / 100`` times the percentage residual vibration).

Two stages:

1. for a trial ``t_f``, the coefficients minimising the band measure subject to ``sum c_n = 1`` and a
   zero residual at the design frequency (a multiple zero, approximated by nearby zeros, for a
   robust order ``r``) -- an equality-constrained least squares; ``t_f`` is the shortest with
   ``|u| <= Tm`` (scan plus bisection);
2. the minimum-time OCP over ``(t_f, c)`` on the multiple-shooting transcription: end at rest
   (or within the vibration budget) on every design scenario, robust copies included, enforced by
   the transcription; ``|u| <= Tm`` at the grid nodes (exact for first-order hold); the band
   measure at most ``1 + band_slack`` times stage 1's, or at most the equivalent of ``band_floor``
   percent residual vibration over the band, whichever is larger (the floor lets the OCP trade a
   negligible excitation for time, and keeps the grid's sampling error from making stage 1's point
   infeasible). ``sum c_n = 1`` is then met up to the sampling error of the grid (the transcription
   fixes the end position; ``decision`` reports it).

The OCP's coefficients are acceleration-scaled, ``c = a (t_f / t_ref)^2``, so the inertia torque does
not change with ``t_f`` (IPOPT converges in tens of iterations instead of thousands). On the nonlinear
plant the OCP starts from the same design on the linearised wire bonder (move-averaged inertia), a
warm start from a ramped-sinusoid solution with the same number of harmonics is tried first, and a
failed start is retried from a 10 % longer stage-1 move. On LTI plants a result more than 1 % longer than its
stage-1 start is a failed start too (:data:`_LONGER_THAN_START`: that start is feasible, so such a point is not the
minimum time).
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass
from typing import Any
from weakref import WeakKeyDictionary

import casadi as ca
import numpy as np

from ..command import Command
from ..errors import ProblemError, SolveError
from ..ocp.transcription import FrontEndNLP, Schedule
from ..plants.base import Plant
from ..solution import Decision, decision_field
from ..validation import in_range, integer
from .base import FrontEnd, FrontEndResult, option

log = logging.getLogger(__name__)

#: Lightly damped modes (zeta below this) count as flexible when no mode list is available.
_MIN_ZETA = 1e-4
#: Stage 1 scans t_f in steps of this fraction of the rigid-body bound, up to MAX_STRETCH times it.
_SCAN_STEP = 0.01
_MAX_STRETCH = 6.0
#: Dense samples per move used to find the peak torque in stage 1.
_PEAK_SAMPLES = 600
#: Relative spacing of the nearby zeros that stand in for a multiple zero (robust order >= 1).
_ROBUST_SPACING = 2e-3
#: Stage 2 retries from a longer stage-1 move by this factor if the OCP fails.
_RETRY_STRETCH = 1.1
#: A stage-2 result longer than its stage-1 start by more than this fraction failed, on LTI plants: that start is
#: feasible (up to the grid's sampling error, which the band floor absorbs), so a minimum-time optimum is never much
#: longer (the linear-model start of a nonlinear design is not feasible there: its optimum is 16 % longer). On the
#: ascent to clamp (r = 0, the linear model) with OpenBLAS's Sandybridge kernels IPOPT wandered for 278 iterations
#: and stopped "Solved_To_Acceptable_Level" at 75.6 ms from the 6.63 ms start (6.14 ms with the Haswell kernels).
_LONGER_THAN_START = 0.01


def design_mode(plant: Plant) -> tuple[float, float] | None:
    """``(omega_n rad/s, zeta)`` of the lowest flexible mode of a design plant, or ``None``."""
    modes = plant.flexible_modes()
    return (float(modes[0][0]), max(float(modes[0][1]), _MIN_ZETA)) if modes else None


def basis(s: np.ndarray, harmonics: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``r_n(s)``, ``r_n'(s)``, ``r_n''(s)`` at ``s`` (M,), each (M, harmonics)."""
    k = 2.0 * math.pi * np.arange(1, harmonics + 1)
    ks = np.outer(np.asarray(s, float), k)
    return ks / k - np.sin(ks) / k, 1.0 - np.cos(ks), k * np.sin(ks)


def basis_jerk(s: np.ndarray, harmonics: int) -> np.ndarray:
    """Third derivative of ``r_n``, ``k_n^2 cos(k_n s)``, at ``s`` (M,): (M, harmonics)."""
    k = 2.0 * math.pi * np.arange(1, harmonics + 1)
    return k**2 * np.cos(np.outer(np.asarray(s, float), k))


_COMMAND_FUNCTIONS: WeakKeyDictionary = WeakKeyDictionary()


def command_function(plant: Plant) -> ca.Function:
    """``(q, qd, qdd, qddd) -> u``: the command whose *acting* input is the plant's inverse dynamics.

    ``plant.inverse_dynamics`` is the computed torque on the nonlinear slider-crank (inertia, velocity
    terms, damping, gravity) and the rigid body ``J_eff thdd + b thd`` on linear plants. With an input
    lag ``1/(tau s + 1)`` (``plant.input_lag_s``) the command is ``u_act + tau du_act/dt``, which makes the
    lagged torque equal ``u_act`` exactly (from rest, where both equal the hold torque); the command then
    steps at both ends of the move while the acting torque does not. Built once per plant object.
    """
    fn = _COMMAND_FUNCTIONS.get(plant)
    if fn is None:
        q, qd, qdd, qddd = (ca.SX.sym(n) for n in ("q", "qd", "qdd", "qddd"))
        expr = plant.inverse_dynamics(q, qd, qdd)
        tau = plant.input_lag_s
        if tau:
            expr = expr + tau * ca.jtimes(expr, ca.vertcat(q, qd, qdd), ca.vertcat(qd, qdd, qddd))
        fn = ca.Function("command_torque", [q, qd, qdd, qddd], [expr])
        _COMMAND_FUNCTIONS[plant] = fn
    return fn


def command_torque(plant: Plant, th: Any, thd: Any, thdd: Any, thddd: Any) -> Any:
    """:func:`command_function` of the motion at M points: numpy ``(M,)`` arrays or SX ``(M, 1)`` columns."""
    if isinstance(th, np.ndarray) and not plant.input_lag_s:
        # no lag: the inverse dynamics itself, vectorised by the plant (numpy for the rigid body, a mapped
        # Function for the computed torque): stage 1 calls this a few hundred times
        return np.asarray(plant.inverse_dynamics(th, thd, thdd), float).ravel()
    g = command_function(plant)
    if isinstance(th, np.ndarray):
        return np.asarray(g.map(th.size)(th[None], thd[None], thdd[None], thddd[None])).ravel()
    if th.numel() == 1:
        return g(th, thd, thdd, thddd)
    return g.map(th.numel())(th.T, thd.T, thdd.T, thddd.T).T


def residual_phasors(omegas: np.ndarray, zeta: float, t_f: Any, harmonics: int) -> Any:
    """Matrix ``P`` (K, harmonics), complex: ``omega' t_f^2 I(omega') / dtheta = P @ c`` (numpy)."""
    k = 2.0 * math.pi * np.arange(1, harmonics + 1)
    w = np.asarray(omegas, float)[:, None]
    a = (zeta * w - 1j * w * math.sqrt(1.0 - zeta**2)) * t_f
    return w * t_f * k**2 * (np.exp(-a) - 1.0) / (a**2 + k**2)


def peak_shape_acceleration(c: np.ndarray, harmonics: int, samples: int = 2000) -> float:
    """``max_s |sum_n c_n r_n''(s)|``: the motion's peak acceleration in units of ``dtheta / t_f^2``.

    The percentage residual vibration at ``omega'`` is about ``100 * measure / peak_shape_acceleration``.
    """
    return float(np.max(np.abs(basis(np.linspace(0.0, 1.0, samples + 1), harmonics)[2] @ c)))


def _phasor_sx(omegas: np.ndarray, zeta: float, t_f: ca.SX, c: ca.SX) -> tuple[list[ca.SX], list[ca.SX]]:
    """Real and imaginary parts of ``P @ c`` as SX, one per frequency (same formula as above)."""
    re_out, im_out = [], []
    wd_factor = math.sqrt(1.0 - zeta**2)
    n = c.numel()
    for w in omegas:
        ar, ai = zeta * w * t_f, -w * wd_factor * t_f  # a = ar + i ai
        er, ei = ca.exp(-ar) * ca.cos(ai) - 1.0, -ca.exp(-ar) * ca.sin(ai)  # exp(-a) - 1
        re, im = 0, 0
        for j in range(n):
            k = 2.0 * math.pi * (j + 1)
            dr, di = ar**2 - ai**2 + k**2, 2 * ar * ai  # a^2 + k^2
            den = dr**2 + di**2
            qr, qi = (er * dr + ei * di) / den, (ei * dr - er * di) / den
            re = re + c[j] * w * t_f * k**2 * qr
            im = im + c[j] * w * t_f * k**2 * qi
        re_out.append(re)
        im_out.append(im)
    return re_out, im_out


def _coefficients_sx(p: ca.SX) -> ca.SX:
    """``c = a (t_f / t_ref)^2`` from the decision vector (see :meth:`RampedSinusoid._nlp`)."""
    return p[5:] * (p[0] / p[4]) ** 2


@dataclass(frozen=True)
class RampedSinusoidOptions:
    harmonics: int = option(8, "number of ramped sinusoids N (at least 4 + 2 * robust), 1..40")
    band: float = option(0.15, "relative half-width of the band around omega: omega (1 +- band), 0..0.9")
    band_points: int = option(13, "frequencies sampled across the band, 1..200")
    band_slack: float = option(0.05, "stage 2 may raise the band measure by this fraction above stage 1's, 0..10")
    band_floor: float = option(0.25, "... or up to this percentage residual vibration over the band, 0..100")
    intervals: int | None = option(None, "first-order-hold grid intervals (default: the transcription's), 4..5000")

    def __post_init__(self) -> None:
        integer("front_end.harmonics", self.harmonics, 1, 40)
        in_range("front_end.band", self.band, 0.0, 0.9)
        integer("front_end.band_points", self.band_points, 1, 200)
        in_range("front_end.band_slack", self.band_slack, 0.0, 10.0)
        in_range("front_end.band_floor", self.band_floor, 0.0, 100.0)
        if self.intervals is not None:
            integer("front_end.intervals", self.intervals, 4, 5000)


@dataclass(frozen=True)
class RampedSinusoidDecision(Decision):
    """The coefficients ``c_n`` and move time, with the band measures of both stages."""

    move_time_s: float = decision_field("float", help="move time, s")
    coefficients: tuple[float, ...] = decision_field("floats", help="c_n (sum ~1)")
    coefficient_sum: float = decision_field("float", help="sum c_n (1 up to the grid's sampling error)")
    harmonics: int = decision_field("int", help="N")
    intervals: int = decision_field("int", help="first-order-hold grid intervals")
    band: float = decision_field("float", help="relative band half-width")
    band_measure: float = decision_field("float", help="band measure of the design")
    band_measure_stage1: float = decision_field("float", help="band measure of stage 1")
    stage1: dict = decision_field("table", help="stage 1: move_time_s, coefficients")
    design_mode: tuple[float, ...] | None = decision_field("floats", default=None, help="(omega, zeta) designed for")

    def validate(self, command: Command) -> None:
        if len(self.coefficients) != self.harmonics:
            raise ProblemError(f"decision.coefficients: {len(self.coefficients)} values for {self.harmonics} harmonics")
        self.check_duration("move_time_s", self.move_time_s, command)


class RampedSinusoid(FrontEnd):
    """Minimum-time sum of ramped sinusoids with low excitation over a band around the flexible mode
    (options: :class:`RampedSinusoidOptions`)."""

    name = "ramped-sinusoid"
    Options = RampedSinusoidOptions
    Decision = RampedSinusoidDecision

    def seed(self, ctx: Any, warm: Any) -> tuple[float, np.ndarray] | None:
        """A previous design with as many harmonics: coefficients are relative to the amplitude, so any
        move's design is a start."""
        dec = warm.decision
        if isinstance(dec, RampedSinusoidDecision) and dec.harmonics == self.harmonics:
            return dec.move_time_s, np.asarray(dec.coefficients, float)
        return None

    # ------------------------------------------------------------------------------
    def band_frequencies(self, omega: float) -> np.ndarray:
        """The ``band_points`` frequencies (rad/s) of the band around ``omega``."""
        if self.band_points == 1 or self.band == 0.0:
            return np.array([omega])
        return omega * (1.0 + self.band * np.linspace(-1.0, 1.0, self.band_points))

    def coefficients(self, t_f: float, mode: tuple[float, float] | None, robust: int) -> np.ndarray:
        """Stage-1 coefficients for a trial ``t_f``: least band measure, ``sum c = 1``, zero(s) at ``omega``."""
        N = self.harmonics
        if mode is None:
            return np.eye(N)[0]
        w, z = mode
        zeros = w * (1.0 + _ROBUST_SPACING * (np.arange(robust + 1) - robust / 2.0))
        Pz = residual_phasors(zeros, z, t_f, N)
        E = np.vstack([np.ones((1, N)), Pz.real, Pz.imag])
        e = np.zeros(E.shape[0])
        e[0] = 1.0
        Pb = residual_phasors(self.band_frequencies(w), z, t_f, N)
        H = (Pb.conj().T @ Pb).real / Pb.shape[0]
        # KKT of min c^T H c s.t. E c = e; a small ridge keeps it solvable when H is rank deficient
        H = H + 1e-12 * max(np.trace(H), 1e-300) * np.eye(N)
        K = np.block([[2 * H, E.T], [E, np.zeros((E.shape[0], E.shape[0]))]])
        sol = np.linalg.lstsq(K, np.concatenate([np.zeros(N), e]), rcond=None)[0]
        return sol[:N]

    def band_measure(self, t_f: float, c: np.ndarray, mode: tuple[float, float] | None) -> float:
        """RMS over the band of ``omega' t_f^2 |I(omega')| / dtheta`` (0 without a flexible mode)."""
        if mode is None:
            return 0.0
        P = residual_phasors(self.band_frequencies(mode[0]), mode[1], t_f, self.harmonics)
        return float(np.sqrt(np.mean(np.abs(P @ c) ** 2)))

    def torque_samples(self, plant: Plant, theta0: float, dtheta: float, t_f: float, c: np.ndarray,
                       s: np.ndarray) -> np.ndarray:
        """Inverse-dynamics torque of the motion at normalised times ``s`` (numpy)."""
        r, dr, ddr = basis(s, self.harmonics)
        th, thd, thdd = theta0 + dtheta * r @ c, dtheta / t_f * dr @ c, dtheta / t_f**2 * ddr @ c
        thddd = dtheta / t_f**3 * basis_jerk(s, self.harmonics) @ c
        return command_torque(plant, th, thd, thdd, thddd)

    def stage1(self, ctx: Any) -> tuple[float, np.ndarray]:
        """Shortest ``t_f`` (scan + bisection) whose band-optimal coefficients keep ``|u| <= Tm``."""
        mode = design_mode(ctx.plant)
        theta0, dtheta = ctx.move.start, ctx.move.end - ctx.move.start
        s = np.linspace(0.0, 1.0, _PEAK_SAMPLES + 1)
        t_rigid = ctx.rigid.move_time_s

        def excess(t_f: float) -> tuple[float, np.ndarray]:
            c = self.coefficients(t_f, mode, ctx.robust)
            return float(np.max(np.abs(self.torque_samples(ctx.plant, theta0, dtheta, t_f, c, s)))) - ctx.limit, c

        prev = t_rigid
        for t in t_rigid * np.arange(1.0, _MAX_STRETCH + 1e-9, _SCAN_STEP):
            ex, c = excess(t)
            if ex <= 0.0:
                lo, hi = prev, t
                for _ in range(40):
                    mid = 0.5 * (lo + hi)
                    if excess(mid)[0] <= 0.0:
                        hi = mid
                    else:
                        lo = mid
                return hi, excess(hi)[1]
            prev = t
        raise SolveError(f"ramped sinusoid: no move time up to {_MAX_STRETCH:g} x the rigid bound keeps |u| <= Tm "
                         f"with {self.harmonics} harmonics", "infeasible_guess")

    def _linear_design(self, ctx: Any) -> tuple[float, np.ndarray] | None:
        """``(t_f, c)`` of the same design on the linearised wire bonder (move-averaged inertia), or None.

        On the nonlinear plant the OCP converges far more reliably from this start than from stage 1.
        """
        lin = None if ctx.plant.is_lti else ctx.plant.linear_model(ctx.move.start, ctx.move.end)
        if lin is None:
            return None
        from ..ocp.context import make_context

        lctx = make_context(lin, ctx.move, robust=ctx.robust, solver=ctx.solver)
        try:
            res = self.design(lctx)
        except SolveError:
            return None
        finally:
            ctx.solve_log.extend(lctx.solve_log)
            ctx.build_time_s += lctx.build_time_s
        return res.command.duration_s, np.asarray(res.decision.coefficients, float)

    # ------------------------------------------------------------------------------
    def _nlp(self, ctx: Any, M: int) -> FrontEndNLP:
        """Decisions ``p = [t_f, theta0, dtheta, band_max, t_ref, a_1..a_N]``, ``c = a (t_f / t_ref)^2``.

        theta0, dtheta, band_max and t_ref are fixed by their bounds (parameters that keep one built
        solver for every move). The acceleration-scaled coefficients ``a`` make the inertia torque
        independent of ``t_f`` (as in a bang-bang arc), which IPOPT converges on far better than ``c``.
        """
        N = self.harmonics
        plant = ctx.plant
        mode = design_mode(plant)
        s = np.arange(M + 1) / M
        r, dr, ddr = (ca.DM(a) for a in basis(s, N))
        dddr = ca.DM(basis_jerk(s, N))

        def u_nodes(p: ca.SX) -> ca.SX:
            t_f, th0, dth, c = p[0], p[1], p[2], _coefficients_sx(p)
            th = th0 + dth * ca.mtimes(r, c)
            thd = dth / t_f * ca.mtimes(dr, c)
            thdd = dth / t_f**2 * ca.mtimes(ddr, c)
            thddd = dth / t_f**3 * ca.mtimes(dddr, c)
            return command_torque(plant, th, thd, thdd, thddd)

        def build(p: ca.SX, limit: ca.SX) -> Schedule:
            u = u_nodes(p)
            return Schedule(durations=p[0] / M, segment_group=[0] * M, u_start=u[:M], u_end=u[1:], hold="foh")

        def extra(p: ca.SX, limit: ca.SX) -> tuple[ca.SX, list[float], list[float]]:
            u = u_nodes(p) / limit
            g, lb, ub = [u], [-1.0] * (M + 1), [1.0] * (M + 1)
            if mode is not None:
                re, im = _phasor_sx(self.band_frequencies(mode[0]), mode[1], p[0], _coefficients_sx(p))
                msq = sum(a**2 + b**2 for a, b in zip(re, im)) / len(re)
                g.append(msq - p[3] ** 2)
                lb.append(-np.inf)
                ub.append(0.0)
            return ca.vertcat(*g), lb, ub

        key = f"ramped-sinusoid-{N}-{M}-{self.band}-{self.band_points}-{mode}"
        return FrontEndNLP(n_p=5 + N, build=build, structure_key=key, extra_constraints=extra)

    def design(self, ctx: Any) -> FrontEndResult:
        if ctx.move.terminal_velocity:
            raise ProblemError("move.terminal_velocity: the ramped-sinusoid front end designs rest-to-rest moves only")
        rest = (ctx.plant.rest_state(ctx.move.start), ctx.plant.rest_state(ctx.move.end))
        if not all(np.allclose(x, r, rtol=1e-9, atol=1e-12) for x, r in zip((ctx.x_start[0], ctx.x_end[0]), rest)):
            raise ProblemError("move.start_state/end_state: the ramped-sinusoid front end designs moves from rest "
                               "to rest (the states must be the plant's rest states at start and end)")
        M = self.intervals or ctx.transcription.intervals
        mode = design_mode(ctx.plant)
        fe = self._nlp(ctx, M)
        tr = ctx.transcription_for(fe, M, nodes_per_segment=1)
        theta0, dtheta = ctx.move.start, ctx.move.end - ctx.move.start
        t1, c1 = self.stage1(ctx)
        stage1_starts = ((t1, c1), (t1 * _RETRY_STRETCH, self.coefficients(t1 * _RETRY_STRETCH, mode, ctx.robust)))
        starts = list(stage1_starts)
        linear = self._linear_design(ctx)
        if linear is not None:  # nonlinear plant: start from the design on its linearisation
            starts.insert(0, linear)
        if ctx.seed is not None:
            starts.insert(0, ctx.seed)
        lti = all(p.is_lti for p in ctx.scenarios)
        b1 = self.band_measure(t1, c1, mode)
        # the floor keeps the grid's sampling error (a few 0.01 %) from making stage 1 infeasible
        floor = self.band_floor / 100.0 * peak_shape_acceleration(c1, self.harmonics)
        band_stage1 = max(b1 * (1.0 + self.band_slack), floor, 1e-12)
        for start in starts[:2]:
            t_guess, c0 = start
            # the bound is stage 1's unless a start needs more (the longer retry): one problem per move
            band_max = max(band_stage1, self.band_measure(t_guess, c0, mode) * (1.0 + 1e-9))
            u0 = self.torque_samples(ctx.plant, theta0, dtheta, t_guess, c0, np.arange(M + 1) / M)
            t_min, t_max = ctx.t_bounds
            fixed = np.array([theta0, dtheta, band_max, t_guess])
            cs = max(float(np.abs(c0).max()), 1.0)
            data = ctx.nlp_data(
                tr, (np.full(M, t_guess / M), u0[:M], u0[1:]), p0=np.concatenate([[t_guess], fixed, c0]),
                p_lb=np.concatenate([[t_min], fixed, np.full(self.harmonics, -np.inf)]),
                p_ub=np.concatenate([[t_max], fixed, np.full(self.harmonics, np.inf)]),
                p_scale=np.concatenate([[t_guess], np.maximum(np.abs(fixed), [1e-3 * abs(dtheta)] * 3 + [t_guess]),
                                        np.full(self.harmonics, cs)]), t_scale=t_guess)
            res = ctx.run(tr, data, f"ramped sinusoid ({self.harmonics} harmonics)")
            # a stage-1 start on LTI plants is feasible (its torque bounded, its residual zero on the design mode)
            feasible_start = lti and any(start is s1 for s1 in stage1_starts)
            status = res.return_status if not res.success else (
                "longer_than_start" if feasible_start and float(res.p[0]) > t_guess * (1.0 + _LONGER_THAN_START)
                else None)
            if status is None:
                break
            log.info("ramped sinusoid OCP failed (%s%s); retrying from a longer move", status,
                     f": {float(res.p[0]) * 1e3:.4f} ms from a {t_guess * 1e3:.4f} ms start" if res.success else "")
        if status is not None:  # starts[:2] holds two starts at least (stage 1 and its longer retry)
            raise SolveError(f"ramped-sinusoid OCP failed: {status}", status)
        t_f = float(res.p[0])
        c = res.p[5:] * (t_f / res.p[4]) ** 2
        d, ua, ub = tr.schedule_values(res.p, data.p_scale, ctx.limit)
        values = np.concatenate([ua, ub[-1:]])
        cmd = Command(np.linspace(0.0, t_f, M + 1), values, "foh", ctx.hold_after, ctx.hold_before,
                      label=f"ramped sinusoid N={self.harmonics} r={ctx.robust}")
        decision = RampedSinusoidDecision(
            move_time_s=t_f, coefficients=tuple(float(v) for v in c), coefficient_sum=float(np.sum(c)),
            harmonics=self.harmonics, intervals=M, band=self.band,
            band_measure=self.band_measure(t_f, c, mode), band_measure_stage1=b1,
            stage1={"move_time_s": t1, "coefficients": [float(v) for v in c1]},
            design_mode=tuple(mode) if mode else None,
        )
        return FrontEndResult("optimal", cmd, decision, res.node_times, res.x[0])
