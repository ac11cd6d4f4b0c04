"""S-curve front end (after Meckl & Arestides; README "How it works"): trapezoidal torque pulses with ramps.

The torque is applied and removed gradually instead of switched: every piece of the command is a
hold or a linear ramp, so it is a first-order hold (exact on LTI plants), and ``|u| <= Tm`` and
``|du/dt| <= torque_rate_limit`` hold everywhere when they hold at the knots. End at rest (or within
the vibration budget), robust copies and scenarios included, is enforced by the transcription.

Torque-rate limit: ``torque_rate_limit`` (N*m/s, the user's jerk spec) bounds every ramp,
``|u_end - u_start| <= torque_rate_limit * t_ramp`` (two constraint rows per ramp; the limit enters
as a fixed decision, so one built solver serves every limit). Without it a ramp is only bounded
below by ``_MIN_RAMP`` of the rigid-body move time (with a limit, by at most ``_MIN_RAMP_RATED`` of
a ramp over ``Tm`` at the limit).

Two pulse structures (option ``structure``):

``"bang-bang"`` (default): the pulses of the time-optimal bang-bang design of the same move (same
plant, robust order and scenarios: :class:`~wb_ocp.front_ends.bang_bang.BangBang` is called, not
changed). Each of its K arcs ``u = s_j Tm`` becomes a hold at the level ``s_j a_j``
(``0 <= a_j <= Tm``) and each switch a linear ramp; the first ramp leaves the torque held before
the move, the last reaches the one after. Decisions: K + 1 ramp times (one with ``ramps =
"shared"``), K holds and K levels. The start is the bang-bang's arcs with ramps as short as the rate
limit allows, centred on the switches (levels lowered where an arc is shorter than its ramps). The
bang-bang command is the limit of this family as the ramps shrink, so as ``torque_rate_limit``
grows the move time tends to the bang-bang time, and a time-optimal S-curve saturates (holds at
``Tm``) wherever the rate limit leaves room. This replaced the two-pulse structure as the default:
from ramps of one flexible period it stopped at local optima (issue 12 item 5: 6.72 ms at a
0.82 N*m peak on the robust ascent to clamp, bang-bang 4.116 ms), and two pulses have too few
degrees of freedom for a robust order 2 on the nonlinear plant (``benchmarks/bench_s_curve.py``).

``"two-pulse"``: the classic S-curve: an acceleration pulse (ramp up over ``t_r1``, hold ``+a1``
for ``h1``, ramp down over ``t_r2``), an optional coast (``t_c``), and a deceleration pulse (ramp to
``-a2`` over ``t_r3``, hold ``h2``, ramp back over ``t_r4``); signs follow the move direction.
Ramps: ``"shared"`` (one ``t_r`` for all four), ``"per-pulse"`` (one per pulse) or
``"independent"`` (four ramp times). Starts: the known result that a ramp lasting a whole number of
flexible periods cancels the mode (a trapezoid is a rectangle convolved with a box of the ramp's
length, and the box's spectrum vanishes at multiples of ``2 pi / t_r``): ramps of ``periods``
damped periods (and 1/2, 1/4, 2 times that) on the rigid-body bang-bang's pulses, lengthened to
the rate limit; the shortest move is kept. On the nonlinear plant the pulses start from and end at
the gravity hold torques of the start and end positions, and pass through their mean between them.

On plants with the amplifier lag the last ramp's end level is a free decision (both structures): a
lagged torque ramping up to the hold value from below cannot reach it exactly at ``t_f``, so the
command steps to the hold torque after the move (``checks["torque_rate"]["step_after_move_Nm"]``;
with a rate limit that step breaks it, and the status is then ``"unverified"``).

Status: ``"optimal"`` only when IPOPT converged (a failed solve is a :class:`SolveError`) and the
returned command's knots obey ``|u| <= Tm`` and ``|du/dt| <= torque_rate_limit`` to
``CHECK_RTOL`` (``checks["torque"]``, ``checks["torque_rate"]``); otherwise ``"unverified"``.
"""

from __future__ import annotations

import dataclasses
import logging
import math
from dataclasses import dataclass
from typing import Any

import casadi as ca
import numpy as np

from ..baselines.rigid_body import time_from_amplitude
from ..command import Command
from ..errors import ProblemError, SolveError
from ..ocp.transcription import FrontEndNLP, NLPResult, Schedule
from ..solution import Decision, decision_field
from ..validation import boolean, choice, finite, integer
from .base import FrontEnd, FrontEndResult, option
from .ramped_sinusoid import design_mode

log = logging.getLogger(__name__)

STRUCTURES = ("bang-bang", "two-pulse")
RAMPS = ("shared", "per-pulse", "independent")
#: Largest accepted torque-rate limit, N*m/s (a ramp of 2 Tm would last ~3 ns).
MAX_RATE = 1e12
#: Relative tolerance of the design's checks of |u| <= Tm and |du/dt| <= torque_rate_limit on its command
#: (IPOPT meets constraints to ~1e-8 relative).
CHECK_RTOL = 1e-6
#: Ramp-time lower bound as a fraction of the rigid-body move time (a zero ramp is a switch).
_MIN_RAMP = 1e-3
#: With a rate limit, the ramp-time lower bound is at most this fraction of a ramp over ``Tm`` at the limit (so
#: the ramps, and the gap to the bang-bang time, can shrink as the limit grows).
_MIN_RAMP_RATED = 1e-2
#: Ramps of the bang-bang start without a rate limit, in multiples of the lower bound.
_FREE_RAMP_GUESS = 2.0
#: Ramp guess without a flexible mode, as a fraction of the rigid-body move time.
_RAMP_NO_MODE = 0.1
#: Level reduction step while a pulse is shorter than its ramps (guess only).
_LEVEL_STEP = 0.9
#: Ramp lengths of the two-pulse starts, as fractions of the whole-period guess (the first is the known result).
_START_FRACTIONS = (1.0, 0.5, 0.25, 2.0)
#: Ramp group of each of the four ramps of the two-pulse structure, per ramp mode.
_RAMP_GROUPS = {"shared": [0, 0, 0, 0], "per-pulse": [0, 0, 1, 1], "independent": [0, 1, 2, 3]}


@dataclass(frozen=True)
class SCurveOptions:
    structure: str = option("bang-bang", "pulses: bang-bang (the time-optimal bang-bang's arcs, each switch a "
                                         "ramp) | two-pulse (the classic S-curve: one acceleration and one "
                                         "deceleration pulse)")
    torque_rate_limit: float | None = option(None, "largest torque rate |du/dt| of the command, N*m/s (the jerk "
                                                   "spec), in (0, 1e12]; none: ramps down to 1e-3 of the "
                                                   "rigid-body move time")
    ramps: str = option("independent", "ramp times: independent | shared | per-pulse (two-pulse only)")
    coast: bool = option(False, "two-pulse only: allow a zero-torque coast between the pulses")
    periods: int = option(1, "two-pulse only: ramp length of the first start, in whole flexible periods, 1..50")
    starts: int = option(3, "two-pulse only: starts (ramps of 1, 1/2, 1/4, 2 times the first; the shortest "
                            "move is kept), 1..4")

    def __post_init__(self) -> None:
        choice("front_end.structure", self.structure, STRUCTURES)
        if self.torque_rate_limit is not None:
            v = finite("front_end.torque_rate_limit", self.torque_rate_limit)
            if not 0.0 < v <= MAX_RATE:
                raise ProblemError(f"front_end.torque_rate_limit: must be in (0, {MAX_RATE:g}] N*m/s, got {v!r}")
        choice("front_end.ramps", self.ramps, RAMPS)
        boolean("front_end.coast", self.coast)
        integer("front_end.periods", self.periods, 1, 50)
        integer("front_end.starts", self.starts, 1, len(_START_FRACTIONS))
        if self.structure == "bang-bang":
            if self.ramps == "per-pulse":
                raise ProblemError('front_end.ramps: "per-pulse" needs structure = "two-pulse"; '
                                   'with structure = "bang-bang": independent | shared')
            if self.coast:
                raise ProblemError('front_end.coast: a coast needs structure = "two-pulse" '
                                   '(structure = "bang-bang" ramps the bang-bang\'s arcs, which never coast)')
            for key, default in (("periods", 1), ("starts", 3)):
                if getattr(self, key) != default:
                    raise ProblemError(f'front_end.{key}: only used with structure = "two-pulse" '
                                       f'(structure = "bang-bang" starts from the bang-bang design)')


@dataclass(frozen=True)
class SCurveDecision(Decision):
    """Ramp times, holds and levels of the trapezoidal pulses (and the two-pulse coast)."""

    ramps: str = decision_field("str", help="ramp mode")
    ramp_times_s: tuple[float, ...] = decision_field("floats", help="ramp times, s")
    hold_times_s: tuple[float, ...] = decision_field("floats", help="hold times of the pulses, s")
    levels_Nm: tuple[float, ...] = decision_field("floats", help="pulse levels (magnitudes)")
    end_level_Nm: float = decision_field("float", help="level the last ramp ends at")
    segment_durations_s: tuple[float, ...] = decision_field("floats", help="all segment durations, s")
    move_time_s: float = decision_field("float", help="move time, s")
    coast_s: float = decision_field("float", default=0.0, help="coast between the pulses, s")
    guess: dict = decision_field("table", default=None, help="the start that won")
    structure: str = decision_field("str", default="two-pulse", help="pulse structure (files without it: "
                                                                     "two-pulse)")
    signs: tuple[int, ...] | None = decision_field("ints", optional=True, help="pulse signs (structure "
                                                                              "bang-bang), +1/-1")
    torque_rate_limit_Nm_s: float | None = decision_field("float", optional=True, help="the rate limit designed "
                                                                                       "for, N*m/s")
    peak_torque_rate_Nm_s: float | None = decision_field("float", optional=True, help="largest |du/dt| of the "
                                                                                      "command, N*m/s")

    def validate(self, command: Command) -> None:
        choice("decision.ramps", self.ramps, RAMPS)
        choice("decision.structure", self.structure, STRUCTURES)
        if self.structure == "bang-bang":
            K = len(self.signs or ())
            if (K == 0 or not all(s in (-1, 1) for s in self.signs) or len(self.hold_times_s) != K
                    or len(self.levels_Nm) != K or len(self.ramp_times_s) not in (1, K + 1)):
                raise ProblemError(f"decision: expected K signs (+1/-1), K holds, K levels and 1 or K + 1 ramp "
                                   f"times, got {K}, {len(self.hold_times_s)}, {len(self.levels_Nm)}, "
                                   f"{len(self.ramp_times_s)}")
        self.check_duration("move_time_s", self.move_time_s, command)


class SCurve(FrontEnd):
    """Minimum-time trapezoidal (S-curve) torque pulses (options: :class:`SCurveOptions`)."""

    name = "s-curve"
    Options = SCurveOptions
    Decision = SCurveDecision

    def seed(self, ctx: Any, warm: Any) -> dict[str, Any] | None:
        """A previous S-curve of the same structure and ramp mode (two-pulse: a coast only if this one may
        coast; bang-bang: pulses in this move's direction)."""
        d = warm.decision
        if not isinstance(d, SCurveDecision) or d.structure != self.structure or d.ramps != self.ramps:
            return None
        if self.structure == "bang-bang":
            if not d.signs or np.sign(d.signs[0]) != np.sign(ctx.move.direction):
                return None
            return {"signs": list(d.signs), "ramps": np.asarray(d.ramp_times_s, float),
                    "holds": np.asarray(d.hold_times_s, float),
                    "levels": np.minimum(np.asarray(d.levels_Nm, float), ctx.limit), "from": "warm start"}
        if d.coast_s and not self.coast:
            return None
        return {"ramps": np.asarray(d.ramp_times_s, float), "h1": d.hold_times_s[0], "h2": d.hold_times_s[1],
                "a1": min(d.levels_Nm[0], ctx.limit), "a2": min(d.levels_Nm[1], ctx.limit), "t_c": d.coast_s}

    def design(self, ctx: Any) -> FrontEndResult:
        if ctx.move.terminal_velocity:
            raise ProblemError("move.terminal_velocity: the s-curve front end designs rest-to-rest moves only")
        if self.structure == "bang-bang":
            return self._design_pulses(ctx)
        return self._design_two_pulse(ctx)

    # -- checks and the command --------------------------------------------------------------
    def _result(self, ctx: Any, tr: Any, res: NLPResult, scale: np.ndarray, seg_groups: list[int],
                decision: dict[str, Any]) -> FrontEndResult:
        """The command of a solve, its checks and the status (see the module docstring)."""
        d, u0, u1 = tr.schedule_values(res.p, scale, ctx.limit)
        seg_d = d[seg_groups]
        keep = seg_d > 0.0
        knots = np.concatenate([[0.0], np.cumsum(seg_d[keep])])
        values = np.concatenate([u0[keep], u1[keep][-1:]])
        cmd = Command(knots, values, "foh", ctx.hold_after, ctx.hold_before,
                      label=f"s-curve r={ctx.robust}")
        checks = command_checks(cmd, ctx.limit, self.torque_rate_limit)
        checks["solver"] = {"return_status": res.return_status, "converged": bool(res.success)}
        ok = res.success and checks["torque"]["ok"] and checks["torque_rate"]["ok"]
        if not math.isfinite(checks["torque_rate"]["peak_Nm_s"]):  # a step (files hold finite numbers only)
            checks["torque_rate"]["peak_Nm_s"] = None
        dec = SCurveDecision(
            ramps=self.ramps, structure=self.structure, segment_durations_s=tuple(float(v) for v in seg_d),
            move_time_s=float(seg_d.sum()),
            torque_rate_limit_Nm_s=None if self.torque_rate_limit is None else float(self.torque_rate_limit),
            peak_torque_rate_Nm_s=checks["torque_rate"]["peak_Nm_s"], **decision)
        return FrontEndResult("optimal" if ok else "unverified", cmd, dec, res.node_times, res.x[0], checks)

    def min_ramp_s(self, ctx: Any) -> float:
        """Lower bound of every ramp time, s (see the module docstring)."""
        r = _MIN_RAMP * ctx.rigid.move_time_s
        rate = self.torque_rate_limit
        return r if rate is None else min(r, _MIN_RAMP_RATED * ctx.limit / float(rate))

    def _rate_rows(self, ramps: list[tuple[Any, Any]], rate: Any, limit: Any) -> tuple[Any, list, list]:
        """``|du| <= rate * t_ramp`` for every ``(du, t_ramp)``, as rows ``(+-du - rate t_ramp) / limit <= 0``."""
        rows = []
        for du, t in ramps:
            rows += [(du - rate * t) / limit, (-du - rate * t) / limit]
        return ca.vertcat(*rows), [-math.inf] * len(rows), [0.0] * len(rows)

    # -- structure "bang-bang": the bang-bang's arcs, ramped ---------------------------------
    def _bang_bang_arcs(self, ctx: Any) -> tuple[list[int], np.ndarray, float]:
        """Arcs ``(signs, durations)`` and move time of the bang-bang design of this move (same context)."""
        from .bang_bang import BangBang
        from .bang_bang.switching import arcs_from_grid

        bctx = dataclasses.replace(ctx, seed=None)
        try:
            res = BangBang().design(bctx)
        except SolveError as exc:
            raise SolveError(f"s-curve: the bang-bang design it starts from failed: {exc}", exc.status) from exc
        finally:  # the stages went into the shared log; the build time into the copy
            ctx.build_time_s = bctx.build_time_s
        dec = res.decision
        if dec.has_arcs:
            signs, durs = list(dec.signs), np.asarray(dec.durations_s, float)
        else:  # the refinement failed: the grid's arcs
            u = np.asarray(dec.u_grid, float)
            signs, durs = arcs_from_grid(u, dec.grid["move_time_s"] / u.size, ctx.limit)
        return signs, durs, float(durs.sum())

    def pulse_guess(self, ctx: Any, signs: list[int], durations: np.ndarray) -> dict[str, Any]:
        """Start of the bang-bang structure: the arcs ``(signs, durations)`` as holds at ``Tm``, each switch a
        ramp as short as the rate limit allows centred on it; a level is lowered while its arc is shorter
        than its ramps."""
        K = len(signs)
        s = np.asarray(signs, float)
        r_min = self.min_ramp_s(ctx)
        rate = self.torque_rate_limit
        levels = np.full(K, ctx.limit)
        for _ in range(200):
            knots_u = np.concatenate([[ctx.hold_before], s * levels, [ctx.hold_after]])
            if rate is None:
                ramps = np.full(K + 1, _FREE_RAMP_GUESS * r_min)
            else:
                ramps = np.maximum(np.abs(np.diff(knots_u)) / rate, _FREE_RAMP_GUESS * r_min)
            holds = durations - 0.5 * (ramps[:-1] + ramps[1:])
            short = holds < 0.0
            if not short.any():
                break
            levels[short] *= _LEVEL_STEP
        if self.ramps == "shared":
            ramps = ramps.max(keepdims=True)
        return {"signs": list(signs), "ramps": ramps, "holds": np.maximum(holds, 0.0), "levels": levels,
                "from": "bang-bang"}

    def _pulse_nlp(self, signs: list[int]) -> tuple[FrontEndNLP, list[int]]:
        """Decisions ``p = [u_before, u_after, ramps..., holds..., levels..., (rate)]`` (``u_before``, ``u_after``
        and the rate fixed); segments ``ramp_0, hold_1, ramp_1, ..., hold_K, ramp_K``."""
        K = len(signs)
        shared = self.ramps == "shared"
        R = 1 if shared else K + 1
        i_r, i_h, i_a = 2, 2 + R, 2 + R + K
        rated = self.torque_rate_limit is not None
        n_p = 2 + R + 2 * K + (1 if rated else 0)
        sg = [float(v) for v in signs]

        def ramp(i: int) -> int:
            return 0 if shared else i

        seg_groups: list[int] = []
        for j in range(K):
            seg_groups += [ramp(j), R + j]
        seg_groups.append(ramp(K))

        def knot_values(p: ca.SX) -> list[Any]:
            return [p[0]] + [sg[j] * p[i_a + j] for j in range(K)] + [p[1]]

        def build(p: ca.SX, limit: ca.SX) -> Schedule:
            ku = knot_values(p)
            starts, ends = [], []
            for j in range(K):
                starts += [ku[j], ku[j + 1]]
                ends += [ku[j + 1], ku[j + 1]]
            starts.append(ku[K])
            ends.append(ku[K + 1])
            durs = [p[i_r + k] for k in range(R)] + [p[i_h + j] for j in range(K)]
            return Schedule(durations=ca.vertcat(*durs), segment_group=seg_groups, u_start=ca.vertcat(*starts),
                            u_end=ca.vertcat(*ends), hold="foh")

        def rate_rows(p: ca.SX, limit: ca.SX) -> tuple[Any, list, list]:
            ku = knot_values(p)
            return self._rate_rows([(ku[i + 1] - ku[i], p[i_r + ramp(i)]) for i in range(K + 1)], p[n_p - 1], limit)

        key = (f"s-curve-pulses-{''.join('+' if v > 0 else '-' for v in signs)}-{self.ramps}-"
               f"{'rate' if rated else 'free'}")
        return FrontEndNLP(n_p=n_p, build=build, structure_key=key,
                           extra_constraints=rate_rows if rated else None), seg_groups

    def _solve_pulses(self, ctx: Any, g: dict[str, Any]) -> tuple[Any, NLPResult, np.ndarray, list[int], float]:
        """One OCP solve of the bang-bang structure from the start ``g``."""
        signs = g["signs"]
        K = len(signs)
        fe, seg_groups = self._pulse_nlp(signs)
        R = 1 if self.ramps == "shared" else K + 1
        from .bang_bang import warm_solver_options

        cold = ctx.solver
        ctx.solver = warm_solver_options(cold)  # near the bang-bang optimum: stay there (a small barrier)
        try:
            tr = ctx.transcription_for(fe, len(seg_groups))
        finally:
            ctx.solver = cold
        t_max = ctx.t_bounds[1]
        Tm = ctx.limit
        rate = self.torque_rate_limit
        r_min = self.min_ramp_s(ctx)
        ramps = np.clip(np.asarray(g["ramps"], float)[:R], r_min, t_max)
        holds = np.clip(np.asarray(g["holds"], float), 0.0, t_max)
        levels = np.clip(np.asarray(g["levels"], float), 0.0, Tm)
        tf0 = float(ramps[[0] * (K + 1)].sum() if R == 1 else ramps.sum()) + float(holds.sum())
        fixed = [ctx.hold_before, ctx.hold_after]
        extra = [] if rate is None else [float(rate)]
        p0 = np.concatenate([fixed, ramps, holds, levels, extra])
        lb = np.concatenate([fixed, np.full(R, r_min), np.zeros(K), np.zeros(K), extra])
        ub = np.concatenate([fixed, np.full(R, t_max), np.full(K, t_max), np.full(K, Tm), extra])
        if ctx.plant.input_lag_s > 0.0:  # see the module docstring
            lb[1], ub[1] = -Tm, Tm
        t_scale = tf0 / len(seg_groups)
        scale = np.concatenate([[Tm, Tm], np.full(R + K, t_scale), np.full(K, Tm), extra])
        d0, ua, ub_ = tr.schedule_values(p0, scale, Tm)
        data = ctx.nlp_data(tr, (d0[seg_groups], ua, ub_), p0=p0, p_lb=lb, p_ub=ub, p_scale=scale, t_scale=tf0)
        res = ctx.run(tr, data, f"s-curve pulses ({K} from {g['from']})", "s-curve OCP failed")
        return tr, res, scale, seg_groups, tf0

    def _design_pulses(self, ctx: Any) -> FrontEndResult:
        signs, durations, t_bb = self._bang_bang_arcs(ctx)
        starts = [self.pulse_guess(ctx, signs, durations)]
        if ctx.seed is not None and "signs" in ctx.seed:
            starts.append(ctx.seed)
        best = None
        for g in starts:
            try:
                tr, res, scale, seg_groups, tf0 = self._solve_pulses(ctx, g)
            except SolveError as exc:
                log.info("s-curve start from %s failed: %s", g["from"], exc)
                continue
            t_f = float(tr.schedule_values(res.p, scale, ctx.limit)[0][seg_groups].sum())
            if best is None or t_f < best[0]:
                best = (t_f, tr, res, scale, seg_groups, g, tf0)
        if best is None:
            raise SolveError("s-curve OCP failed from every start", "failed")
        _, tr, res, scale, seg_groups, g, tf0 = best
        K = len(g["signs"])
        R = 1 if self.ramps == "shared" else K + 1
        p = res.p
        return self._result(ctx, tr, res, scale, seg_groups, {
            "signs": tuple(int(v) for v in g["signs"]), "ramp_times_s": tuple(float(v) for v in p[2:2 + R]),
            "hold_times_s": tuple(float(v) for v in p[2 + R:2 + R + K]),
            "levels_Nm": tuple(float(v) for v in p[2 + R + K:2 + R + 2 * K]), "end_level_Nm": float(p[1]),
            "guess": {"from": g["from"], "move_time_s": tf0, "bang_bang_move_time_s": t_bb,
                      "ramp_times_s": [float(v) for v in g["ramps"]]}})

    # -- structure "two-pulse": the classic S-curve ----------------------------------------------
    def _nlp(self, direction: float, mode: str) -> tuple[FrontEndNLP, int, list[int]]:
        """Decisions ``p = [u_before, u_mid, u_after, ramps..., h1, h2, a1, a2, (t_c), (rate)]`` (the first three
        and the rate fixed)."""
        groups = _RAMP_GROUPS[mode]
        R = max(groups) + 1
        d = float(direction)
        i_h1, i_h2, i_a1, i_a2, i_c = 3 + R, 4 + R, 5 + R, 6 + R, 7 + R
        rated = self.torque_rate_limit is not None
        n_p = 7 + R + (1 if self.coast else 0) + (1 if rated else 0)
        # duration groups: ramps 0..R-1, then h1, h2, (t_c)
        seg_groups = [groups[0], R, groups[1]] + ([R + 2] if self.coast else []) + [groups[2], R + 1, groups[3]]

        def knots(p: ca.SX) -> tuple[Any, Any, Any, Any, Any]:
            return p[0], d * p[i_a1], p[1], -d * p[i_a2], p[2]

        def build(p: ca.SX, limit: ca.SX) -> Schedule:
            ub4, up, um, dn, ua4 = knots(p)
            durs = [p[3 + j] for j in range(R)] + [p[i_h1], p[i_h2]] + ([p[i_c]] if self.coast else [])
            starts = [ub4, up, up] + ([um] if self.coast else []) + [um, dn, dn]
            ends = [up, up, um] + ([um] if self.coast else []) + [dn, dn, ua4]
            return Schedule(durations=ca.vertcat(*durs), segment_group=seg_groups, u_start=ca.vertcat(*starts),
                            u_end=ca.vertcat(*ends), hold="foh")

        def rate_rows(p: ca.SX, limit: ca.SX) -> tuple[Any, list, list]:
            ub4, up, um, dn, ua4 = knots(p)
            pairs = [(up - ub4, p[3 + groups[0]]), (um - up, p[3 + groups[1]]), (dn - um, p[3 + groups[2]]),
                     (ua4 - dn, p[3 + groups[3]])]
            return self._rate_rows(pairs, p[n_p - 1], limit)

        key = (f"s-curve-{mode}-{'coast' if self.coast else 'nocoast'}-{'+' if d > 0 else '-'}-"
               f"{'rate' if rated else 'free'}")
        return (FrontEndNLP(n_p=n_p, build=build, structure_key=key, extra_constraints=rate_rows if rated else None),
                len(seg_groups), seg_groups)

    def guess(self, ctx: Any, R: int, fraction: float = 1.0) -> dict[str, Any]:
        """Two-pulse start: ramps of ``fraction * periods`` flexible periods (at least a level over the rate
        limit) on the rigid-body bang-bang's pulses.

        ``fraction = 1`` is the known cancelling ramp; the other starts guard against local minima.
        """
        rb = ctx.plant.rigid_body()
        rigid = ctx.rigid
        fm = design_mode(ctx.plant)
        if fm is not None:
            w, z = fm
            t_r0 = fraction * self.periods * 2.0 * math.pi / (w * math.sqrt(1.0 - z * z))
        else:
            t_r0 = fraction * _RAMP_NO_MODE * rigid.move_time_s
        rate = self.torque_rate_limit
        level = ctx.limit
        bb = rigid
        for _ in range(200):
            t_r = t_r0 if rate is None else max(t_r0, level / rate)
            t_s = bb.switch_time_s
            if min(t_s, bb.move_time_s - t_s) >= t_r:
                break
            level *= _LEVEL_STEP
            bb = time_from_amplitude(ctx.move.amplitude, level, rb.inertia, rb.damping)
        t_s = bb.switch_time_s
        h1, h2 = max(t_s - t_r, 0.0), max(bb.move_time_s - t_s - t_r, 0.0)
        return {"ramps": np.full(R, t_r), "h1": h1, "h2": h2, "a1": level, "a2": level, "t_c": 0.0}

    def _design_two_pulse(self, ctx: Any) -> FrontEndResult:
        mode = self.ramps
        R = max(_RAMP_GROUPS[mode]) + 1
        fe, S, seg_groups = self._nlp(ctx.move.direction, mode)
        tr = ctx.transcription_for(fe, S)
        best = None
        guesses = [self.guess(ctx, R, frac) for frac in _START_FRACTIONS[: self.starts]]
        if ctx.seed is not None and "h1" in ctx.seed:
            guesses = guesses[:1] + [ctx.seed] + guesses[1:]
        for g in guesses:
            try:
                res, scale, tf0 = self._solve(ctx, tr, g, R, seg_groups)
            except SolveError as exc:
                log.info("s-curve start failed: %s", exc)
                continue
            t_f = float(tr.schedule_values(res.p, scale, ctx.limit)[0][seg_groups].sum())
            if best is None or t_f < best[0]:
                best = (t_f, res, scale, g, tf0)
        if best is None:
            raise SolveError("s-curve OCP failed from every start", "failed")
        _, res, scale, g, tf0 = best
        p = res.p
        return self._result(ctx, tr, res, scale, seg_groups, {
            "ramp_times_s": tuple(float(v) for v in p[3:3 + R]),
            "hold_times_s": (float(p[3 + R]), float(p[4 + R])), "levels_Nm": (float(p[5 + R]), float(p[6 + R])),
            "end_level_Nm": float(p[2]), "coast_s": float(p[7 + R]) if self.coast else 0.0,
            "guess": {"ramp_times_s": [float(v) for v in g["ramps"]], "periods": self.periods, "move_time_s": tf0}})

    def _solve(self, ctx: Any, tr: Any, g: dict[str, Any], R: int, seg_groups: list[int]):
        """One two-pulse OCP solve from the guess ``g``; returns ``(result, p_scale, guess move time)``."""
        hb, ha = ctx.hold_before, ctx.hold_after
        fixed = np.array([hb, 0.5 * (hb + ha), ha])
        t_min, t_max = ctx.t_bounds
        rate = self.torque_rate_limit
        extra = [] if rate is None else [float(rate)]
        tf0 = float(g["ramps"].sum() * (4 // R) + g["h1"] + g["h2"])
        p0 = np.concatenate([fixed, g["ramps"], [g["h1"], g["h2"], g["a1"], g["a2"]], [g["t_c"]] if self.coast else [],
                             extra])
        lb = np.concatenate([fixed, np.full(R, self.min_ramp_s(ctx)), [0.0, 0.0, 0.0, 0.0],
                             [0.0] if self.coast else [], extra])
        ub = np.concatenate([fixed, np.full(R, t_max), [t_max, t_max, ctx.limit, ctx.limit],
                             [t_max] if self.coast else [], extra])
        if ctx.plant.input_lag_s > 0.0:  # see the module docstring
            lb[2], ub[2] = -ctx.limit, ctx.limit
        t_scale = tf0 / 4.0
        scale = np.concatenate([np.full(3, ctx.limit), np.full(R, t_scale), [t_scale, t_scale, ctx.limit, ctx.limit],
                                [t_scale] if self.coast else [], extra])
        d0, ua, ub_ = tr.schedule_values(p0, scale, ctx.limit)
        data = ctx.nlp_data(tr, (d0[seg_groups], ua, ub_), p0=p0, p_lb=lb, p_ub=ub, p_scale=scale, t_scale=tf0)
        res = ctx.run(tr, data, f"s-curve ({self.ramps} ramps)", "s-curve OCP failed")
        return res, scale, tf0


def command_checks(cmd: Command, torque_limit: float, rate_limit: float | None,
                   rtol: float = CHECK_RTOL) -> dict[str, Any]:
    """``|u| <= torque_limit`` and ``|du/dt| <= rate_limit`` on a command's knots (exact for piecewise-linear
    commands; a step, as in a zero-order hold, is an infinite rate), and the step to ``hold_after`` at its end.

    Returns
    -------
    dict
        ``{"torque": {"peak_Nm", "limit_Nm", "ok"}, "torque_rate": {"peak_Nm_s", "limit_Nm_s",
        "step_after_move_Nm", "ok"}}``
    """
    k, v = np.asarray(cmd.knots_s, float), np.asarray(cmd.values, float)
    scale = max(abs(torque_limit), 1e-300)
    peak = float(np.max(np.abs(v)))
    step = abs(float(cmd.hold_after) - float(v[-1]))
    if cmd.hold == "zoh":  # steps: an infinite rate wherever the value changes
        jumps = np.abs(np.diff(np.concatenate([[cmd.hold_before], v])))
        peak_rate = math.inf if np.any(jumps > rtol * scale) else 0.0
    else:
        dt, dv = np.diff(k), np.diff(v)
        pos = dt > 0.0
        peak_rate = float(np.max(np.abs(dv[pos]) / dt[pos])) if pos.any() else 0.0
        if abs(float(v[0]) - float(cmd.hold_before)) > rtol * scale:
            peak_rate = math.inf
    rate_ok = rate_limit is None or (peak_rate <= rate_limit * (1.0 + rtol) and step <= rtol * scale)
    return {"torque": {"peak_Nm": peak, "limit_Nm": float(torque_limit), "ok": bool(peak <= torque_limit * (1 + rtol))},
            "torque_rate": {"peak_Nm_s": peak_rate, "limit_Nm_s": rate_limit, "step_after_move_Nm": step,
                            "ok": bool(rate_ok)}}
