"""Sampled-data minimum time: the shortest command the drive can play (README "From a design to a drive").

A drive plays a torque table with a zero-order hold at its sample period ``Ts = 1 / drive_rate_hz``.
The design here is made on that grid: ``u`` is constant on ``[k Ts, (k+1) Ts)``, ``t_f = N Ts``, and
``N`` is the smallest number of samples for which the sampled command, run through the plant's
exact discretisation, lands at rest (every scenario, the robust copies, the vibration budget, the
terminal velocity and, if the design plant has it, the amplifier lag).

LTI plants (:class:`~wb_ocp.plants.lti.LTIPlant`: the linear wire bonder with or without the lag,
generic LTI, the two-mass example). With ``(Phi, Gamma)`` of
:meth:`~wb_ocp.plants.lti.LTIPlant.exact_step`, the end state is affine in the samples, so each ``N`` is
an LP: minimise the largest scaled end-condition violation ``t`` with ``|u_k| <= limit``; ``N`` is
feasible when ``t`` is zero (below :data:`LP_FEASIBLE`). Rows are divided by a per-state scale
(the largest excursion of each state along the seed), since the states differ by orders of
magnitude (1 um of tip deflection is ~17 m/s^2). Exact rest is an equality per state; a vibration
budget keeps the non-oscillatory part of the end error at zero and bounds each flexible mode's
tip-acceleration amplitude by a regular :data:`POLYGON_SIDES`-gon inscribed in its circle (the
circle of :class:`~wb_ocp.ocp.constraints.EndWithinBudget`, so the LP is conservative), the
amplitudes summed within the budget. Solver: HiGHS through ``scipy.optimize.linprog(method="highs")``.
Feasibility in ``N`` is monotone (a feasible command with one more sample of the start hold in
front stays feasible) and every sampled command is a continuous one, so ``N >= ceil(t_f* / Ts)``
of the continuous optimum: the search starts there, goes down while feasible and up while not, and
ends with ``N`` feasible and ``N - 1`` infeasible -- a certain minimum, the LP being convex.

Among the commands with the minimal ``N`` the smoothest is chosen: least ``sum (u_k - u_(k-1))^2``
including the steps from the hold input before and to the hold input after the move (strictly
convex in ``u``, so the answer is unique), a QP solved by DAQP (CasADi ``conic``, in the
CasADi wheel; a dual active-set method; HiGHS's QP solver as the fallback). The QP's equality
residual at solver tolerances is then polished away: the saturated samples are fixed at
``+-limit`` and the free samples corrected by the least-norm solution of the exact end conditions
(``numpy.linalg.lstsq``). The end state is checked in physical units (position error, the
tip-acceleration amplitude the end error leaves) and the command is re-simulated with scipy
(:func:`wb_ocp.analysis.evaluate`).

Non-LTI plants (the nonlinear slider crank, with or without the lag): each ``N`` on the fixed grid,
through the plant's RK4 step (``plant.discretize("zoh", substeps, Ts)``), rest at both ends (the hold
torque after the move keeps the plant there), the crank's operating range, ``|u| <= limit``.
Each ``N`` is decided by the least peak of its samples, by sequential LP (:func:`.sequential.min_peak`):
feasible when it is within the limit, infeasible when a converged min-peak point is above it; the minimal
``N``'s samples then get the secondary objective by Gauss-Newton SQP (:func:`.sequential.smoothest`). With rest
at the end (the bond cycle) the end rows are the end state; with a vibration budget (the box cycle's scenario
designs) each scenario's amplitude circle is its inscribed 64-gon (:data:`.sequential.BUDGET_POLYGON`: at most
0.12 % of the budget given away; the box cycle in 9.4 s instead of 216 s by IPOPT per N, the same samples as
fd39f95, one move a sample longer than 7e6a4e2's: ``benchmarks/results/box_cycle.md``). Where those do not
apply (a budget summed over several modes) or do not converge, an NLP per ``N`` (IPOPT): decisions the samples
and the node states of every scenario,
continuity by ``Function.map`` over the samples, the same secondary objective; ``N`` then counts as
infeasible when IPOPT finds no feasible point (reports infeasibility, or has not converged within
:data:`NLP_PROBE_MIN_ITER` or :data:`NLP_PROBE_FACTOR` times the iterations of the last feasible ``N``,
whichever is more). Either way ``N`` goes down from the seed while feasible, and the minimum is
**local** (a nonlinear problem: a min-peak KKT point above the limit, or IPOPT's report, is no proof).
The result is re-simulated with scipy on the nominal design plant. The NLP is built by
:mod:`.sampled_nlp` (per-step dense Jacobian and Hessian blocks, optionally compiled and kept on disk;
:func:`_nlp_solve_opti` is the same NLP in CasADi ``Opti``, the reference it is tested against).
Warm-started from a certified sampled solution of the *same* problem (same move, plant, scenarios
and rate: ``wb-ocp cycle --warm-start DIR`` on the cycle's own files) the search keeps that ``N``'s
samples if they still meet the NLP's constraints (else IPOPT re-solves from them with warm-start
options) and takes the ``N - 1`` probe over from the file's record (``"carried": true`` in ``tries``)
instead of re-running it.
"""

from __future__ import annotations

import logging
import math
import time
from dataclasses import dataclass, field
from typing import Any

import casadi as ca
import numpy as np
from scipy.optimize import linprog

from ...command import Command
from ...errors import InfeasibleMoveError, ProblemError, SolveError
from ...numeric import Buffered
from ...ocp.constraints import EndWithinBudget, inscribed_polygon, modal_rows, real_tip_rows
from ...parallel import native_solver
from ..base import FrontEndResult

log = logging.getLogger(__name__)

#: Fewest samples a move may have (fewer: the drive rate is too low for the move).
MIN_SAMPLES = 3
#: Scaled end-condition violation of the LP counted as zero (rows are O(1) after scaling).
LP_FEASIBLE = 1e-7
#: HiGHS primal/dual feasibility tolerances.
HIGHS_TOL = 1e-10
#: Sides of the polygon inscribed in each mode's amplitude circle (budget mode).
POLYGON_SIDES = 16
#: A sample within this fraction of the limit counts as saturated when polishing.
SATURATED = 1e-7
#: Largest scaled end-condition residual after polishing.
POLISH_TOL = 1e-9
#: Rest mode: largest tip-acceleration amplitude (m/s^2, as a fraction of the move's vibration limit)
#: the polished end state may leave.
REST_TIP_FRACTION = 1e-5
#: Search window: give up beyond this many samples above the start of the search.
MAX_EXTRA_FACTOR = 4.0
#: RK4 substeps per sample on non-LTI plants (step <= NLP_STEP_S).
NLP_STEP_S = 25e-6
NLP_MIN_SUBSTEPS = 2
#: IPOPT iteration cap of a first solve, and of a probe one sample shorter than a feasible N: at least
#: NLP_PROBE_MIN_ITER and NLP_PROBE_FACTOR times the iterations the feasible N took. Feasible solves from
#: the seed take 15-20 iterations on the bond-cycle moves; proving infeasibility took IPOPT 60-90
#: (measured 6-12 s per probe at 20 kHz, robust order 2), so a probe that has not converged by then
#: counts as "no feasible point found" (the minimum is local either way).
NLP_MAX_ITER = 500
NLP_PROBE_MIN_ITER = 30
NLP_PROBE_FACTOR = 2
#: IPOPT return statuses counted as "this N is feasible".
NLP_SUCCESS = ("Solve_Succeeded", "Solved_To_Acceptable_Level")
#: Largest scaled constraint violation at which a same-problem warm start's own samples are kept without
#: IPOPT (:func:`_nlp_solve`). Not IPOPT's 1e-10: IPOPT relaxes the sample bounds by 1e-8 and the result is
#: clipped back to the limit, so a cold design's own samples end ~1e-8 off (measured 1.1e-8 on the bond
#: cycle; an IPOPT re-solve, clipped, ends as far off); stricter than IPOPT's own ``constr_viol_tol`` (1e-4).
WARM_ACCEPT_TOL = 1e-7

#: QP solvers of the secondary objective (CasADi ``conic`` plugins in the CasADi wheel), tried in order:
#: DAQP (dual active set, exact on these small dense QPs, silent), then HiGHS's QP solver.
QP_SOLVERS = (("daqp", {}), ("highs", {"highs": {"output_flag": False}}))
SECONDARY_OBJECTIVE = "least sum of squared sample steps (u_k - u_(k-1))^2, hold inputs before and after included"


@dataclass
class SampledDesign:
    """Result of the search: the minimal ``samples`` and its command values (input units)."""

    samples: int
    u: np.ndarray
    node_states: np.ndarray
    tries: list[dict[str, Any]] = field(default_factory=list)
    certified: bool = False
    checks: dict[str, Any] = field(default_factory=dict)
    method: str = ""


# ---------------------------------------------------------------------------------------
# entry point


def design_on_grid(ctx: Any, continuous: Any, seed: dict[str, Any] | None, options: Any = None) -> FrontEndResult:
    """Sampled-data minimum-time design of ``ctx.move`` at ``ctx.move.drive_rate_hz``.

    ``continuous()`` designs the continuous optimum (the bang-bang front end's own design), which seeds
    the search, unless ``seed`` is a sampled solution's (:meth:`BangBang.seed`): then its command
    seeds it at its sample count. ``options``: the front end's
    :class:`~wb_ocp.front_ends.bang_bang.BangBangOptions` (None: the defaults); of them ``max_samples``
    bounds the search (:func:`search_limit`; a start above it is lowered to it), ``probe_factor`` and
    ``probe_from_seed`` set the non-LTI probes below a feasible ``N``, ``min_peak`` (false) turns the
    min-peak LP off (:func:`_search_nlp`).

    Returns
    -------
    FrontEndResult
        ``command``: zero-order hold with knots ``arange(N + 1) / rate``; ``decision``: a
        :class:`BangBangDecision` with ``drive_rate_hz``, ``samples``, ``secondary_objective`` and
        ``continuous``; ``checks["drive_rate"]``: the N search and the end-state checks. ``status`` is
        ``"optimal"`` when the minimum is certified (the orchestrator then re-simulates it,
        :func:`wb_ocp.design.solve`), else ``"unverified"``.
    """
    from . import BangBangDecision

    rate = float(ctx.move.drive_rate_hz)
    carried: dict[int, dict[str, Any]] = {}
    if seed is not None and seed.get("sampled_command") is not None:
        seed_cmd = seed["sampled_command"]
        ws_rate = seed["drive_rate_hz"]
        n0 = round(seed_cmd.duration_s * rate) if ws_rate == rate else math.ceil(seed_cmd.duration_s * rate - 1e-9)
        cont = dict(seed.get("continuous") or {})
        seed_from = "warm start (sampled solution)"
        if ws_rate == rate and seed.get("same_problem"):
            carried = _carried_probes(seed.get("checks"), n0)
            seed_from = "warm start (sampled solution of the same problem)"
    else:
        first = continuous()
        seed_cmd = first.command
        n0 = math.ceil(seed_cmd.duration_s * rate * (1 - 1e-12))
        cont = {"move_time_s": seed_cmd.duration_s, "status": first.status,
                "switch_times_s": [float(t) for t in seed_cmd.switch_times()],
                **({"source": first.checks["source"]} if "source" in (first.checks or {}) else {})}
        seed_from = "continuous optimum"
    if n0 < MIN_SAMPLES:
        raise ProblemError(
            f"move.drive_rate_hz: {rate:g} Hz gives the move only {n0} samples (at least {MIN_SAMPLES} needed; "
            f"the continuous move takes {seed_cmd.duration_s * 1e3:.4g} ms): raise the drive rate")
    limit_n = search_limit(n0, getattr(options, "max_samples", None))
    n0 = min(n0, limit_n)
    lti = all(p.is_lti for p in ctx.scenarios)
    t0 = time.perf_counter()
    res = _search_lti(ctx, rate, n0, seed_cmd, limit_n) if lti else \
        _search_nlp(ctx, rate, n0, seed_cmd, carried, limit_n, getattr(options, "probe_factor", None),
                    bool(getattr(options, "probe_from_seed", None)),
                    None if getattr(options, "min_peak", True) else False)
    N = res.samples
    if N < MIN_SAMPLES:
        raise ProblemError(f"move.drive_rate_hz: {rate:g} Hz gives the move only {N} samples "
                           f"(at least {MIN_SAMPLES} needed): raise the drive rate")
    cmd = Command(np.arange(N + 1) / rate, res.u, "zoh", ctx.hold_after, ctx.hold_before,
                  label=f"sampled {rate:g} Hz r={ctx.robust}", meta={"drive_rate_hz": rate, "samples": N})
    decision = BangBangDecision(drive_rate_hz=rate, samples=tuple(float(v) for v in res.u),
                                secondary_objective=SECONDARY_OBJECTIVE, continuous=cont)
    checks = {"drive_rate": {
        "method": res.method, "seed": seed_from, "start_samples": n0, "samples": N, "move_time_s": N / rate,
        "max_samples": limit_n,
        "certified": res.certified, "search_time_s": time.perf_counter() - t0, "tries": res.tries, **res.checks,
    }}
    return FrontEndResult("optimal" if res.certified else "unverified", cmd, decision, np.arange(N + 1) / rate,
                          res.node_states, checks)


def averaged_samples(cmd: Command, rate: float, n: int) -> np.ndarray:
    """``cmd`` stretched to ``n`` samples of ``1 / rate`` and averaged over each sample (its impulse)."""
    sub = 16
    T = n / rate
    s = (np.arange(n * sub) + 0.5) / (n * sub)
    return cmd.torque(s * cmd.duration_s).reshape(n, sub).mean(axis=1) if T > 0 else np.zeros(n)


def _record(ctx: Any, tries: list[dict[str, Any]], entry: dict[str, Any]) -> None:
    tries.append(entry)
    lp = all(p.is_lti for p in ctx.scenarios)  # the LTI search solves LPs (HiGHS), the other one an NLP
    ctx.solve_log.append({"stage": f"sampled N={entry['samples']}", "iterations": entry.get("iterations", 0),
                          **({"solver": "highs"} if lp else {}),
                          "solve_time_s": entry["solve_time_s"], "success": entry["feasible"],
                          "return_status": "feasible" if entry["feasible"] else "infeasible"})
    log.info("sampled N=%d: %s (%.3f s)", entry["samples"], "feasible" if entry["feasible"] else "infeasible",
             entry["solve_time_s"])


def search_limit(n0: int, max_samples: int | None = None) -> int:
    """Most samples the search for ``N`` tries from a start at ``n0``: ``max_samples`` if given (a known
    feasible count: above it the design is of no use), else ``MAX_EXTRA_FACTOR * n0 + 10``."""
    return int(max_samples) if max_samples is not None else int(MAX_EXTRA_FACTOR * n0) + 10


def _search(n0: int, feasible: Any, limit_n: int) -> int:
    """Smallest ``N`` with ``feasible(N)``, from ``n0`` down while feasible or up while not, never above
    ``limit_n`` (none feasible up to it: :class:`InfeasibleMoveError`); a start above it starts there."""
    n0 = min(n0, limit_n)
    if feasible(n0):
        n = n0
        while n - 1 >= 1 and feasible(n - 1):
            n -= 1
        return n
    n = n0 + 1
    while n <= limit_n:
        if feasible(n):
            return n
        n += 1
    raise InfeasibleMoveError(f"front_end.max_samples: no sampled command found that lands within the end "
                              f"conditions in {n0}..{limit_n} samples (the search's start and limit)")


# ---------------------------------------------------------------------------------------
# LTI: one LP per N


class _LTIGrid:
    """End conditions of every scenario as affine functions of the scaled samples ``v = u / limit``."""

    def __init__(self, ctx: Any, rate: float, seed_u: np.ndarray) -> None:
        self.ctx = ctx
        self.limit = ctx.limit
        self.budget = ctx.move.vibration_budget if ctx.end_mode == "budget" else None
        self.mats = []
        for p, x0, xe in zip(ctx.scenarios, ctx.x_start, ctx.x_end):
            Phi, Gam = p.exact_step(1.0 / rate)
            # per-state scale: largest excursion of the end error along the seed
            e = x0 - xe
            peak = np.abs(e).copy()
            x = x0.copy()
            for u in seed_u:
                x = Phi @ x + Gam * u
                peak = np.maximum(peak, np.abs(x - xe))
            scale = np.maximum(peak, 1e-9 * max(peak.max(), 1e-300))
            self.mats.append({"plant": p, "Phi": Phi, "Gamma": Gam, "x0": x0, "xe": xe, "scale": scale,
                              "cols": [Gam], "free": [x0]})
        for m, free in zip(self.mats, ctx.free_rigid_end):
            m["free_rigid"] = free  # an inertia/damping scenario: only its flexible amplitude is bounded
        self.n_alpha = 0
        if self.budget is not None:
            for m in self.mats:
                self._modal_rows(m)
                self.n_alpha += len(m["complex"]) + len(m["real_tip"])

    def _modal_rows(self, m: dict[str, Any]) -> None:
        """Budget rows of :class:`~wb_ocp.ocp.constraints.EndWithinBudget` on the end error ``d``."""
        p = m["plant"]
        real, cplx = modal_rows(p.A, p.tip_row, p.base.nx)
        pad = p.nx - p.base.nx  # the robust copies are left free
        m["real"] = [] if m.get("free_rigid") else [np.pad(np.real(r), (0, pad)) for r in real]
        m["complex"] = [np.pad(co, (0, pad)) for co in cplx]
        # an inertia/damping scenario's rigid body ends off the target: its tip contribution is bounded instead
        m["real_tip"] = [np.pad(r, (0, pad)) for r in real_tip_rows(p.A, p.tip_row, p.base.nx)] \
            if m.get("free_rigid") else []

    def _grow(self, m: dict[str, Any], N: int) -> None:
        while len(m["cols"]) < N:
            m["cols"].append(m["Phi"] @ m["cols"][-1])
        while len(m["free"]) <= N:
            m["free"].append(m["Phi"] @ m["free"][-1])

    def end_map(self, m: dict[str, Any], N: int) -> tuple[np.ndarray, np.ndarray]:
        """``(G, f)`` with end error ``x_N - x_end = G v + f`` (physical units)."""
        self._grow(m, N)
        G = np.column_stack(m["cols"][:N][::-1]) * self.limit
        return G, m["free"][N] - m["xe"]

    def rows(self, N: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """``(Aeq, beq, Aub, bub)`` over ``[v (N), alpha (n_alpha)]``; ``alpha`` = amplitude / budget."""
        nv = N + self.n_alpha
        Aeq, beq, Aub, bub = [], [], [], []
        ia = N
        for m in self.mats:
            G, f = self.end_map(m, N)
            s = m["scale"]
            if self.budget is None:
                Aeq.append(np.hstack([G / s[:, None], np.zeros((G.shape[0], self.n_alpha))]))
                beq.append(-f / s)
                continue
            for r in m["real"]:
                rs = r * s
                nr = max(np.abs(rs).max(), 1e-300)
                Aeq.append(np.concatenate([(r @ G) / nr, np.zeros(self.n_alpha)])[None])
                beq.append(np.array([-(r @ f) / nr]))
            sides_dir, inset = inscribed_polygon(POLYGON_SIDES)
            for co in m["complex"]:
                for c_k, s_k in sides_dir:
                    # Re(e^{-i phi_k} z) <= cos(pi/M) * amplitude: the inscribed M-gon
                    w = (c_k * np.real(co) + s_k * np.imag(co)) / self.budget
                    row = np.zeros(nv)
                    row[:N] = w @ G
                    row[ia] = -inset
                    Aub.append(row[None])
                    bub.append(np.array([-(w @ f)]))
                ia += 1
            for r in m["real_tip"]:  # |r d| <= amplitude
                for sgn in (1.0, -1.0):
                    row = np.zeros(nv)
                    row[:N] = sgn * (r @ G) / self.budget
                    row[ia] = -1.0
                    Aub.append(row[None])
                    bub.append(np.array([-sgn * (r @ f) / self.budget]))
                ia += 1
            row = np.zeros(nv)
            row[ia - len(m["complex"]) - len(m["real_tip"]):ia] = 1.0
            Aub.append(row[None])
            bub.append(np.array([1.0]))
        def cat(a: list[np.ndarray], w: int) -> np.ndarray:
            return np.vstack(a) if a else np.zeros((0, w))

        return (cat(Aeq, nv), np.concatenate(beq) if beq else np.zeros(0), cat(Aub, nv),
                np.concatenate(bub) if bub else np.zeros(0))

    def bounds(self, N: int) -> list[tuple[float, float]]:
        return [(-1.0, 1.0)] * N + [(0.0, None)] * self.n_alpha

    def feasibility(self, N: int) -> tuple[float, np.ndarray]:
        """LP: least largest scaled violation ``t`` of the end conditions; ``(t, [v, alpha])``."""
        Aeq, beq, Aub, bub = self.rows(N)
        nv = Aeq.shape[1]
        ne, ni = Aeq.shape[0], Aub.shape[0]
        # variables [v, alpha, t]: |Aeq x - beq| <= t, Aub x - bub <= t
        A = np.vstack([np.hstack([Aeq, -np.ones((ne, 1))]), np.hstack([-Aeq, -np.ones((ne, 1))]),
                       np.hstack([Aub, -np.ones((ni, 1))])])
        b = np.concatenate([beq, -beq, bub])
        c = np.zeros(nv + 1)
        c[-1] = 1.0
        with native_solver():
            res = linprog(c, A_ub=A, b_ub=b, bounds=self.bounds(N) + [(0.0, None)], method="highs",
                          options={"primal_feasibility_tolerance": HIGHS_TOL, "dual_feasibility_tolerance": HIGHS_TOL})
        if res.status != 0:
            raise SolveError(f"sampled design: HiGHS failed at N = {N}: {res.message}", str(res.status))
        return float(res.x[-1]), res.x[:-1]

    def smoothest(self, N: int, x0: np.ndarray) -> tuple[np.ndarray, str]:
        """QP: least ``sum (dv)^2`` (hold inputs at both ends) on the feasible set of ``N`` (:data:`QP_SOLVERS`)."""
        Aeq, beq, Aub, bub = self.rows(N)
        nv = Aeq.shape[1]
        H, g = smoothing_objective(N, nv, self.ctx.hold_before / self.limit, self.ctx.hold_after / self.limit)
        A = np.vstack([Aeq, Aub]) if Aub.size else Aeq
        lba = np.concatenate([beq, np.full(Aub.shape[0], -np.inf)])
        uba = np.concatenate([beq, bub])
        bnd = self.bounds(N)
        lbx = np.array([b[0] for b in bnd])
        ubx = np.array([np.inf if b[1] is None else b[1] for b in bnd])
        x, plugin = solve_qp(H, g, A, lba, uba, lbx, ubx, x0)
        if x is None:
            return x0, "none: the feasibility LP's point (the smoothing QP failed)"
        return x, SECONDARY_OBJECTIVE + f" ({plugin})"

    def polish(self, N: int, x: np.ndarray) -> tuple[np.ndarray, float]:
        """Fix saturated samples, solve the free ones from the exact end conditions (least norm)."""
        Aeq, beq, Aub, bub = self.rows(N)
        x = x.copy()
        x[:N] = np.clip(x[:N], -1.0, 1.0)
        fixed = np.abs(x[:N]) >= 1.0 - SATURATED
        for _ in range(N):
            x[:N][fixed] = np.sign(x[:N][fixed])
            free = np.concatenate([~fixed, np.zeros(self.n_alpha, bool)])
            r = Aeq @ x - beq
            if Aeq.shape[0]:
                x[free] -= np.linalg.lstsq(Aeq[:, free], r, rcond=None)[0]
            over = (np.abs(x[:N]) > 1.0) & ~fixed
            if not over.any():
                break
            fixed |= over
        x[:N] = np.clip(x[:N], -1.0, 1.0)
        viol = float(np.abs(Aeq @ x - beq).max()) if Aeq.shape[0] else 0.0
        if Aub.size:
            viol = max(viol, float(np.max(Aub @ x - bub)))
        return x, viol

    def end_checks(self, N: int, v: np.ndarray) -> dict[str, Any]:
        """End state of every scenario in physical units: position error and the tip amplitude left."""
        out = []
        for m in self.mats:
            p = m["plant"]
            G, f = self.end_map(m, N)
            d = G @ v[:N] + f
            n = p.base.nx
            lam, V = np.linalg.eig(p.A[:n, :n])
            modal = np.linalg.solve(V, d[:n])
            amp = float(np.sum(np.abs((p.tip_row[:n] @ V) * modal)))
            out.append({"end_error": d.tolist(), "end_position_error": float(d[p.position_index]),
                        "free_rigid_end": bool(m.get("free_rigid", False)),
                        "tip_amplitude_m_s2": amp,
                        "robust_copies_error": float(np.abs(d[n:] / m["scale"][n:]).max()) if p.nx > n else 0.0})
        return {"scenarios": out}


def smoothing_objective(N: int, nv: int, vb: float, va: float) -> tuple[np.ndarray, np.ndarray]:
    """``(H, g)`` of the secondary objective ``sum (v_k - v_(k-1))^2`` over the first ``N`` of ``nv`` variables,
    the scaled hold inputs ``vb`` before and ``va`` after included (``1/2 x' H x + g' x`` up to a constant)."""
    D = np.zeros((N + 1, nv))
    D[np.arange(N), np.arange(N)] = 1.0
    D[np.arange(1, N + 1), np.arange(N)] = -1.0
    ends = np.zeros(N + 1)
    ends[0], ends[N] = vb, -va
    return 2.0 * D.T @ D + 1e-12 * np.eye(nv), -2.0 * D.T @ ends


def solve_qp(H: np.ndarray, g: np.ndarray, A: np.ndarray, lba: np.ndarray, uba: np.ndarray, lbx: np.ndarray,
             ubx: np.ndarray, x0: np.ndarray) -> tuple[np.ndarray | None, str]:
    """A small dense QP by the first of :data:`QP_SOLVERS` that succeeds: ``(x, plugin)``, or ``(None, "")``.
    The solvers are cached by the sparsity of ``H`` and ``A`` (building one costs ~3 ms at 175 samples,
    about what a solve costs; the smoothing SQP solves 4-7 of the same pattern)."""
    from ...ocp.cache import CACHE

    pattern = (H.shape, A.shape, np.packbits(H != 0).tobytes(), np.packbits(A != 0).tobytes())
    for plugin, opts in QP_SOLVERS:
        with native_solver():  # the conic plugins are not thread-safe (wb_ocp.parallel); stats() is the last call's
            qp = CACHE.get(("sampled-qp", plugin, pattern), lambda plugin=plugin, opts=opts: ca.conic(
                "sampled_qp", plugin, {"h": ca.DM(H).sparsity(), "a": ca.DM(A).sparsity()},
                {**opts, "error_on_fail": False}))
            out = qp(h=H, g=g, a=A, lba=lba, uba=uba, lbx=lbx, ubx=ubx, x0=x0)
            st = qp.stats()
        if st.get("success", False):
            return np.array(out["x"]).ravel(), plugin
        log.info("smoothing QP (%s) failed: %s", plugin, st.get("return_status"))
    return None, ""


def _search_lti(ctx: Any, rate: float, n0: int, seed_cmd: Command, limit_n: int) -> SampledDesign:
    grid = _LTIGrid(ctx, rate, averaged_samples(seed_cmd, rate, n0))
    tries: list[dict[str, Any]] = []
    points: dict[int, np.ndarray] = {}
    viol: dict[int, float] = {}

    def feasible(N: int) -> bool:
        if N in viol:
            return viol[N] <= LP_FEASIBLE
        t0 = time.perf_counter()
        t, x = grid.feasibility(N)
        viol[N] = t
        points[N] = x
        _record(ctx, tries, {"samples": N, "move_time_s": N / rate, "feasible": t <= LP_FEASIBLE,
                             "lp_violation": t, "solve_time_s": time.perf_counter() - t0})
        return t <= LP_FEASIBLE

    N = _search(n0, feasible, limit_n)
    while True:
        t0 = time.perf_counter()
        x, objective = grid.smoothest(N, points[N])
        x, residual = grid.polish(N, x)
        if residual > POLISH_TOL:  # the QP point did not polish: try the LP's vertex
            x, residual = grid.polish(N, points[N])
        polish_time = time.perf_counter() - t0
        checks = grid.end_checks(N, x)
        ok = residual <= POLISH_TOL and _end_ok(ctx, checks)
        if ok:
            break
        log.info("sampled N=%d: LP feasible but the exact end conditions fail after polishing (%.3g); N+1", N, residual)
        viol[N] = np.inf
        N = _search(N + 1, feasible, limit_n)  # the next feasible N (N itself now counts as infeasible)
    certified = ok and (N - 1 in viol and viol[N - 1] > LP_FEASIBLE)
    u = x[:N] * ctx.limit
    X = [ctx.x_start[0]]
    m = grid.mats[0]
    for uk in u:
        X.append(m["Phi"] @ X[-1] + m["Gamma"] * uk)
    checks.update({"polish_residual": residual, "smooth_and_polish_time_s": polish_time,
                   "secondary_objective": objective,
                   "lp_violation_at_n_minus_1": viol.get(N - 1), "lp_feasible_tol": LP_FEASIBLE,
                   "solver": "HiGHS LP (scipy linprog) + DAQP/HiGHS QP (CasADi conic)"})
    return SampledDesign(N, u, np.array(X), tries, certified, checks, "LP per N (exact ZOH discretisation)")


def _end_ok(ctx: Any, checks: dict[str, Any]) -> bool:
    amp_max = (ctx.move.vibration_budget * (1 + 1e-9) if ctx.end_mode == "budget"
               else REST_TIP_FRACTION * ctx.move.vibration_limit)
    pos_tol = 1e-9 * max(ctx.move.amplitude, 1e-300)
    for sc in checks["scenarios"]:
        pos_err = 0.0 if sc.get("free_rigid_end") else abs(sc["end_position_error"])
        if sc["tip_amplitude_m_s2"] > amp_max or pos_err > pos_tol:
            return False
        if ctx.end_mode == "rest" and sc["robust_copies_error"] > 1e-8:
            return False
    return True


# ---------------------------------------------------------------------------------------
# non-LTI: one NLP per N


def _substeps(rate: float) -> int:
    return max(NLP_MIN_SUBSTEPS, math.ceil(1.0 / (rate * NLP_STEP_S) - 1e-9))


#: Sample steps per call of :func:`_sample_chain` (the last call of a simulation is padded with steps of length 0,
#: which leave the state as it is).
CHAIN_CHUNK = 64


def _sample_chain(p: Any, sub: int, h: float) -> ca.Function:
    """:data:`CHAIN_CHUNK` sample steps of :func:`_sample_step` in one call (``Function.mapaccum``):
    ``(x0, u0, u1, h) -> X (nx x CHAIN_CHUNK)``, cached by the plant's spec."""
    from ...ocp.cache import CACHE, structure_key

    return CACHE.get(("sample-chain", structure_key(p.spec(), sub, h)),
                     lambda: _sample_step(p, sub, h).mapaccum("sample_chain", CHAIN_CHUNK))


def _propagate(chain: ca.Function | Buffered, x0: np.ndarray, u: np.ndarray, h: float) -> np.ndarray:
    """States at the sample instants of the samples ``u`` from ``x0``: :func:`_sample_chain`'s steps,
    :data:`CHAIN_CHUNK` a call through its buffer (a caller that simulates many times passes the
    :class:`~wb_ocp.numeric.Buffered` chain, ~70 us to make)."""
    step = chain if isinstance(chain, Buffered) else Buffered(chain)
    u = np.asarray(u, float)
    N, x = u.size, np.asarray(x0, float)
    X = np.empty((N + 1, x.size))
    X[0] = x
    uc, hc = np.zeros(CHAIN_CHUNK), np.zeros(CHAIN_CHUNK)
    for k in range(0, N, CHAIN_CHUNK):
        m = min(CHAIN_CHUNK, N - k)
        uc[:m], uc[m:], hc[:m], hc[m:] = u[k:k + m], 0.0, h, 0.0
        out = step(x, uc, uc, hc).reshape(CHAIN_CHUNK, x.size)  # column-major (nx x CH): one row per step
        X[k + 1:k + m + 1] = out[:m]
        x = X[k + m]
    return X


def state_scales(X: np.ndarray, x_end: np.ndarray) -> np.ndarray:
    """Per-state scale of a non-LTI sampled problem: the largest excursion of each state from the end state
    along the guess's trajectory ``X`` (floored at 1e-9 of the largest)."""
    d = np.abs(X - x_end)
    return np.maximum(d.max(axis=0), 1e-9 * max(d.max(), 1e-300))


def _nlp_solve(ctx: Any, N: int, rate: float, u_guess: np.ndarray, max_iter: int = NLP_MAX_ITER,
               warm: bool = False) -> tuple[bool, np.ndarray, list[np.ndarray], dict]:
    """The NLP of ``N`` samples from ``u_guess`` (:class:`~.sampled_nlp.SampledNLP`, block-structured exact
    derivatives); ``(feasible, u, node states per scenario, stats)``.

    ``warm`` (the same problem's own solution as the guess): if the guess already meets every constraint
    and bound of the NLP to :data:`WARM_ACCEPT_TOL` (on the states its own RK4 steps give: at rest
    :func:`_rest_violation`, with no NLP built; with a vibration budget
    :meth:`~.sampled_nlp.SampledNLP.violation`), it is kept as it is, with no IPOPT iteration
    (``return_status = "feasible_start"``):
    IPOPT would start at that optimum and move it by ~1e-8 of the limit in 4-6 iterations (measured on the
    bond cycle: 50-170 ms a move). Else IPOPT solves from it with warm-start options."""
    from .sampled_nlp import sampled_nlp

    h = 1.0 / rate
    sub = _substeps(rate)
    limit = ctx.limit
    budget = ctx.move.vibration_budget if ctx.end_mode == "budget" else None
    guesses, scales = [], []
    for p, x0, xe in zip(ctx.scenarios, ctx.x_start, ctx.x_end):
        Xg = _propagate(_sample_chain(p, sub, h), x0, u_guess, h)
        s = state_scales(Xg, xe)
        guesses.append(Xg / s)
        scales.append(s)
    args = (np.clip(u_guess / limit, -1, 1), guesses, scales, ctx.x_start, ctx.x_end, ctx.hold_before / limit,
            ctx.hold_after / limit, limit)
    viol = _rest_violation(ctx, u_guess / limit, guesses, scales) if warm and budget is None else None
    if viol is not None and viol <= WARM_ACCEPT_TOL:
        return True, args[0] * limit, [Xs * s for Xs, s in zip(guesses, scales)], {
            "return_status": "feasible_start", "iterations": 0, "build_time_s": 0.0, "start_violation": viol}
    t0 = time.perf_counter()
    nlp = sampled_nlp(ctx.scenarios, N, rate, sub, ctx.x_end if budget is not None else None, budget,
                      max(ctx.solver.tol, 1e-10), max_iter, warm, ctx.free_rigid_end if budget is not None else ())
    build = time.perf_counter() - t0
    if warm and viol is None:
        viol = nlp.violation(*args)
        if viol <= WARM_ACCEPT_TOL:
            return True, args[0] * limit, [Xs * s for Xs, s in zip(guesses, scales)], {
                "return_status": "feasible_start", "iterations": 0, "build_time_s": build, "start_violation": viol}
    lazy = nlp.build_time_s
    out = nlp.solve(*args)
    build += nlp.build_time_s - lazy  # IPOPT and the derivatives, if this solve built them
    ok = out["return_status"] in NLP_SUCCESS
    # IPOPT relaxes bounds by its bound_relax_factor (1e-8): clip to the limit (the re-simulation checks the result)
    v = np.clip(out["v"], -1.0, 1.0)
    X = [Xs * s for Xs, s in zip(out["X"], scales)]
    return ok, v * limit, X, {"return_status": out["return_status"], "iterations": out["iterations"],
                              "build_time_s": build}


def _sample_step(p: Any, sub: int, h: float) -> ca.Function:
    """The plant's RK4 step over one sample, cached by the plant's spec (compiled to C where enabled:
    :func:`~wb_ocp.ocp.cache.compiled_function`; it is only evaluated on numbers, never differentiated)."""
    from ...ocp.cache import CACHE, compiled_function, structure_key

    return CACHE.get(("sample-step", structure_key(p.spec(), sub, h)),
                     lambda: compiled_function(p.discretize("zoh", sub, h), optimise="-O2"))


def _nlp_solve_opti(ctx: Any, N: int, rate: float, u_guess: np.ndarray,
                    max_iter: int = NLP_MAX_ITER) -> tuple[bool, np.ndarray, list[np.ndarray], dict]:
    """The same NLP written with CasADi ``Opti`` (its own derivatives of the mapped graph): the reference
    formulation :func:`_nlp_solve` replaced, kept for the tests and ``benchmarks/bench_cycle_speed.py``."""
    h = 1.0 / rate
    sub = _substeps(rate)
    limit = ctx.limit
    opti = ca.Opti()
    V = opti.variable(1, N)
    U = limit * V
    vb, va = ctx.hold_before / limit, ctx.hold_after / limit
    dv = ca.horzcat(V[0] - vb, V[1:] - V[:-1], va - V[-1])
    opti.minimize(ca.sumsqr(dv))
    opti.subject_to(opti.bounded(-1.0, V, 1.0))
    opti.set_initial(V, np.clip(u_guess / limit, -1, 1)[None])
    states = []
    free_rigid = list(ctx.free_rigid_end) or [False] * len(ctx.scenarios)
    for p, x0, xe, free in zip(ctx.scenarios, ctx.x_start, ctx.x_end, free_rigid):
        F = p.discretize("zoh", sub, h)
        Xg = _propagate(_sample_chain(p, sub, h), x0, u_guess, h)
        s = state_scales(Xg, xe)
        Xs = opti.variable(p.nx, N + 1)
        X = ca.diag(ca.DM(s)) @ Xs
        opti.set_initial(Xs, (Xg / s).T)
        Fm = F.map(N)
        opti.subject_to(((Fm(X[:, :-1], U, U, h) - X[:, 1:]) / ca.repmat(ca.DM(s), 1, N)) == 0)
        opti.subject_to(Xs[:, 0] == x0 / s)
        if ctx.end_mode == "budget":
            g, lb, ub = EndWithinBudget([xe], (free,)).expressions(p, 0, X, ca.DM(xe), ctx.move.vibration_budget)
            for i in range(g.shape[0]):
                if lb[i] == ub[i]:
                    opti.subject_to(g[i] == lb[i])
                else:
                    opti.subject_to(g[i] / ctx.move.vibration_budget <= ub[i])
        else:
            opti.subject_to(Xs[:, N] == xe / s)
        rng = p.position_range()
        if rng is not None:
            pi = p.position_index
            opti.subject_to(opti.bounded(rng[0] / s[pi], Xs[pi, :], rng[1] / s[pi]))
        states.append((Xs, s))
    opti.solver("ipopt", {"print_time": False, "error_on_fail": False},
                {"print_level": 0, "tol": max(ctx.solver.tol, 1e-10), "max_iter": max_iter, "sb": "yes"})
    with native_solver():  # one IPOPT at a time per process; stats() is the last call's
        try:
            sol = opti.solve()
        except RuntimeError:  # IPOPT found no feasible point (or gave up): this N is not feasible
            sol = opti.debug
        st = opti.stats()
    ok = st.get("return_status") in NLP_SUCCESS
    # IPOPT relaxes bounds by its bound_relax_factor (1e-8): clip to the limit (the re-simulation checks the result)
    v = np.clip(np.atleast_1d(np.array(sol.value(V))).ravel(), -1.0, 1.0)
    Xs_val = [np.array(sol.value(Xs)).T * s for Xs, s in states]
    return ok, v * limit, Xs_val, {"return_status": st.get("return_status"), "iterations": st.get("iter_count", 0)}


def _carried_probes(checks: dict[str, Any] | None, n0: int) -> dict[int, dict[str, Any]]:
    """The infeasible ``N = n0 - 1`` probe of a certified sampled solution of the same problem (its
    ``checks["drive_rate"]``), to be taken over instead of re-run; empty if there is none."""
    if not checks or not checks.get("certified") or checks.get("samples") != n0:
        return {}
    for t in checks.get("tries") or []:
        if t.get("samples") == n0 - 1 and t.get("feasible") is False:
            return {n0 - 1: dict(t)}
    return {}


def _rest_violation(ctx: Any, v: np.ndarray, guesses: list[np.ndarray], scales: list[np.ndarray]) -> float:
    """The largest violation of the rest-mode NLP's constraints and bounds (scaled, as
    :meth:`~.sampled_nlp.SampledNLP.violation` measures them) at scaled samples ``v`` and the scaled states
    ``guesses`` their sample steps give (so continuity and the start hold by construction): the end state, the
    sample bounds ``|v| <= 1`` and the crank's range. No NLP is built (~11 ms a move of the bond cycle)."""
    out = float(np.max(np.abs(v) - 1.0, initial=0.0))
    for p, Xs, s, xe in zip(ctx.scenarios, guesses, scales, ctx.x_end):
        out = max(out, float(np.abs(Xs[-1] - np.asarray(xe) / s).max()))
        rng, pi = p.position_range(), p.position_index
        if rng is not None:
            out = max(out, float(np.max(rng[0] / s[pi] - Xs[:, pi], initial=0.0)),
                      float(np.max(Xs[:, pi] - rng[1] / s[pi], initial=0.0)))
    return out


def _search_nlp(ctx: Any, rate: float, n0: int, seed_cmd: Command,
                carried: dict[int, dict[str, Any]] | None = None, limit_n: int | None = None,
                probe_factor: int | None = None, probe_from_seed: bool = False,
                sequential: bool | None = None) -> SampledDesign:
    """``N`` down from ``n0`` while a feasible point is found, up (at most to ``limit_n``, default
    :func:`search_limit`) while not (see the module's docstring).

    With ``sequential`` (None, the default: where :mod:`.sequential` applies, :func:`~.sequential.applies`; the
    front end's ``min_peak = false`` passes False) each ``N`` is
    decided by the least peak of its samples (:func:`~.sequential.min_peak`, sequential LP): feasible when it
    is within the limit, not when a converged min-peak point is above it (a local certificate); the
    minimal ``N``'s samples are then smoothed (:func:`~.sequential.smoothest`, Gauss-Newton SQP; IPOPT's NLP
    from the min-peak point if it does not converge). An ``N`` whose min-peak iteration does not converge is
    decided by IPOPT as below. Measured on the bond cycle (20 kHz, robust order 2, the lag): 3-5 LPs per ``N``
    and 4-7 QPs for the smoothing, the same minimal ``N`` of every move as IPOPT's search and the same
    samples to 2e-6 of the limit (IPOPT's bound relaxation).

    IPOPT (``sequential=False``, outside that scope, or the fallback): a probe below a feasible ``N`` starts
    from that ``N``'s samples and gets ``probe_factor`` (default :data:`NLP_PROBE_FACTOR`) times its
    iterations. With ``probe_from_seed`` a failed probe (either method) is tried again from ``seed_cmd``
    (recorded as ``"guess": "seed"``). Measured on the box cycle's descent_first_bond (nominal + omega edges,
    20 kHz): N = 174 is feasible from the robust-order seed's command in 170 IPOPT iterations, not found from
    N = 175's own samples in 340; in the box exchange neither deeper probes (factor 4) nor this retry
    shortened a move (issue 13), so the box design leaves both at their defaults.

    ``carried``: infeasible probes of a same-problem warm start (:func:`_carried_probes`); the solve at
    ``n0`` then starts from the warm start's samples with :data:`~wb_ocp.front_ends.bang_bang.WARM_START_IPOPT`
    and the probe is taken over (recorded with ``"carried": True``) instead of re-run.
    """
    from .sequential import applies, min_peak

    tries: list[dict[str, Any]] = []
    found: dict[int, tuple[np.ndarray, list[np.ndarray]]] = {}
    peaks: dict[int, Any] = {}  # N -> its min-peak result, when the sequential LP decided it
    not_converged: dict[int, str] = {}  # N -> why its min-peak LP did not converge (IPOPT decided it)
    status: dict[int, bool] = {}
    best_u: dict[str, Any] = {"cmd": seed_cmd, "iterations": None, "found": False}
    carried = dict(carried or {})
    factor = NLP_PROBE_FACTOR if probe_factor is None else probe_factor
    if sequential is None:
        sequential = applies(ctx)

    def by_min_peak(N: int, guess: np.ndarray) -> tuple[Any, dict[str, Any]] | None:
        mp = min_peak(ctx, N, rate, guess / ctx.limit)
        st = {"method": "min-peak SLP", "iterations": mp.iterations, "peak": mp.peak, "end_error": mp.end_error}
        if not mp.converged:
            log.info("sampled N=%d: the min-peak LP did not converge (%s): IPOPT decides", N, mp.reason)
            not_converged[N] = mp.reason
            return None
        st["return_status"] = "min_peak_within_limit" if mp.peak <= 1.0 else "min_peak_above_limit"
        return mp, st

    def feasible(N: int) -> bool:
        if N in status:
            return status[N]
        if N in carried and (N + 1) in found:
            status[N] = False
            tries.append({**carried[N], "carried": True})
            log.info("sampled N=%d: infeasible (taken over from the same problem's warm start)", N)
            return False
        t0 = time.perf_counter()
        guess = averaged_samples(best_u["cmd"], rate, N)
        it = best_u["iterations"]
        cap = NLP_MAX_ITER if it is None else max(NLP_PROBE_MIN_ITER, factor * it)
        warm = bool(carried) and N == n0 and not best_u["found"]
        if warm:  # the warm start's own samples, not their average over a stretched grid
            guess = np.asarray(seed_cmd.values, float) if seed_cmd.values.size == N else guess
        decided = None if warm or not sequential else by_min_peak(N, guess)
        if decided is not None and decided[0].peak > 1.0 and probe_from_seed and best_u["found"]:
            retry = by_min_peak(N, averaged_samples(seed_cmd, rate, N))
            if retry is not None:
                retry[1].update(guess="seed", first_guess_status=decided[1]["return_status"])
                decided = retry
        if decided is not None:
            mp, st = decided
            ok = mp.peak <= 1.0
            u, X = mp.v * ctx.limit, mp.states
            if ok:
                peaks[N] = mp
        else:
            ok, u, X, st = _nlp_solve(ctx, N, rate, guess, cap, warm=warm)
            if warm and not ok:  # the warm re-solve failed: solve it cold
                ok, u, X, st = _nlp_solve(ctx, N, rate, guess, cap)
            if not ok and probe_from_seed and best_u["found"]:
                first = st["return_status"]
                ok, u, X, st = _nlp_solve(ctx, N, rate, averaged_samples(seed_cmd, rate, N), cap)
                st.update(guess="seed", first_guess_status=first)
            st["max_iter"] = cap
            if N in not_converged:
                st["min_peak_not_converged"] = not_converged[N]
            if ok:
                best_u["iterations"] = st["iterations"]
        status[N] = ok
        if ok:
            found[N] = (u, X)
            best_u["cmd"] = Command(np.arange(N + 1) / rate, u, "zoh", ctx.hold_after, ctx.hold_before)
            best_u["found"] = True
        _record(ctx, tries, {"samples": N, "move_time_s": N / rate, "feasible": ok, "solve_time_s":
                             time.perf_counter() - t0, **st})
        return ok

    N = _search(n0, feasible, search_limit(n0) if limit_n is None else limit_n)
    u, X = found[N]
    checks: dict[str, Any] = {"substeps": _substeps(rate), "secondary_objective": SECONDARY_OBJECTIVE}
    if N in peaks:
        u, X, checks["smoothing"] = _smooth(ctx, N, rate, peaks[N])
        if "result" in checks["smoothing"]:
            checks["secondary_objective"] = "none: " + checks["smoothing"]["result"]
    certified = (N - 1) in status and not status[N - 1]
    probe = next((t for t in tries if t["samples"] == N - 1), {})
    if probe.get("method") == "min-peak SLP":
        minimum = (f"local (the least peak of N - 1 samples, a converged min-peak point, is {probe['peak']:.6f} "
                   f"x the limit)")
    else:
        minimum = "local (IPOPT found no feasible point at N - 1 within the probe's iteration cap)"
    if any(t.get("carried") for t in tries):
        minimum += "; the N - 1 probe taken over from the same problem's warm start"
    checks.update({"minimum": minimum, "solver": (
        "sequential LP (HiGHS) for the least peak per N, Gauss-Newton SQP (DAQP) for the secondary objective: "
        "sequential.py; IPOPT (CasADi nlpsol, block-structured exact derivatives: sampled_nlp.py) where those "
        "do not apply or converge")})
    method = "min-peak LP per N" if N in peaks or probe.get("method") == "min-peak SLP" else "NLP per N"
    return SampledDesign(N, u, X[0], tries, certified, checks, method + " (RK4 on the sample grid)")


def _smooth(ctx: Any, N: int, rate: float, mp: Any) -> tuple[np.ndarray, list[np.ndarray], dict[str, Any]]:
    """The minimal ``N``'s samples with the secondary objective, from its min-peak point ``mp``: the SQP of
    :func:`~.sequential.smoothest`, else IPOPT's NLP from it, else the min-peak point itself (feasible)."""
    from .sequential import smoothest

    t0 = time.perf_counter()
    sm = smoothest(ctx, N, rate, mp.v)
    rec: dict[str, Any] = {"method": "Gauss-Newton SQP", "iterations": sm.iterations, "converged": sm.converged,
                           "end_error": sm.end_error}
    if sm.converged:
        u, X = sm.v * ctx.limit, sm.states
    else:
        log.info("sampled N=%d: the smoothing SQP did not converge (%s): IPOPT from the min-peak point", N, sm.reason)
        ok, u, X, st = _nlp_solve(ctx, N, rate, mp.v * ctx.limit)
        rec.update(fallback="IPOPT", fallback_status=st["return_status"], fallback_iterations=st["iterations"])
        if not ok:
            u, X = mp.v * ctx.limit, mp.states
            rec["result"] = "the min-peak point (neither the SQP nor IPOPT converged)"
    rec["solve_time_s"] = time.perf_counter() - t0
    ctx.solve_log.append({"stage": f"sampled smoothing N={N}", "iterations": sm.iterations,
                          "solve_time_s": rec["solve_time_s"], "success": True, "return_status": "smoothed"})
    return u, X, rec
