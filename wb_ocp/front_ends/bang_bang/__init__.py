"""Bang-bang front end (thesis sections 6.2-6.4): time-optimal ``u = +-Tm`` with exact switch times.

Stage 1 solves the minimum-time OCP with a piecewise-constant input on a uniform grid of
``intervals`` steps and free ``t_f`` (the switch structure, quantised to the grid). Stage 2
refines the switching times: the command is a sequence of arcs ``u = s_j Tm`` whose
durations are the decisions, each integrated exactly (LTI) or by RK4 on
``nodes_per_segment`` shooting nodes (nonlinear), so the switch times are not grid-bound.
Arcs that shrink to zero are merged and the refinement repeated.

Optimality is checked with Pontryagin's switching function ``sigma(t) = B^T lambda(t)``,
with the costate ``lambda`` propagated from the NLP's continuity multipliers: the input must
equal ``Tm sign(sigma)`` and ``sigma`` must vanish at each switch (:func:`switching_function`).

Non-LTI plants (the nonlinear slider-crank; issue 11):

* stage 2 is solved by Newton on the KKT conditions of the same transcription's arcs
  (:mod:`.arc_newton`: the RK4 chain compiled, no IPOPT), IPOPT only if Newton fails;
* the switching function is ``(df/du)^T lambda`` through the transcription's RK4 steps
  (:func:`~.switching.nonlinear_switching_on_intervals`), checked on every result
  (``checks["switching_function"]``) and used to repair a wrong structure by inserting arcs;
* without robust copies the arcs are first seeded from the linear model at the move's averaged
  inertia (its design is the LTI path, milliseconds once built), accepted only if the refined arcs
  pass the switching-function check; otherwise, and with robust copies (whose linear-model extremal
  has other arcs), the grid stage finds the structure, with one RK4 step per interval
  (:data:`GRID_SUBSTEPS`: it only finds the structure; stage 2 is exact for the full transcription).
"""

from __future__ import annotations

import dataclasses
import logging
import time
from dataclasses import dataclass
from typing import Any

import casadi as ca
import numpy as np

from ...command import Command
from ...errors import ProblemError, SolveError
from ...ocp.transcription import FrontEndNLP, NLPResult, Schedule
from ...plants import from_spec
from ...solution import Decision, decision_field
from ...validation import boolean, integer
from ..base import FrontEnd, FrontEndResult, option
from .switching import (
    arcs_from_grid,
    insert_missing_arcs,
    merge_arcs,
    nonlinear_switching_on_intervals,
    switching_function_check,
)

log = logging.getLogger(__name__)

#: Arcs shorter than this fraction of the move are dropped after refinement.
ZERO_ARC = 1e-7
#: Rounds of refinement (zero-arc removal, arc insertion from the switching function).
MAX_REFINEMENTS = 8
#: Arcs shorter than this fraction of the move are pruned from a failing guess.
SLIVER = 1e-2
#: Grid refinement factor of the last fallback.
FINER_GRID = 1.37
#: RK4 steps per grid interval of stage 1 on non-LTI plants when the arcs are refined (it finds the structure).
GRID_SUBSTEPS = 1
#: Smallest share of arc-interior samples where sign(sigma) == sign(u) of a result reported "optimal"
#: (the IPOPT stages; the LTI fast path and the linear seed demand 1).
EXTREMAL_AGREEMENT = 0.99
#: Guess for stage 1: the rigid-body bound stretched by this factor.
GUESS_STRETCH = 1.1
#: Guess for stage 1 after a linear-model seed whose arcs failed the check: their command averaged on the grid,
#: its time stretched by this factor (measured: the lagged rise to reset at r = 2, 484 IPOPT iterations from the
#: rigid-body guess, 13 from this one, 14.6 -> 1.8 s; a random descent 26.9 -> 13.2 deg at r = 1, 47 -> 16; the
#: same answers to 1e-14).
SEED_GUESS_STRETCH = 1.02


@dataclass(frozen=True)
class BangBangOptions:
    intervals: int | None = option(None, "intervals of the stage-1 grid (default: the transcription's), 4..5000")
    refine: bool = option(True, "refine the switching times exactly (stage 2); false keeps the grid solution")
    lti_fast: bool | None = option(None, "LTI plants: structure LP + exact Newton, IPOPT only if its checks "
                                   "fail (default); false: always the IPOPT stages")
    linear_seed: bool = option(True, "non-LTI plants: seed the arcs from the linear model at the move's "
                               "averaged inertia, kept only if the switching function certifies them; false: "
                               "always the grid stage")
    max_samples: int | None = option(None, "drive-rate designs: search at most this many samples (e.g. a "
                                     "sample count known feasible); none feasible up to it is an "
                                     "InfeasibleMoveError (default: 4 times the search's start)")
    probe_factor: int | None = option(None, "drive-rate designs on non-LTI plants: the IPOPT iteration cap of "
                                      "a probe one sample shorter than a feasible N, in multiples of that N's "
                                      "iterations (default 2)")
    probe_from_seed: bool | None = option(None, "drive-rate designs on non-LTI plants: a probe that fails from "
                                          "the last feasible N's samples is tried again from the seed's command "
                                          "(default false)")
    min_peak: bool = option(True, "drive-rate designs on non-LTI plants: decide each N by the least peak of its "
                            "samples (sequential LP; with a vibration budget each amplitude circle as its "
                            "inscribed 64-gon) and smooth the minimal N by SQP; false: IPOPT's NLP per N (always "
                            "so with a budget summed over several modes)")

    def __post_init__(self) -> None:
        if self.intervals is not None:
            integer("front_end.intervals", self.intervals, 4, 5000)
        boolean("front_end.refine", self.refine)
        if self.lti_fast is not None:
            boolean("front_end.lti_fast", self.lti_fast)
        boolean("front_end.linear_seed", self.linear_seed)
        if self.max_samples is not None:
            integer("front_end.max_samples", self.max_samples, 1, 10**7)
        if self.probe_factor is not None:
            integer("front_end.probe_factor", self.probe_factor, 1, 50)
        if self.probe_from_seed is not None:
            boolean("front_end.probe_from_seed", self.probe_from_seed)
        boolean("front_end.min_peak", self.min_peak)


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
        """The previous arcs, if they run in this move's direction (then the structure is the same), their
        durations stretched to this move (:func:`~.newton.rescaled_durations`); with a drive rate, a previous
        sampled design's command (the search for N starts at its length)."""
        dec = warm.decision
        if ctx.move.drive_rate_hz is not None:
            if isinstance(dec, BangBangDecision) and dec.samples is not None:
                return {"sampled_command": warm.command, "drive_rate_hz": dec.drive_rate_hz,
                        "continuous": dec.continuous, "checks": warm.checks.get("drive_rate"),
                        "same_problem": warm.move == ctx.move and warm.plant_spec == ctx.plant.spec()
                        and list(warm.scenario_specs) == [p.spec() for p in ctx.scenarios]}
            return None
        if not (self.refine and isinstance(dec, BangBangDecision) and dec.has_arcs):
            return None
        if np.sign(dec.signs[0]) != np.sign(ctx.move.direction):
            return None
        from .newton import rescaled_durations

        return {"signs": list(dec.signs), "durations_s": rescaled_durations(dec.durations_s, ctx.plant, warm.move,
                                                                            ctx.move),
                "arc_hessian": (warm.checks.get("arc_newton") or {}).get("lagrangian_hessian"),
                "same_problem": warm.move == ctx.move and warm.plant_spec == ctx.plant.spec()
                        and list(warm.scenario_specs) == [p.spec() for p in ctx.scenarios]}

    def design(self, ctx) -> FrontEndResult:
        if ctx.move.drive_rate_hz is not None:  # the time-optimal problem on the drive's sample grid
            from .sampled import design_on_grid

            def continuous() -> FrontEndResult:
                cctx = dataclasses.replace(ctx, move=ctx.move.replace(drive_rate_hz=None), seed=None)
                try:
                    return self._design_continuous(cctx, as_seed=True)
                finally:  # the stages went into the shared log; the build time into the copy
                    ctx.build_time_s = cctx.build_time_s

            return design_on_grid(ctx, continuous, ctx.seed, self.opts)
        return self._design_continuous(ctx)

    def _design_continuous(self, ctx, as_seed: bool = False) -> FrontEndResult:
        """The continuous-time design (:meth:`design` without a drive rate). ``as_seed``: it only seeds the
        drive-rate search (:func:`~.sampled.design_on_grid`, whose own feasibility and ``N - 1`` probes decide
        the answer), so the linear-model seed's arcs are refined once, without the structure repairs of
        :meth:`_stage2`, and returned even when the switching-function check does not certify them (status
        ``"unverified"``) instead of running the grid stage after them; where Newton cannot refine them on
        this plant, the linear model's own arcs are the seed (``checks["source"]`` says so; the grid stage
        ran before and failed after 3000 IPOPT iterations on such moves: the lagged 1.39 -> 8.61 deg at
        robust order 2, 5 kHz, before the structure LP's log-T secant, lands so on 25 samples, certified, in
        0.9 s). Measured without the repairs on the 30
        nonlinear thesis designs at 10 kHz and the bond cycle at 20 kHz: the same N, certified, in every
        case; the repairs took 0.9 s of the bond cycle's rise to reset."""
        if self.refine and self.lti_fast is not False and all(p.is_lti for p in ctx.scenarios):
            from .lti import design_lti  # LP structure + exact Newton; None: run the IPOPT stages below

            fast = design_lti(ctx, self.intervals or ctx.transcription.intervals)
            if fast is not None:
                return fast
            if as_seed and (len(ctx.scenarios) > 1 or ctx.end_mode != "rest"):
                # scenarios or a budget only seed the drive-rate search, whose LPs over every scenario's end rows
                # decide N from either side: the nominal rest-to-rest optimum (the fast path) seeds it. The grid
                # stage's IPOPT took 562 iterations (2 s) on the ascent to clamp with omega +-3 % and failed
                # after 3000 with OpenBLAS's Sandybridge kernels
                nominal = design_lti(_nominal_rest(ctx), self.intervals or ctx.transcription.intervals)
                if nominal is not None:
                    nominal.checks["source"] = ("the nominal plant's rest-to-rest optimum (the scenarios and the "
                                                "budget are the drive-rate search's)")
                    return nominal
        seed = ctx.seed
        if seed is not None:
            cold_solver = ctx.solver
            if seed["same_problem"]:  # the same problem: start from its optimum
                ctx.solver = warm_solver_options(cold_solver)
            try:
                res, signs, durations, tr = self._stage2(ctx, seed["signs"], seed["durations_s"],
                                                         hessian0=seed.get("arc_hessian"))
                return self._arc_result(ctx, res, signs, durations, tr, None)
            except SolveError:
                log.info("warm start failed, solving cold")
            finally:
                ctx.solver = cold_solver
        rejected: dict[str, Any] = {}
        if self.linear_seed and not all(p.is_lti for p in ctx.scenarios):  # non-LTI: the linear model's arcs first
            seeded = self._linear_seeded(ctx, accept_unverified=as_seed, rejected=rejected)
            if seeded is not None:
                return seeded
        guess = rejected.get("command")  # the seeded arcs that failed the check start the grid stage
        N = self.intervals or ctx.transcription.intervals
        # non-LTI plants: the grid stage only finds the structure (stage 2 is exact for the full
        # transcription and checked by the switching function), so one RK4 step per interval does
        coarse = self.refine and not all(p.is_lti for p in ctx.scenarios) and ctx.transcription.substeps > GRID_SUBSTEPS
        grid = self._stage1(ctx, N, GRID_SUBSTEPS if coarse else None, guess)
        if not self.refine:
            return self._grid_result(ctx, grid)
        for signs, durations in self._candidates(ctx, grid, N, GRID_SUBSTEPS if coarse else None, guess):
            try:
                res, signs, durations, tr = self._stage2(ctx, signs, durations)
                return self._arc_result(ctx, res, signs, durations, tr, grid)
            except SolveError:
                log.info("switching-time refinement failed from %d arcs", len(signs))
        if coarse:  # the grid is the answer after all: on the full transcription
            grid = self._stage1(ctx, N, None, guess)
        return self._grid_result(ctx, grid)

    def resolve(self, solution, plant, move) -> FrontEndResult:
        """Newton steps on the switch times (:func:`~wb_ocp.front_ends.bang_bang.newton.newton_resolve`;
        non-LTI plants: :func:`resolve_nonlinear` first)."""
        from .newton import newton_resolve

        if not plant.is_lti:
            fast = resolve_nonlinear(solution, plant, move)
            if fast is not None:
                return fast
        return newton_resolve(solution, plant, move)

    def _candidates(self, ctx, grid, N, substeps=None, guess=None):
        """Arc structures to refine, most faithful first: the grid's arcs, the same without
        slivers (arcs under 1 % of the move, often grid artefacts), and a finer grid's arcs (from ``guess``,
        as :meth:`_stage1`)."""
        signs, durations = arcs_from_grid(grid["u"], grid["h"], ctx.limit)
        yield signs, durations
        keep = durations > SLIVER * durations.sum()
        if not keep.all():
            yield merge_arcs([s for s, k in zip(signs, keep) if k], durations[keep])
        finer = self._stage1(ctx, int(round(FINER_GRID * N)), substeps, guess)
        yield arcs_from_grid(finer["u"], finer["h"], ctx.limit)

    # -- stage 1: uniform grid ---------------------------------------------------------
    def _stage1(self, ctx, N: int, substeps: int | None = None, guess: Command | None = None) -> dict[str, Any]:
        """The grid stage on ``N`` intervals: from the rigid-body bang-bang guess, or from ``guess`` (a command:
        averaged on the grid, its time stretched by :data:`SEED_GUESS_STRETCH`)."""
        if substeps is not None and substeps != ctx.transcription.substeps:  # another RK4 grid, same log
            sub = dataclasses.replace(ctx, transcription=dataclasses.replace(ctx.transcription, substeps=substeps),
                                      build_time_s=0.0)
            try:
                return self._stage1(sub, N, None, guess)
            finally:
                ctx.build_time_s += sub.build_time_s
        fe = FrontEndNLP(n_p=N + 1, build=lambda p, limit: Schedule(
            durations=p[0] / N, segment_group=[0] * N, u_start=p[1:], u_end=p[1:], hold="zoh"),
            structure_key=f"bang-bang-grid-{N}")
        tr = ctx.transcription_for(fe, N, nodes_per_segment=1)
        t_min, t_max = ctx.t_bounds
        if guess is None:
            tf0 = GUESS_STRETCH * ctx.t_guess
            tc = (np.arange(N) + 0.5) / N * tf0
            u0 = np.where(tc < ctx.rigid.switch_fraction * tf0, 1.0, -1.0) * ctx.move.direction * ctx.limit
        else:
            from .sampled import averaged_samples

            tf0 = float(np.clip(SEED_GUESS_STRETCH * guess.duration_s, t_min, t_max))
            u0 = np.clip(averaged_samples(guess, N / tf0, N), -ctx.limit, ctx.limit)
        data = ctx.nlp_data(tr, (np.full(N, tf0 / N), u0, u0), p0=np.concatenate([[tf0], u0]),
                            p_lb=np.concatenate([[t_min], np.full(N, -ctx.limit)]),
                            p_ub=np.concatenate([[t_max], np.full(N, ctx.limit)]),
                            p_scale=np.concatenate([[tf0], np.full(N, ctx.limit)]), t_scale=tf0)
        res = ctx.run(tr, data, "bang-bang grid", "bang-bang grid stage failed")
        tf = float(res.p[0])
        return {"u": res.p[1:], "h": tf / N, "t_f": tf, "result": res, "N": N}

    # -- stage 2: switching-time refinement -----------------------------------------
    def _stage2(self, ctx, signs: list[int], durations: np.ndarray, ipopt: bool = True, repair: bool = True,
                hessian0: Any = None, outcome: dict | None = None):
        """Refine arcs; repair the structure from zero-length arcs and the switching function.

        Keeps the shortest extremal found; stops when a repair no longer shortens the move (then
        ``outcome["repair_exhausted"]`` is True, if ``outcome`` is given: the arcs the switching function asked
        for were refined and did not shorten the move, or shrank away, or it asked for none that could be placed:
        where it disagrees with u only beside a switch or below 1e-6 of its peak). ``ipopt``:
        on non-LTI plants the first refinement may fall back to IPOPT when Newton fails (false: a
        seed that Newton cannot refine is given up, as the linear-model seed is). ``repair`` false: the
        first refined arcs are the answer (zero-length arcs are still merged), the switching function
        asks for no further structure. ``hessian0``: the Lagrangian Hessian of these arcs from a warm start's
        solve, for the first Newton refinement (:func:`~.arc_newton.solve_arcs_newton`).
        """
        lti = all(p.is_lti for p in ctx.scenarios)
        best = None

        def back_to_best(merged: list[int]) -> bool:
            # arcs merged after a repair's arcs shrank away that are the best extremal's: refining them again returns
            # to it (the descent to second bond at r = 1 went 8 -> 10 -> 8 arcs, 4 Newton steps back to the same
            # point), so the repair is exhausted
            if best is None or list(merged) != best[1]:
                return False
            log.info("the arcs the switching function asked for shrank away: the best extremal's arcs kept")
            if outcome is not None:
                outcome["repair_exhausted"] = True
            return True

        for _ in range(MAX_REFINEMENTS):
            try:
                # non-LTI repairs by Newton only: IPOPT from an inserted arc took hundreds of iterations
                h0, hessian0 = hessian0, None  # for the first refinement only: a repair's arcs are other arcs
                res, tr = self._solve_arcs(ctx, signs, durations, ipopt=lti or (ipopt and best is None), hessian0=h0)
            except SolveError as exc:
                if getattr(exc, "durations", None) is not None:  # Newton: an arc shrinks to zero
                    d = exc.durations
                    keep = d > ZERO_ARC * d.sum()
                    if keep.sum() >= 1:
                        signs, durations = merge_arcs([s for s, k in zip(signs, keep) if k], d[keep])
                        if back_to_best(signs):
                            break
                        log.info("Newton dropped %d arcs, refining again", int((~keep).sum()))
                        continue
                if best is None:
                    raise
                break
            d = res.p
            keep = d > ZERO_ARC * d.sum()
            if not keep.all():
                signs, durations = merge_arcs([s for s, k in zip(signs, keep) if k], d[keep])
                if back_to_best(signs):
                    break
                log.info("dropped %d zero-length arcs, refining again", int((~keep).sum()))
                continue
            if best is not None and d.sum() >= best[2].sum() * (1 - 1e-9):
                if outcome is not None:
                    outcome["repair_exhausted"] = True
                break
            best = (res, list(signs), d, tr)
            if not repair:
                break
            if not lti and not newton_applies(ctx):
                break  # several scenarios or a budget: repairs would be IPOPT solves from poor guesses
            # Pontryagin: where sign(sigma) disagrees with u an arc of the other sign is missing
            sigma = None if lti else self._nonlinear_sigma(ctx, res, signs, tr)
            new = insert_missing_arcs(ctx.scenarios, res, signs, d, sigma=sigma)
            if new is None:  # an extremal, or disagreements too close to a switch or too small to place an arc in
                if outcome is not None:
                    outcome["repair_exhausted"] = True
                break
            signs, durations = new
            log.info("switching function asks for %d arcs, refining again", len(signs))
        if best is None:
            raise SolveError("bang-bang switching-time refinement found no arcs", "no_arcs")
        return best

    def _solve_arcs(self, ctx, signs: list[int], durations: np.ndarray, ipopt: bool = True, hessian0: Any = None):
        if newton_applies(ctx):  # non-LTI, one scenario, equality end: Newton on the KKT conditions first
            try:
                return self._solve_arcs_newton(ctx, signs, durations, hessian0)
            except SolveError as exc:
                if not ipopt:
                    raise
                log.info("arc Newton (%d arcs): %s; solving with %s", len(signs), exc, ctx.solver.name)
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
        else:
            checks["switching_function"] = switching_function_check(
                ctx.scenarios, res, cmd, tr.m, sigma=self._nonlinear_sigma(ctx, res, signs, tr))
        decision = BangBangDecision(
            signs=tuple(int(s) for s in signs), durations_s=tuple(float(d) for d in durations),
            grid=None if grid is None else {"intervals": grid["N"], "move_time_s": grid["t_f"]})
        # an NLP optimum of these arcs whose switching function disagrees with u inside the arcs is not an
        # extremal of the minimum-time problem (a two-mass plant with omega_n = 1e4 rad/s: 0.709, where an
        # LP on the grid proves a shorter move): not "optimal"
        ok = checks["switching_function"]["sign_agreement"] >= EXTREMAL_AGREEMENT
        if isinstance(tr, _NewtonArcs) and tr.hessian is not None:  # seeds a nearby move's refinement (seed())
            checks["arc_newton"] = {"lagrangian_hessian": tr.hessian.tolist()}
        return FrontEndResult("optimal" if ok else "unverified", cmd, decision, res.node_times, res.x[0], checks)

    # -- non-LTI plants: linear seed, Newton refinement, nonlinear switching function -------------
    def _linear_seeded(self, ctx, accept_unverified: bool = False,
                       rejected: dict | None = None) -> FrontEndResult | None:
        """Arcs seeded from the linear model at the move's averaged inertia (:meth:`Plant.linear_model`),
        refined on this plant and repaired by the nonlinear switching function; ``None`` (then the grid
        stage runs) when there is no linear model, its design fails, or the refined arcs do not pass
        the switching-function check (sign agreement 1: an extremal; or at least EXTREMAL_AGREEMENT once the
        repair found no shorter arcs) unless ``accept_unverified``. Refined arcs that fail the check go into
        ``rejected["command"]`` (the grid stage starts from them: :meth:`_stage1`)."""
        # Robust copies and the amplifier lag included (the linear model carries both): on the five thesis
        # moves at r = 0, 1, 2, with and without the lag, the seeded path ends on the grid path's extremal
        # (move times equal to 1e-12 relative) in 0.2-2.3 s instead of 0.7-91 s (and the lagged ascent to
        # clamp at r = 2, where the grid path fails); where the seed's extremal fails the check (2 of 30)
        # the grid stage runs as before (benchmarks/results/linear_seed.md).
        if (len(ctx.scenarios) > 1 or ctx.move.vibration_budget is not None or ctx.move.terminal_velocity
                or not newton_applies(ctx)):
            return None
        linear = ctx.plant.linear_model(ctx.move.start, ctx.move.end)
        if linear is None or not linear.is_lti:
            return None
        from ...ocp.context import make_context

        try:
            lctx = make_context(from_spec({**linear.spec(), "robust_order": 0}), ctx.move, robust=ctx.robust,
                                solver=ctx.solver)
        except ProblemError as exc:
            log.info("no linear-model seed (%s): grid stage", exc)
            return None
        try:
            lin = self._linear_design(lctx)
        except (SolveError, ProblemError) as exc:
            log.info("linear-model seed failed (%s): grid stage", exc)
            return None
        finally:
            ctx.build_time_s += lctx.build_time_s
            ctx.solve_log.append({"stage": "linear-model seed", "solver": ", ".join(dict.fromkeys(
                                      e.get("solver", ctx.solver.name) for e in lctx.solve_log)) or ctx.solver.name,
                                  "iterations": sum(e["iterations"] for e in lctx.solve_log),
                                  "solve_time_s": sum(e["solve_time_s"] for e in lctx.solve_log),
                                  "return_status": lctx.solve_log[-1]["return_status"] if lctx.solve_log else "none",
                                  "success": True})
        dec = lin.decision
        if not (isinstance(dec, BangBangDecision) and dec.has_arcs):
            return None
        outcome: dict[str, Any] = {}
        try:
            # Newton only: IPOPT from a seed Newton cannot refine took seconds and then failed the check
            res, signs, durations, tr = self._stage2(ctx, list(dec.signs), np.asarray(dec.durations_s, float),
                                                     ipopt=False, repair=not accept_unverified, outcome=outcome)
        except SolveError:
            if accept_unverified:  # a seed of the drive-rate search: the linear model's own arcs will do
                log.info("refinement from the linear-model seed failed: the linear model's arcs seed the search")
                return dataclasses.replace(lin, status="unverified", checks={
                    "source": "the linear model's arcs, not refined on this plant (Newton failed)"})
            log.info("refinement from the linear-model seed failed: grid stage")
            return None
        out = self._arc_result(ctx, res, signs, durations, tr, None)
        agreement = out.checks["switching_function"]["sign_agreement"]
        if agreement < 1.0 and not accept_unverified:
            if agreement >= EXTREMAL_AGREEMENT and outcome.get("repair_exhausted"):
                # the IPOPT stages' rule ("optimal" from EXTREMAL_AGREEMENT), once Pontryagin's repair has been
                # tried: the descent to second bond at r = 1 (0.998) took 0.6 s more in the grid stage to end on
                # the same arcs (benchmarks/results/linear_seed.md: move time +0.0, agreement 0.9978 either way)
                out.checks["structure_repair"] = ("the arcs the switching function asked for did not shorten the "
                                                  "move (or shrank away): the seeded extremal kept")
                log.info("linear-model seed: sign agreement %.4f, the repair found no shorter arcs: kept", agreement)
                return out
            log.info("linear-model seed ended on a non-extremal (sign agreement %.3f): grid stage from its arcs",
                     agreement)
            if rejected is not None:
                rejected["command"] = out.command
            return None
        return out

    def _linear_design(self, lctx) -> FrontEndResult:
        """The bang-bang design of the linear model (the LTI path of :meth:`design`)."""
        return self.design(lctx)

    def _solve_arcs_newton(self, ctx, signs: list[int], durations: np.ndarray, h0: Any = None):
        """Stage 2 by :func:`~.arc_newton.solve_arcs_newton` (the same transcription's optimum, no IPOPT;
        ``h0``: a first Lagrangian Hessian of these arcs, physical durations)."""
        from .arc_newton import solve_arcs_newton

        tr = ctx.transcription
        K = len(signs)
        d0 = np.maximum(np.asarray(durations, float), 1e-3 * durations.sum() / K)
        wall = time.perf_counter()
        try:
            res, sigma, hess = solve_arcs_newton(ctx.plant, signs, d0, ctx.x_start[0], ctx.x_end[0], ctx.limit,
                                                 tr.nodes_per_segment, tr.substeps,
                                                 position_range=ctx.plant.position_range(), hessian0=h0)
        except SolveError as exc:  # (an arc shrinking to zero, no convergence): its time is spent all the same
            ctx.solve_log.append({"stage": f"bang-bang arcs ({K}), Newton", "solver": "newton", "iterations": 0,
                                  "solve_time_s": time.perf_counter() - wall, "return_status": exc.status,
                                  "success": False, "seed_hessian": h0 is not None})
            raise
        ctx.solve_log.append({"stage": f"bang-bang arcs ({K}), Newton", "solver": "newton",
                              "iterations": res.iterations, "solve_time_s": res.solve_time_s,
                              "return_status": res.return_status, "success": True,
                              "seed_hessian": h0 is not None})
        return res, _NewtonArcs(tr.nodes_per_segment, tr.substeps, sigma, hess)

    def _nonlinear_sigma(self, ctx, res: NLPResult, signs, tr) -> tuple[np.ndarray, np.ndarray]:
        """The nonlinear switching function ``(t, sigma)`` of a refined arc result (IPOPT's or Newton's)."""
        if isinstance(tr, _NewtonArcs):
            return tr.sigma
        u = np.repeat(np.asarray(signs, float) * ctx.limit, tr.m)
        return nonlinear_switching_on_intervals(ctx.scenarios, res, u, tr.tr.substeps)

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


@dataclass(frozen=True)
class _NewtonArcs:
    """Stands in for the transcription of a Newton-refined arc result: its grid and switching function."""

    m: int
    substeps: int
    sigma: tuple[np.ndarray, np.ndarray]
    hessian: np.ndarray | None = None  # the KKT Lagrangian's (physical durations), when arcs outnumber states


def newton_applies(ctx) -> bool:
    """Stage 2 by Newton (:mod:`.arc_newton`): a non-LTI plant, one scenario, the end state an equality."""
    return (not all(p.is_lti for p in ctx.scenarios) and len(ctx.scenarios) == 1
            and ctx.move.vibration_budget is None and ctx.transcription.graph in ("map", "map-expand", "inline"))


def resolve_nonlinear(solution: Any, design: Any, move: Any) -> FrontEndResult | None:
    """A nearby move on a non-LTI plant by :func:`~.arc_newton.solve_arcs_newton` (the arcs' KKT conditions,
    compiled RK4 chain), switching-function check included; ``None`` when it does not apply or fails
    (then :func:`~.newton.newton_resolve` runs and reports why)."""
    import time

    from ...ocp.problem import boundary_states, end_input
    from .arc_newton import solve_arcs_newton

    wall = time.perf_counter()
    dec = solution.decision
    if (not isinstance(dec, BangBangDecision) or not dec.has_arcs or dec.samples is not None
            or move.drive_rate_hz is not None or len(solution.scenario_specs) > 1 or move.vibration_budget is not None
            or np.sign(dec.signs[0]) != np.sign(move.direction)):
        return None
    try:
        design.check_position(move.start, "move.start")
        design.check_position(move.end, "move.end")
    except ProblemError:
        return None
    tr = solution.problem.get("transcription", {})
    m, sub = int(tr.get("nodes_per_segment", 1)), int(tr.get("substeps", 4))
    signs = [int(v) for v in dec.signs]
    x0, xf = boundary_states(design, move)
    try:
        res, sigma, _ = solve_arcs_newton(design, signs, np.asarray(dec.durations_s, float), x0, xf,
                                          move.design_torque_limit, m, sub, position_range=design.position_range())
    except SolveError as exc:
        log.info("nonlinear re-solve by arc Newton failed (%s)", exc)
        return None
    d = res.p
    cmd = Command(np.concatenate([[0.0], np.cumsum(d)]), np.asarray(signs, float) * move.design_torque_limit, "zoh",
                  end_input(design, move), design.hold_input(move.start), label=f"bang-bang r={design.robust_order} "
                  "(newton)")
    check = switching_function_check([design], res, cmd, m, sigma=sigma)
    stats = {"iterations": res.iterations, "solve_time_s": time.perf_counter() - wall,
             "newton_time_s": res.solve_time_s, "return_status": "success", "solver": "newton",
             "stages": [{"stage": "newton switch times (KKT, nonlinear)", "iterations": res.iterations,
                         "solve_time_s": res.solve_time_s}]}
    decision = BangBangDecision(signs=tuple(signs), durations_s=tuple(float(v) for v in d),
                                warm_from_move_time_s=float(np.sum(dec.durations_s)))
    checks = {"newton": {"switching_function_checked": True}, "switching_function": check}
    return FrontEndResult("newton", cmd, decision, res.node_times, res.x[0], checks, stats)


def _nominal_rest(ctx: Any) -> Any:
    """``ctx`` with its nominal scenario only, from rest to rest (no budget): the design that seeds a scenario or
    budget design's drive-rate search."""
    return dataclasses.replace(ctx, scenarios=ctx.scenarios[:1], x_start=ctx.x_start[:1], x_end=ctx.x_end[:1],
                               move=ctx.move.replace(vibration_budget=None), scenario_scales=(), free_rigid_end=(),
                               implied_rigid_end=(), seed=None)
