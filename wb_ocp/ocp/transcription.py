"""Multiple-shooting transcription of the minimum-time OCP, with free final time (thesis section 6.1).

A front end describes its command as a *schedule*: a sequence of segments, each with a
duration (an expression of the front end's decision vector; several segments may share
one duration, as on a uniform grid with ``h = t_f / N``) and a start and end input value
(equal for piecewise-constant, different for ramps). The transcription adds shooting
nodes (``nodes_per_segment`` per segment) for each plant scenario, the continuity
constraints through the plant's discretisation (exact matrix exponential for LTI plants,
RK4 with substeps otherwise), boundary conditions, the position range, and the
objective ``t_f = sum of segment durations``.

LTI plants are transcribed as one SX expression graph (each exact step is a few matrix
products). Non-LTI plants (the nonlinear slider-crank) use an MX graph in which one RK4
interval is a CasADi Function mapped over all nodes: about 10x faster to build and solve
than inlining the RK4 steps in SX (measurements in :class:`MultipleShooting`).

All move data (boundary states, limits, scales) enter the NLP as parameters or bounds,
so one built solver serves every move of the same structure; solvers are cached.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import casadi as ca
import numpy as np

from ..errors import ProblemError
from ..parallel import native_solver
from ..plants.base import Plant
from ..validation import choice, integer
from .constraints import Constraint
from .problem import SolverOptions
from .solvers import SOLVERS

log = logging.getLogger(__name__)

#: How non-LTI dynamics enter the NLP (see :class:`MultipleShooting`).
GRAPHS = ("map", "map-expand", "inline")


@dataclass(frozen=True)
class MultipleShooting:
    """Multiple-shooting transcription settings.

    Attributes
    ----------
    intervals : intervals of the uniform grid used by grid front ends (bang-bang stage 1,
        ramped sinusoid)
    nodes_per_segment : shooting nodes inside each free-duration segment (an arc); 1 is exact
        for LTI plants, the nonlinear plant needs several
    substeps : RK4 steps per shooting interval on non-LTI plants (ignored for LTI: exact)
    graph : how non-LTI dynamics enter the NLP (LTI plants always use one SX graph of exact steps):
        ``"map"`` (default) -- one RK4 interval (``substeps`` steps) is a CasADi ``Function`` with
        SX inside (:meth:`~wb_ocp.plants.base.Plant.discretize`), called on all nodes at once via
        ``Function.map`` in an MX graph; ``"map-expand"`` -- the same, expanded to SX by
        ``nlpsol(expand=True)``; ``"inline"`` -- every interval's RK4 inlined into one SX graph.
    map_parallelization : ``Function.map`` evaluation, ``"serial"`` (default), ``"thread"``, ``"openmp"``

    Notes
    -----
    Why ``"map"`` with RK4: on the nonlinear descent to first bond (30.3 -> 0 deg, 100-interval
    grid stage then 12 nodes x 4 RK4 substeps per arc; measured 2026-12-14 on the 2-core CI
    box) the three graphs give the same move time (7.55502 ms nominal, 7.80100 ms robust r=1)
    and iterations, but the wall time of a cold solve is 0.9 s / 1.3 s with ``"map"``, 9.7 s /
    14.8 s with ``"map-expand"`` and 8.8 s / 12.9 s with ``"inline"``: inlined SX spends
    ~90 % of the time building the symbolic Hessian of ~250k SX operations, while the mapped
    graph differentiates one 2.3k-operation Function, and IPOPT's per-iteration time is about
    the same. ``"thread"`` was slower than serial (1.6 s) on 2 busy cores. Accuracy is set by
    the RK4 steps per arc (nodes x substeps): the residual vibration re-simulated by scipy
    DOP853 is 0.68 / 0.20 / 0.039 m/s^2 with 24 / 32 / 48 steps (nominal; the limit is
    10 m/s^2), so 12 x 4 is the default. RK4 rather than collocation: explicit steps keep the
    NLP as small as the LTI one (states only at the nodes) and are accurate enough at
    ``omega h = 0.3`` per substep; a CasADi integrator (CVODES) would make every Hessian
    evaluation a forward-adjoint sensitivity solve.
    """

    intervals: int = 100
    nodes_per_segment: int = 1
    substeps: int = 4
    graph: str = "map"
    map_parallelization: str = "serial"

    def __post_init__(self) -> None:
        integer("transcription.intervals", self.intervals, 4, 5000)
        integer("transcription.nodes_per_segment", self.nodes_per_segment, 1, 500)
        integer("transcription.substeps", self.substeps, 1, 100)
        choice("transcription.graph", self.graph, GRAPHS)
        choice("transcription.map_parallelization", self.map_parallelization, ("serial", "thread", "openmp"))


@dataclass
class Schedule:
    """Symbolic command of a front end over its decision vector ``p``.

    Attributes
    ----------
    durations : (G,) SX, distinct segment durations (s)
    segment_group : (S,) index into ``durations`` for each segment
    u_start, u_end : (S,) SX, input at the start and end of each segment
    hold : "zoh" (u_end ignored) or "foh"
    """

    durations: ca.SX
    segment_group: list[int]
    u_start: ca.SX
    u_end: ca.SX
    hold: str = "zoh"


@dataclass
class FrontEndNLP:
    """What a front end hands the transcription: decisions, their scaling and its schedule.

    ``build(p, limit)`` returns the :class:`Schedule`; ``p`` is the physical decision vector
    and ``limit`` the input-limit parameter. ``g``/``lbg``/``ubg`` are extra constraints on p.
    """

    n_p: int
    build: Callable[[ca.SX, ca.SX], Schedule]
    structure_key: str
    extra_constraints: Callable[[ca.SX, ca.SX], tuple[ca.SX, list[float], list[float]]] | None = None


@dataclass
class NLPData:
    """Numeric data of one solve: bounds, guesses and scales (physical units)."""

    p0: np.ndarray
    p_lb: np.ndarray
    p_ub: np.ndarray
    p_scale: np.ndarray
    limit: float
    x_start: list[np.ndarray]
    x_end: list[np.ndarray]
    x_guess: list[np.ndarray] | None = None  # per scenario (n_nodes+1, nx)
    x_scale: np.ndarray | None = None
    t_scale: float = 1.0
    budget: float = 0.0


@dataclass
class NLPResult:
    p: np.ndarray
    x: list[np.ndarray]  # per scenario (n_nodes+1, nx)
    node_times: np.ndarray  # (n_nodes+1,)
    lam_dyn: list[np.ndarray]  # per scenario (n_nodes, nx): multipliers of continuity, physical units
    success: bool
    return_status: str
    iterations: int
    solve_time_s: float


class ShootingTranscription:
    """The NLP of one (front end structure, plant scenarios, constraints): built once, solved many times.

    ``constraints`` (:mod:`wb_ocp.ocp.constraints`) add node-state bounds at each solve and
    symbolic rows at build time; the objective is ``t_f``.
    """

    def __init__(
        self,
        plants: list[Plant],
        front_end: FrontEndNLP,
        transcription: MultipleShooting,
        n_segments: int,
        constraints: list[Constraint],
        solver: SolverOptions,
        h_max: float,
    ) -> None:
        self.plants = plants
        self.front_end = front_end
        self.tr = transcription
        self.S = n_segments
        self.constraints = list(constraints)
        self.h_max = h_max
        nx = plants[0].nx
        self.nx = nx
        m = transcription.nodes_per_segment
        self.m = m
        n_nodes = n_segments * m
        self.n_nodes = n_nodes
        n_sc = len(plants)

        # NLP parameters: limit, x scale, p scale, per-scenario x_end (for budget constraints), budget, t scale
        par = ca.SX.sym("par", 1 + nx + front_end.n_p + nx * n_sc + 2)
        limit, x_scale, p_scale, x_end_par, budget, t_scale = self._split_par(par)

        p_tilde = ca.SX.sym("p", front_end.n_p)
        p = p_scale * p_tilde
        sched = front_end.build(p, limit)
        if len(sched.segment_group) != n_segments:
            raise ProblemError("front end: schedule length does not match the number of segments")
        self.hold = sched.hold

        # node times and per-interval inputs
        self._node_segment = np.repeat(np.arange(n_segments), m)
        self.graph = "sx" if all(pl.is_lti for pl in plants) else transcription.graph
        # continuity rows of scenario s, interval k, state i: s * n_nodes * nx + k * nx + i
        self._dyn_rows = [s * n_nodes * nx + np.arange(n_nodes * nx).reshape(n_nodes, nx) for s in range(n_sc)]
        t_f = sum(sched.durations[gi] for gi in sched.segment_group)
        inputs = self._interval_inputs(sched)
        extra = front_end.extra_constraints(p, limit) if front_end.extra_constraints is not None else None
        if self.graph == "sx" or self.graph == "inline":
            w, g, Xs = self._build_inline(plants, sched, inputs, p_tilde, x_scale, h_max)
            nlp_par, extra_g = par, None if extra is None else extra[0]
        else:  # the parameters, t_f and the extra rows are those of the MX graph
            w, g, Xs, nlp_par, t_f, extra_g = self._build_mapped(plants, sched, inputs, p_tilde, par, t_f, extra,
                                                                 h_max)
            x_end_par, budget, t_scale = self._split_par(nlp_par)[3:]
        lbg = ubg = [0.0] * (n_sc * nx * n_nodes)
        rows = [c.expressions(pl, s, Xs[s], x_end_par[:, s], budget) for c in self.constraints
                for s, pl in enumerate(plants)]
        for r in rows + [None if extra is None else (extra_g, extra[1], extra[2])]:
            if r is not None:
                g.append(r[0])
                lbg, ubg = lbg + list(r[1]), ubg + list(r[2])
        self.n_w = w.numel()
        nlp = {"x": w, "p": nlp_par, "f": t_f / t_scale, "g": ca.vertcat(*g)}
        self.lbg = np.array(lbg)
        self.ubg = np.array(ubg)
        plugin, opts = SOLVERS[solver.name](solver.tol, solver.max_iter, solver.print_level, solver.options)
        if self.graph == "map-expand":
            opts["expand"] = True
        with native_solver():
            self.solver = ca.nlpsol("minimum_time", plugin, nlp, opts)
        self.node_time_fn = ca.Function("node_times", [p_tilde, p_scale, limit],
                                        [ca.vertcat(0, ca.cumsum(ca.vertcat(*inputs[0])))])
        self.schedule_fn = ca.Function(
            "schedule", [p_tilde, p_scale, limit],
            [sched.durations, sched.u_start, sched.u_end],
        )

    # -- the two graph builders ----------------------------------------------------------
    def _interval_inputs(self, sched: Schedule) -> tuple[list, list, list]:
        """Per shooting interval: step ``h`` and the input at its start and end (expressions of p)."""
        m = self.m
        hs, uas, ubs = [], [], []
        for k in range(self.n_nodes):
            j = int(self._node_segment[k])
            i_in = k - j * m
            hs.append(sched.durations[sched.segment_group[j]] / m)
            du = sched.u_end[j] - sched.u_start[j]
            uas.append(sched.u_start[j] + du * (i_in / m))
            ubs.append(sched.u_start[j] + du * ((i_in + 1) / m))
        return hs, uas, ubs

    def _split_par(self, par: Any) -> tuple[Any, ...]:
        """``(limit, x_scale, p_scale, x_end (nx, n_sc), budget, t_scale)`` of the parameter vector (SX or MX)."""
        nx, n_p, n_sc = self.nx, self.front_end.n_p, len(self.plants)
        off = 1 + nx + n_p
        return (par[0], par[1:1 + nx], par[1 + nx:off], ca.reshape(par[off:off + nx * n_sc], nx, n_sc),
                par[off + nx * n_sc], par[off + nx * n_sc + 1])

    def _build_inline(self, plants, sched, inputs, p_tilde, x_scale, h_max):
        """One SX expression graph: every interval's integrator inlined (exact LTI steps are cheap).
        Returns the NLP variables, the continuity rows and the node states."""
        nx, n_nodes = self.nx, self.n_nodes
        X_tilde = [ca.SX.sym(f"X{s}", nx, n_nodes + 1) for s in range(len(plants))]
        hs, uas, ubs = inputs
        g: list[ca.SX] = []
        for s, pl in enumerate(plants):
            X = ca.diag(x_scale) @ X_tilde[s]
            step = self._stepper(pl, sched.hold, h_max)
            cache: dict[int, Any] = {}
            for k in range(n_nodes):
                gi = sched.segment_group[int(self._node_segment[k])]
                g.append((X[:, k + 1] - step(X[:, k], uas[k], ubs[k], hs[k], gi, cache)) / x_scale)
        w = ca.vertcat(p_tilde, *[ca.vec(X) for X in X_tilde])
        return w, g, [ca.diag(x_scale) @ X for X in X_tilde]

    def _build_mapped(self, plants, sched, inputs, p_tilde, par, t_f, extra, h_max):
        """MX graph: one RK4 interval is a CasADi Function (SX inside), called once per node via ``map``.

        The schedule (an SX expression of the front end's decisions) becomes one small Function
        too, so the NLP graph has a handful of nodes whatever the grid, and CasADi
        differentiates the small Functions instead of one expression per interval.
        Returns the NLP variables, the continuity rows, the node states, the MX parameters, t_f and
        the extra rows' expression.
        """
        nx, n_nodes, n_sc = self.nx, self.n_nodes, len(plants)
        n_p = self.front_end.n_p
        hs, uas, ubs = inputs
        sched_fn = ca.Function(
            "interval_inputs", [p_tilde, par],
            [ca.horzcat(*hs), ca.horzcat(*uas), ca.horzcat(*ubs), t_f] + ([extra[0]] if extra else []),
        )
        w = ca.MX.sym("w", n_p + n_sc * nx * (n_nodes + 1))
        par_mx = ca.MX.sym("par", par.numel())
        outs = sched_fn(w[:n_p], par_mx)
        H, UA, UB = outs[:3]
        xs_rep = ca.repmat(self._split_par(par_mx)[1], 1, n_nodes + 1)
        g: list[ca.MX] = []
        Xs = []
        for s, pl in enumerate(plants):
            off = n_p + s * nx * (n_nodes + 1)
            X = ca.reshape(w[off: off + nx * (n_nodes + 1)], nx, n_nodes + 1) * xs_rep
            Xs.append(X)
            F = eliminated(pl.discretize(sched.hold, self.tr.substeps, h_max)).map(n_nodes, self.tr.map_parallelization)
            g.append(ca.vec((X[:, 1:] - F(X[:, :-1], UA, UB, H)) / xs_rep[:, 1:]))
        return w, g, Xs, par_mx, outs[3], outs[4] if extra else None

    # -- integration of one interval -------------------------------------------------
    def _stepper(self, plant: Plant, hold: str, h_max: float) -> Callable:
        if plant.is_lti:
            mats = plant.exact_step_function(h_max)

            def step(x, ua, ub, h, gi, cache):
                if gi not in cache:
                    cache[gi] = mats(h)
                Phi, G0, G1 = cache[gi]
                x1 = ca.mtimes(Phi, x) + G0 * ua
                if hold == "foh":
                    x1 = x1 + G1 * (ub - ua) / h
                return x1

            return step
        F = eliminated(plant.discretize(hold, self.tr.substeps, h_max))
        return lambda x, ua, ub, h, gi, cache: F(x, ua, ub, h)

    # -- solve -------------------------------------------------------------------------
    def solve(self, data: NLPData) -> NLPResult:
        import time

        nx, n_nodes, n_sc = self.nx, self.n_nodes, len(self.plants)
        xs = np.asarray(data.x_scale, float)
        ps = np.asarray(data.p_scale, float)
        par = np.concatenate([[data.limit], xs, ps, np.concatenate(data.x_end), [data.budget], [data.t_scale]])
        n_p = ps.size
        # node-state blocks of w, one per scenario: (n_sc, n_nodes + 1, nx) views
        lbx, ubx, x0 = np.full(self.n_w, -np.inf), np.full(self.n_w, np.inf), np.zeros(self.n_w)
        lbx[:n_p], ubx[:n_p], x0[:n_p] = data.p_lb / ps, data.p_ub / ps, data.p0 / ps
        lo, hi, xg = (v[n_p:].reshape(n_sc, n_nodes + 1, nx) for v in (lbx, ubx, x0))
        for s, pl in enumerate(self.plants):
            for c in self.constraints:
                c.node_bounds(lo[s], hi[s], pl, data.x_start[s], data.x_end[s])
            if data.x_guess is not None:
                xg[s] = np.asarray(data.x_guess[s])
        lo /= xs
        hi /= xs
        xg /= xs
        x0 = np.clip(x0, lbx, ubx)
        t0 = time.perf_counter()
        with native_solver():  # one IPOPT at a time per process; stats() is the last call's
            sol = self.solver(x0=x0, lbx=lbx, ubx=ubx, lbg=self.lbg, ubg=self.ubg, p=par)
            st = self.solver.stats()
        dt = time.perf_counter() - t0
        w = np.array(sol["x"]).ravel()
        lam_g = np.array(sol["lam_g"]).ravel()
        p_tilde = w[:n_p]
        return NLPResult(
            p=p_tilde * ps,
            x=list(w[n_p:].reshape(n_sc, n_nodes + 1, nx) * xs),
            node_times=np.array(self.node_time_fn(p_tilde, ps, data.limit)).ravel(),
            lam_dyn=[lam_g[rows] / xs for rows in self._dyn_rows],
            success=bool(st.get("success", False)),
            return_status=str(st.get("return_status", "unknown")),
            iterations=int(st.get("iter_count", -1)),
            solve_time_s=dt,
        )

    def schedule_values(self, p: np.ndarray, p_scale: np.ndarray,
                        limit: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        d, ua, ub = self.schedule_fn(p / p_scale, p_scale, limit)
        return np.array(d).ravel(), np.array(ua).ravel(), np.array(ub).ravel()


def eliminated(F: ca.Function) -> ca.Function:
    """An SX Function with its common subexpressions eliminated (``casadi.cse``): the same values.

    The RK4 interval of the nonlinear slider-crank (4 substeps, robust order 1) drops from 2258 to
    1688 SX operations (the Lagrange-derived acceleration repeats ``sin``/``cos`` of the rod angle),
    and every derivative CasADi builds from it is smaller in proportion.
    """
    if not F.is_a("SXFunction"):
        return F
    args = F.sx_in()
    return ca.Function(F.name(), args, [ca.cse(e) for e in F.call(args)], F.name_in(), F.name_out())


def h_max_bucket(t: float) -> float:
    """Round an upper bound on a step up to a power of two (keeps the cache key stable)."""
    return 2.0 ** math.ceil(math.log2(max(t, 1e-9)))
