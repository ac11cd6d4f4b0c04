"""S-curve front end (SPEC 5.4, after Meckl & Arestides): trapezoidal torque pulses with ramps.

The torque is applied and removed gradually instead of switched: an acceleration pulse (ramp up
over ``t_r1``, hold ``+a1`` for ``h1``, ramp down over ``t_r2``), an optional coast (``t_c``), and a
deceleration pulse (ramp to ``-a2`` over ``t_r3``, hold ``h2``, ramp back over ``t_r4``); signs follow
the move direction. Ramp times, holds, levels and coast are the decisions of the minimum-time OCP;
every piece is linear in time, so the command is a first-order hold (exact on LTI plants) and
``|u| <= Tm`` holds everywhere when the levels are bounded by ``Tm``. End at rest (or within the
vibration budget), robust copies included, is enforced by the transcription.

Ramps: ``"shared"`` (one ``t_r`` for all four, the classic S-curve), ``"per-pulse"`` (one per pulse)
or ``"independent"`` (default: four ramp times; one shared ramp has too few degrees of freedom to
place a multiple zero for a robust design, and on the thesis moves it also gives longer moves,
e.g. 6.09 ms against 5.14 ms on the ascent to clamp even with the robust copy added).

Initial guess: the known result that a ramp lasting a whole number of flexible periods cancels the
mode (a trapezoid is a rectangle convolved with a box of the ramp's length, and the box's spectrum
vanishes at multiples of ``2 pi / t_r``): ramps of one damped period ``2 pi / omega_d`` on the
rigid-body bang-bang's pulses (the level lowered if a pulse is shorter than a ramp).

Levels and holds on the nonlinear plant: the pulses start from and end at the gravity hold torques
of the start and end positions (fixed decisions), and pass through their mean between the pulses.
On plants with the amplifier lag the last ramp's end level is a free decision instead: a lagged
torque ramping up to the hold value from below cannot reach it exactly at ``t_f``, so a rest end
would be infeasible.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass
from typing import Any

import casadi as ca
import numpy as np

from ..baselines.rigid_body import time_from_amplitude
from ..command import Command
from ..errors import ProblemError, SolveError
from ..ocp.transcription import FrontEndNLP, Schedule
from ..solution import Decision, decision_field
from ..validation import boolean, choice, integer
from .base import FrontEnd, FrontEndResult, option
from .ramped_sinusoid import design_mode

log = logging.getLogger(__name__)

RAMPS = ("shared", "per-pulse", "independent")
#: Ramp-time lower bound as a fraction of the rigid-body move time (a zero ramp is a switch).
_MIN_RAMP = 1e-3
#: Ramp guess without a flexible mode, as a fraction of the rigid-body move time.
_RAMP_NO_MODE = 0.1
#: Level reduction step while a pulse is shorter than its ramps (guess only).
_LEVEL_STEP = 0.9
#: Ramp group of each of the four ramps, per ramp mode.
#: Ramp lengths of the starts, as fractions of the whole-period guess (the first is the known result).
_START_FRACTIONS = (1.0, 0.5, 0.25, 2.0)
_RAMP_GROUPS = {"shared": [0, 0, 0, 0], "per-pulse": [0, 0, 1, 1], "independent": [0, 1, 2, 3]}


@dataclass(frozen=True)
class SCurveOptions:
    ramps: str = option("independent", "ramp times: shared | per-pulse | independent")
    coast: bool = option(False, "allow a zero-torque coast between the pulses")
    periods: int = option(1, "ramp length of the initial guess, in whole flexible periods, 1..50")
    starts: int = option(3, "starts (ramps of 1, 1/2, 1/4, 2 times the guess; the shortest move is kept), 1..4")

    def __post_init__(self) -> None:
        choice("front_end.ramps", self.ramps, RAMPS)
        boolean("front_end.coast", self.coast)
        integer("front_end.periods", self.periods, 1, 50)
        integer("front_end.starts", self.starts, 1, len(_START_FRACTIONS))


@dataclass(frozen=True)
class SCurveDecision(Decision):
    """Ramp times, holds and levels of the two trapezoidal pulses (and the coast)."""

    ramps: str = decision_field("str", help="ramp mode")
    ramp_times_s: tuple[float, ...] = decision_field("floats", help="ramp times, s")
    hold_times_s: tuple[float, ...] = decision_field("floats", help="hold times of the two pulses, s")
    levels_Nm: tuple[float, ...] = decision_field("floats", help="pulse levels")
    end_level_Nm: float = decision_field("float", help="level the last ramp ends at")
    segment_durations_s: tuple[float, ...] = decision_field("floats", help="all segment durations, s")
    move_time_s: float = decision_field("float", help="move time, s")
    coast_s: float = decision_field("float", default=0.0, help="coast between the pulses, s")
    guess: dict = decision_field("table", default=None, help="the start that won")

    def validate(self, command: Command) -> None:
        choice("decision.ramps", self.ramps, RAMPS)
        self.check_duration("move_time_s", self.move_time_s, command)


class SCurve(FrontEnd):
    """Minimum-time trapezoidal (S-curve) torque pulses (options: :class:`SCurveOptions`)."""

    name = "s-curve"
    Options = SCurveOptions
    Decision = SCurveDecision

    def seed(self, ctx: Any, warm: Any) -> dict[str, Any] | None:
        """A previous S-curve of the same ramp mode (and a coast only if this one may coast)."""
        d = warm.decision
        if not isinstance(d, SCurveDecision) or d.ramps != self.ramps or (d.coast_s and not self.coast):
            return None
        return {"ramps": np.asarray(d.ramp_times_s, float), "h1": d.hold_times_s[0], "h2": d.hold_times_s[1],
                "a1": min(d.levels_Nm[0], ctx.limit), "a2": min(d.levels_Nm[1], ctx.limit), "t_c": d.coast_s}

    # ------------------------------------------------------------------------------
    def _nlp(self, direction: float, mode: str) -> tuple[FrontEndNLP, int, list[int]]:
        """Decisions ``p = [u_before, u_mid, u_after, ramps..., h1, h2, a1, a2, (t_c)]`` (first three fixed)."""
        groups = _RAMP_GROUPS[mode]
        R = max(groups) + 1
        d = float(direction)
        i_h1, i_h2, i_a1, i_a2, i_c = 3 + R, 4 + R, 5 + R, 6 + R, 7 + R
        n_p = 7 + R + (1 if self.coast else 0)
        # duration groups: ramps 0..R-1, then h1, h2, (t_c)
        seg_groups = [groups[0], R, groups[1]] + ([R + 2] if self.coast else []) + [groups[2], R + 1, groups[3]]

        def build(p: ca.SX, limit: ca.SX) -> Schedule:
            ub4, um, ua4 = p[0], p[1], p[2]
            up, dn = d * p[i_a1], -d * p[i_a2]
            durs = [p[3 + j] for j in range(R)] + [p[i_h1], p[i_h2]] + ([p[i_c]] if self.coast else [])
            starts = [ub4, up, up] + ([um] if self.coast else []) + [um, dn, dn]
            ends = [up, up, um] + ([um] if self.coast else []) + [dn, dn, ua4]
            return Schedule(durations=ca.vertcat(*durs), segment_group=seg_groups, u_start=ca.vertcat(*starts),
                            u_end=ca.vertcat(*ends), hold="foh")

        key = f"s-curve-{mode}-{'coast' if self.coast else 'nocoast'}-{'+' if d > 0 else '-'}"
        return FrontEndNLP(n_p=n_p, build=build, structure_key=key), len(seg_groups), seg_groups

    def guess(self, ctx: Any, R: int, fraction: float = 1.0) -> dict[str, Any]:
        """Initial guess: ramps of ``fraction * periods`` flexible periods on the rigid-body bang-bang's pulses.

        ``fraction = 1`` is the known cancelling ramp; the other starts guard against local minima.
        """
        rb = ctx.plant.rigid_body()
        rigid = ctx.rigid
        fm = design_mode(ctx.plant)
        if fm is not None:
            w, z = fm
            t_r = fraction * self.periods * 2.0 * math.pi / (w * math.sqrt(1.0 - z * z))
        else:
            t_r = fraction * _RAMP_NO_MODE * rigid.move_time_s
        level = ctx.limit
        bb = rigid
        for _ in range(200):
            t_s = bb.switch_time_s
            if min(t_s, bb.move_time_s - t_s) >= t_r:
                break
            level *= _LEVEL_STEP
            bb = time_from_amplitude(ctx.move.amplitude, level, rb.inertia, rb.damping)
        t_s = bb.switch_time_s
        h1, h2 = max(t_s - t_r, 0.0), max(bb.move_time_s - t_s - t_r, 0.0)
        return {"ramps": np.full(R, t_r), "h1": h1, "h2": h2, "a1": level, "a2": level, "t_c": 0.0}

    def design(self, ctx: Any) -> FrontEndResult:
        if ctx.move.terminal_velocity:
            raise ProblemError("move.terminal_velocity: the s-curve front end designs rest-to-rest moves only")
        mode = self.ramps
        R = max(_RAMP_GROUPS[mode]) + 1
        fe, S, seg_groups = self._nlp(ctx.move.direction, mode)
        tr = ctx.transcription_for(fe, S)
        best = None
        guesses = [self.guess(ctx, R, frac) for frac in _START_FRACTIONS[: self.starts]]
        if ctx.seed is not None:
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
        d, u0, u1 = tr.schedule_values(res.p, scale, ctx.limit)
        seg_d = d[seg_groups]
        keep = seg_d > 0.0
        knots = np.concatenate([[0.0], np.cumsum(seg_d[keep])])
        values = np.concatenate([u0[keep], u1[keep][-1:]])
        cmd = Command(knots, values, "foh", ctx.hold_after, ctx.hold_before, label=f"s-curve r={ctx.robust}")
        p = res.p
        decision = SCurveDecision(
            ramps=mode, ramp_times_s=tuple(float(v) for v in p[3:3 + R]),
            hold_times_s=(float(p[3 + R]), float(p[4 + R])), levels_Nm=(float(p[5 + R]), float(p[6 + R])),
            end_level_Nm=float(p[2]), coast_s=float(p[7 + R]) if self.coast else 0.0,
            segment_durations_s=tuple(float(v) for v in seg_d), move_time_s=float(seg_d.sum()),
            guess={"ramp_times_s": [float(v) for v in g["ramps"]], "periods": self.periods, "move_time_s": tf0},
        )
        return FrontEndResult("optimal", cmd, decision, res.node_times, res.x[0])

    def _solve(self, ctx: Any, tr: Any, g: dict[str, Any], R: int, seg_groups: list[int]):
        """One OCP solve from the guess ``g``; returns ``(result, p_scale, guess move time)``."""
        hb, ha = ctx.hold_before, ctx.hold_after
        fixed = np.array([hb, 0.5 * (hb + ha), ha])
        t_min, t_max = ctx.t_bounds
        tf0 = float(g["ramps"].sum() * (4 // R) + g["h1"] + g["h2"])
        p0 = np.concatenate([fixed, g["ramps"], [g["h1"], g["h2"], g["a1"], g["a2"]], [g["t_c"]] if self.coast else []])
        lb = np.concatenate([fixed, np.full(R, _MIN_RAMP * ctx.rigid.move_time_s), [0.0, 0.0, 0.0, 0.0],
                             [0.0] if self.coast else []])
        ub = np.concatenate([fixed, np.full(R, t_max), [t_max, t_max, ctx.limit, ctx.limit],
                             [t_max] if self.coast else []])
        if ctx.plant.input_lag_s > 0.0:
            # a lagged torque that ramps up to the hold value from below never reaches it at t_f:
            # the last ramp's end level is then free (the command steps to the hold torque after t_f)
            lb[2], ub[2] = -ctx.limit, ctx.limit
        t_scale = tf0 / 4.0
        scale = np.concatenate([np.full(3, ctx.limit), np.full(R, t_scale), [t_scale, t_scale, ctx.limit, ctx.limit],
                                [t_scale] if self.coast else []])
        d0, ua, ub_ = tr.schedule_values(p0, scale, ctx.limit)
        data = ctx.nlp_data(tr, (d0[seg_groups], ua, ub_), p0=p0, p_lb=lb, p_ub=ub, p_scale=scale, t_scale=tf0)
        res = ctx.run(tr, data, f"s-curve ({self.ramps} ramps)", "s-curve OCP failed")
        return res, scale, tf0
