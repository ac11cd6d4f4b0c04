"""Bang-bang front end (SPEC 5.4): time-optimal ``u = +-Tm`` with exact switch times.

Stage 1 solves the minimum-time OCP with a piecewise-constant input on a uniform grid of
``intervals`` steps and free ``t_f`` (the switch structure, quantised to the grid). Stage 2
refines the switching times: the command is a sequence of arcs ``u = s_j Tm`` whose
durations are the decisions, each integrated exactly (LTI) or by RK4 on
``nodes_per_segment`` shooting nodes (nonlinear), so the switch times are not grid-bound.
Arcs that shrink to zero are merged and the refinement repeated.

Optimality is checked with Pontryagin's switching function ``sigma(t) = B^T lambda(t)``,
with the costate ``lambda`` propagated from the NLP's continuity multipliers: the input must
equal ``Tm sign(sigma)`` and ``sigma`` must vanish at each switch (:func:`switching_function`).
"""

from __future__ import annotations

import dataclasses
import logging
from dataclasses import dataclass
from typing import Any

import casadi as ca
import numpy as np

from ...command import Command
from ...errors import ProblemError, SolveError
from ...ocp.transcription import FrontEndNLP, NLPResult, Schedule
from ...solution import Decision, decision_field
from ...validation import boolean, integer
from ..base import FrontEnd, FrontEndResult, option
from .switching import arcs_from_grid, insert_missing_arcs, merge_arcs, switching_function_check

log = logging.getLogger(__name__)

#: Arcs shorter than this fraction of the move are dropped after refinement.
ZERO_ARC = 1e-7
#: Rounds of refinement (zero-arc removal, arc insertion from the switching function).
MAX_REFINEMENTS = 8
#: Arcs shorter than this fraction of the move are pruned from a failing guess.
SLIVER = 1e-2
#: Grid refinement factor of the last fallback.
FINER_GRID = 1.37
#: Guess for stage 1: the rigid-body bound stretched by this factor.
GUESS_STRETCH = 1.1


@dataclass(frozen=True)
class BangBangOptions:
    intervals: int | None = option(None, "intervals of the stage-1 grid (default: the transcription's), 4..5000")
    refine: bool = option(True, "refine the switching times exactly (stage 2); false keeps the grid solution")
    lti_fast: bool | None = option(None, "LTI plants: structure LP + exact Newton, IPOPT only if its checks "
                                   "fail (default); false: always the IPOPT stages")

    def __post_init__(self) -> None:
        if self.intervals is not None:
            integer("front_end.intervals", self.intervals, 4, 5000)
        boolean("front_end.refine", self.refine)
        if self.lti_fast is not None:
            boolean("front_end.lti_fast", self.lti_fast)


@dataclass(frozen=True)
class BangBangDecision(Decision):
    """Arcs ``u = s_j Tm`` of durations ``d_j`` (refined), and/or the stage-1 grid; or, for a move with a
    drive rate, the ``samples`` of the sampled-data minimum time (:mod:`.sampled`)."""

    signs: tuple[int, ...] | None = decision_field("ints", optional=True, help="arc signs, +1/-1")
    durations_s: tuple[float, ...] | None = decision_field("floats", optional=True, help="arc durations, s")
    grid: dict | None = decision_field("table", optional=True, help="stage 1: intervals, move_time_s")
    u_grid: tuple[float, ...] | None = decision_field("floats", optional=True, help="stage-1 grid input")
    warm_from_move_time_s: float | None = decision_field("float", optional=True, help="Newton re-solve's seed")
    drive_rate_hz: float | None = decision_field("float", optional=True, help="the drive's sample rate, Hz")
    samples: tuple[float, ...] | None = decision_field("floats", optional=True, help="the N samples, input units")
    secondary_objective: str | None = decision_field("str", optional=True, help="how one of the minimal-N "
                                                     "commands was chosen")
    continuous: dict | None = decision_field("table", optional=True, help="the continuous optimum that seeded it")

    @property
    def has_arcs(self) -> bool:
        return bool(self.signs)

    def validate(self, command: Command) -> None:
        if self.samples is not None:
            self._validate_samples(command)
        if self.signs is None and self.durations_s is None:
            return
        signs, durs = np.asarray(self.signs or (), float), np.asarray(self.durations_s or (), float)
        if signs.size != durs.size or not np.all(np.isin(signs, (-1.0, 1.0))) or np.any(durs < 0):
            raise ProblemError(f"decision: expected as many signs (+1/-1) as arc durations (>= 0), "
                               f"got {signs.size} signs and {durs.size} durations")
        self.check_duration("durations_s", float(durs.sum()), command, "sum ")

    def _validate_samples(self, command: Command) -> None:
        """One sample per zero-order-hold piece, on the grid ``k / drive_rate_hz``."""
        u, rate = np.asarray(self.samples, float), self.drive_rate_hz
        if rate is None or not rate > 0:
            raise ProblemError(f"decision.drive_rate_hz: expected a rate > 0 with the samples, got {rate!r}")
        if command.hold != "zoh" or u.size != command.values.size or u.size < 1:
            raise ProblemError(f"decision.samples: {u.size} samples for a {command.hold} command of "
                               f"{command.values.size} pieces")
        if not np.allclose(command.knots_s, np.arange(u.size + 1) / rate, rtol=1e-12, atol=1e-15):
            raise ProblemError(f"command.knots_s: not the sample grid k / {rate:g} Hz")
        if not np.array_equal(u, command.values):
            raise ProblemError("decision.samples: differ from the command's values")

    def summary(self, command: Command) -> dict[str, Any]:
        return {"switch_times_s": [float(t) for t in command.switch_times()]}


class BangBang(FrontEnd):
    """Time-optimal bang-bang command with exact switch times (options: :class:`BangBangOptions`)."""

    name = "bang-bang"
    Options = BangBangOptions
    Decision = BangBangDecision
    samples_on_grid = True

    # ------------------------------------------------------------------------------
    def seed(self, ctx, warm) -> dict[str, Any] | None:
        """The previous arcs, if they run in this move's direction (then the structure is the same); with a
        drive rate, a previous sampled design's command (the search for N starts at its length)."""
        dec = warm.decision
        if ctx.move.drive_rate_hz is not None:
            if isinstance(dec, BangBangDecision) and dec.samples is not None:
                return {"sampled_command": warm.command, "drive_rate_hz": dec.drive_rate_hz,
                        "continuous": dec.continuous}
            return None
        if not (self.refine and isinstance(dec, BangBangDecision) and dec.has_arcs):
            return None
        if np.sign(dec.signs[0]) != np.sign(ctx.move.direction):
            return None
        return {"signs": list(dec.signs), "durations_s": np.asarray(dec.durations_s, float),
                "same_problem": warm.move == ctx.move and warm.plant_spec == ctx.plant.spec()}

    def design(self, ctx) -> FrontEndResult:
        if ctx.move.drive_rate_hz is not None:  # the time-optimal problem on the drive's sample grid
            from .sampled import design_on_grid

            def continuous() -> FrontEndResult:
                cctx = dataclasses.replace(ctx, move=ctx.move.replace(drive_rate_hz=None), seed=None)
                try:
                    return self.design(cctx)
                finally:  # the stages went into the shared log; the build time into the copy
                    ctx.build_time_s = cctx.build_time_s

            return design_on_grid(ctx, continuous, ctx.seed)
        if self.refine and self.lti_fast is not False and all(p.is_lti for p in ctx.scenarios):
            from .lti import design_lti  # LP structure + exact Newton; None: run the IPOPT stages below

            fast = design_lti(ctx, self.intervals or ctx.transcription.intervals)
            if fast is not None:
                return fast
        seed = ctx.seed
        if seed is not None:
            cold_solver = ctx.solver
            if seed["same_problem"]:  # the same problem: start from its optimum
                ctx.solver = warm_solver_options(cold_solver)
            try:
                res, signs, durations, tr = self._stage2(ctx, seed["signs"], seed["durations_s"])
                return self._arc_result(ctx, res, signs, durations, tr, None)
            except SolveError:
                log.info("warm start failed, solving cold")
            finally:
                ctx.solver = cold_solver
        N = self.intervals or ctx.transcription.intervals
        grid = self._stage1(ctx, N)
        if not self.refine:
            return self._grid_result(ctx, grid)
        for signs, durations in self._candidates(ctx, grid, N):
            try:
                res, signs, durations, tr = self._stage2(ctx, signs, durations)
                return self._arc_result(ctx, res, signs, durations, tr, grid)
            except SolveError:
                log.info("switching-time refinement failed from %d arcs", len(signs))
        return self._grid_result(ctx, grid)

    def resolve(self, solution, plant, move) -> FrontEndResult:
        """Newton steps on the switch times (:func:`~wb_ocp.front_ends.bang_bang.newton.newton_resolve`)."""
        from .newton import newton_resolve

        return newton_resolve(solution, plant, move)

    def _candidates(self, ctx, grid, N):
        """Arc structures to refine, most faithful first: the grid's arcs, the same without
        slivers (arcs under 1 % of the move, often grid artefacts), and a finer grid's arcs."""
        signs, durations = arcs_from_grid(grid["u"], grid["h"], ctx.limit)
        yield signs, durations
        keep = durations > SLIVER * durations.sum()
        if not keep.all():
            yield merge_arcs([s for s, k in zip(signs, keep) if k], durations[keep])
        finer = self._stage1(ctx, int(round(FINER_GRID * N)))
        yield arcs_from_grid(finer["u"], finer["h"], ctx.limit)

    # -- stage 1: uniform grid ---------------------------------------------------------
    def _stage1(self, ctx, N: int) -> dict[str, Any]:
        fe = FrontEndNLP(n_p=N + 1, build=lambda p, limit: Schedule(
            durations=p[0] / N, segment_group=[0] * N, u_start=p[1:], u_end=p[1:], hold="zoh"),
            structure_key=f"bang-bang-grid-{N}")
        tr = ctx.transcription_for(fe, N, nodes_per_segment=1)
        t_min, t_max = ctx.t_bounds
        tf0 = GUESS_STRETCH * ctx.t_guess
        tc = (np.arange(N) + 0.5) / N * tf0
        u0 = np.where(tc < ctx.rigid.switch_fraction * tf0, 1.0, -1.0) * ctx.move.direction * ctx.limit
        data = ctx.nlp_data(tr, (np.full(N, tf0 / N), u0, u0), p0=np.concatenate([[tf0], u0]),
                            p_lb=np.concatenate([[t_min], np.full(N, -ctx.limit)]),
                            p_ub=np.concatenate([[t_max], np.full(N, ctx.limit)]),
                            p_scale=np.concatenate([[tf0], np.full(N, ctx.limit)]), t_scale=tf0)
        res = ctx.run(tr, data, "bang-bang grid", "bang-bang grid stage failed")
        tf = float(res.p[0])
        return {"u": res.p[1:], "h": tf / N, "t_f": tf, "result": res, "N": N}

    # -- stage 2: switching-time refinement -----------------------------------------
    def _stage2(self, ctx, signs: list[int], durations: np.ndarray):
        """Refine arcs; repair the structure from zero-length arcs and the switching function.

        Keeps the shortest extremal found; stops when a repair no longer shortens the move.
        """
        lti = all(p.is_lti for p in ctx.scenarios)
        best = None
        for _ in range(MAX_REFINEMENTS):
            try:
                res, tr = self._solve_arcs(ctx, signs, durations)
            except SolveError:
                if best is None:
                    raise
                break
            d = res.p
            keep = d > ZERO_ARC * d.sum()
            if not keep.all():
                signs, durations = merge_arcs([s for s, k in zip(signs, keep) if k], d[keep])
                log.info("dropped %d zero-length arcs, refining again", int((~keep).sum()))
                continue
            if best is not None and d.sum() >= best[2].sum() * (1 - 1e-9):
                break
            best = (res, list(signs), d, tr)
            if not lti:
                break
            # Pontryagin: where sign(sigma) disagrees with u an arc of the other sign is missing
            new = insert_missing_arcs(ctx.scenarios, res, signs, d)
            if new is None:
                break
            signs, durations = new
            log.info("switching function asks for %d arcs, refining again", len(signs))
        if best is None:
            raise SolveError("bang-bang switching-time refinement found no arcs", "no_arcs")
        return best

    def _solve_arcs(self, ctx, signs: list[int], durations: np.ndarray):
        K = len(signs)
        sg = ca.DM(signs)
        fe = FrontEndNLP(n_p=K, build=lambda p, limit: Schedule(
            durations=p, segment_group=list(range(K)), u_start=sg * limit, u_end=sg * limit, hold="zoh"),
            structure_key=f"bang-bang-arcs-{''.join('+' if s > 0 else '-' for s in signs)}")
        tr = ctx.transcription_for(fe, K)
        t_max = ctx.t_bounds[1]
        d0 = np.maximum(np.asarray(durations, float), 1e-3 * durations.sum() / K)
        u = np.asarray(signs, float) * ctx.limit
        data = ctx.nlp_data(tr, (d0, u, u), p0=d0, p_lb=np.zeros(K), p_ub=np.full(K, t_max),
                            p_scale=np.full(K, d0.sum() / K), t_scale=d0.sum())
        res = ctx.run(tr, data, f"bang-bang arcs ({K})", "bang-bang switching-time refinement failed")
        return res, tr

    # -- results ---------------------------------------------------------------------
    def _arc_result(self, ctx, res: NLPResult, signs, durations, tr, grid) -> FrontEndResult:
        knots = np.concatenate([[0.0], np.cumsum(durations)])
        cmd = Command(knots, np.asarray(signs, float) * ctx.limit, "zoh", ctx.hold_after, ctx.hold_before,
                      label=f"bang-bang r={ctx.robust}")
        checks = {}
        if all(p.is_lti for p in ctx.scenarios):
            checks["switching_function"] = switching_function_check(ctx.scenarios, res, cmd, tr.m)
        decision = BangBangDecision(
            signs=tuple(int(s) for s in signs), durations_s=tuple(float(d) for d in durations),
            grid=None if grid is None else {"intervals": grid["N"], "move_time_s": grid["t_f"]})
        return FrontEndResult("optimal", cmd, decision, res.node_times, res.x[0], checks)

    def _grid_result(self, ctx, grid) -> FrontEndResult:
        res: NLPResult = grid["result"]
        N = grid["N"]
        knots = np.linspace(0.0, grid["t_f"], N + 1)
        cmd = Command(knots, grid["u"], "zoh", ctx.hold_after, ctx.hold_before, label=f"bang-bang grid r={ctx.robust}")
        decision = BangBangDecision(grid={"intervals": N, "move_time_s": grid["t_f"]},
                                    u_grid=tuple(float(v) for v in grid["u"]))
        return FrontEndResult("grid" if self.refine else "optimal", cmd, decision, res.node_times, res.x[0])


#: IPOPT options of a warm-started re-solve of the *same* problem: start from the given point instead of
#: pushing it into the interior with the default barrier parameter (0.1), which cost the nonlinear plant
#: ~28 iterations from its own optimum instead of 3. For a nearby move the old optimum is infeasible and
#: these options made IPOPT slower (59 instead of 8 iterations), so they are not used there
#: (benchmarks/bench_warm_start.py).
WARM_START_IPOPT = {"warm_start_init_point": "yes", "mu_init": 1e-6, "warm_start_bound_push": 1e-9,
                    "warm_start_mult_bound_push": 1e-9}


def warm_solver_options(solver):
    """``solver`` with :data:`WARM_START_IPOPT` added (IPOPT only; options the user set are kept)."""
    if solver.name != "ipopt":
        return solver
    given = {k.split(".", 1)[-1] for k in solver.options}
    extra = {k: v for k, v in WARM_START_IPOPT.items() if k not in given}
    return dataclasses.replace(solver, options={**solver.options, **extra}) if extra else solver


