"""The design context: what every front end needs to design one move, resolved once.

:class:`DesignContext` holds the design plant (robust copies added), the plant scenarios sharing
one command, boundary states, the constraints, the rigid-body lower bound, scaling, and access to
the cached multiple-shooting solvers (:mod:`wb_ocp.ocp.cache`). :func:`make_context` validates a
request and builds it; the orchestrator (:mod:`wb_ocp.design`) hands it to a front end.
"""

from __future__ import annotations

import dataclasses
import logging
import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ..baselines.rigid_body import RigidBangBang, time_between_states, time_from_amplitude
from ..errors import InfeasibleMoveError, ProblemError, SolveError
from ..plants.base import Plant
from .cache import CACHE, structure_key
from .constraints import Constraint, end_constraints
from .problem import Move, SolverOptions, boundary_states, end_input, validate_scenarios
from .transcription import (
    FrontEndNLP,
    MultipleShooting,
    NLPData,
    NLPResult,
    ShootingTranscription,
    h_max_bucket,
)

log = logging.getLogger(__name__)

#: Move-time search box: from ``T_MIN_FACTOR`` times the rigid-body bound to ``T_MAX_FACTOR`` times the
#: plant's slowest own time scale for the move (:func:`move_time_scales`).
T_MIN_FACTOR = 0.5
T_MAX_FACTOR = 20.0
#: A move that starts or ends in motion can be much shorter than the rest-to-rest rigid bound: its
#: lower end of the box is this much lower still.
MOVING_T_MIN_FACTOR = 1e-3
#: Residual-vibration budget of a multi-scenario design without an explicit ``vibration_budget``,
#: as a fraction of the move's ``vibration_limit``.
SCENARIO_BUDGET_FRACTION = 0.8
#: Shooting nodes per segment (bang-bang arc) on non-LTI plants when no transcription is given:
#: with 4 RK4 substeps each, 48 steps per arc re-simulate to within 0.1 m/s^2 (benchmarks/bench_nonlinear.py).
NONLINEAR_NODES_PER_SEGMENT = 12
#: Scales that move a scenario's rigid body: under one command it ends off the target (free rigid end).
RIGID_SCALE_KEYS = ("inertia_scale", "damping_scale")


def default_transcription(plant: Plant, transcription: MultipleShooting | None = None) -> MultipleShooting:
    """The transcription to use on ``plant``, starting from ``transcription`` (or the defaults).

    LTI arcs are integrated exactly, so they get one node per segment whatever was asked for;
    non-LTI plants get ``NONLINEAR_NODES_PER_SEGMENT`` RK4 nodes per segment unless more than one
    was asked for (one node per arc is far too coarse there: it re-simulates off by hundreds of
    m/s^2). The one home of this rule: problem files, the CLI and cycles call it.
    """
    tr = transcription or MultipleShooting()
    m = 1 if plant.is_lti else tr.nodes_per_segment if tr.nodes_per_segment > 1 else NONLINEAR_NODES_PER_SEGMENT
    return tr if m == tr.nodes_per_segment else dataclasses.replace(tr, nodes_per_segment=m)


@dataclass
class DesignContext:
    """Everything a front end needs to design one move.

    Attributes
    ----------
    plant : nominal design plant (robust copies included)
    scenarios : design plants sharing the command (``scenarios[0] is plant``)
    move : the move
    x_start, x_end : per-scenario boundary states
    rigid : rigid-body bang-bang of the move on the nominal plant (lower bound, guess)
    transcription, solver : settings
    seed : what the front end's ``seed`` took from a warm start (the orchestrator sets it), or None
    """

    plant: Plant
    scenarios: list[Plant]
    move: Move
    x_start: list[np.ndarray]
    x_end: list[np.ndarray]
    rigid: RigidBangBang
    transcription: MultipleShooting
    solver: SolverOptions
    seed: Any = None
    robust: int = 0
    scenario_scales: tuple[dict[str, float], ...] = ()
    #: guess of the move time (the rigid body between the boundary states) and the slowest time scale of
    #: the plant for this move (that guess, the rigid bound, the flexible modes' periods): :func:`move_time_scales`
    guess_time_s: float = 0.0
    time_scale_s: float = 0.0
    at_rest: bool = True
    #: per scenario: its rigid body may end elsewhere (an inertia or damping error; budget designs only)
    free_rigid_end: tuple[bool, ...] = ()
    #: per scenario: its rigid body lands with the nominal's (:attr:`EndWithinBudget.implied_rigid`)
    implied_rigid_end: tuple[bool, ...] = ()
    build_time_s: float = 0.0
    solve_log: list[dict[str, Any]] = field(default_factory=list)

    @property
    def limit(self) -> float:
        return self.move.design_torque_limit

    @property
    def end_mode(self) -> str:
        return "budget" if self.move.vibration_budget is not None else "rest"

    @property
    def t_bounds(self) -> tuple[float, float]:
        t_rigid = self.rigid.move_time_s
        lo = T_MIN_FACTOR * t_rigid * (1.0 if self.at_rest else MOVING_T_MIN_FACTOR)
        return lo, T_MAX_FACTOR * max(t_rigid, self.time_scale_s)

    @property
    def t_guess(self) -> float:
        """First guess of the move time: the rigid body between the boundary states (rest to rest: the bound)."""
        return self.guess_time_s if self.guess_time_s > 0 else self.rigid.move_time_s

    def constraints(self) -> list[Constraint]:
        """Path and terminal constraints of this design (:func:`~wb_ocp.ocp.constraints.end_constraints`)."""
        return end_constraints(self.x_end if self.end_mode == "budget" else None, self.free_rigid_end,
                               self.implied_rigid_end)

    @property
    def hold_after(self) -> float:
        return end_input(self.plant, self.move)

    @property
    def hold_before(self) -> float:
        return self.plant.hold_input(self.move.start)

    def transcription_for(self, fe: FrontEndNLP, n_segments: int,
                          nodes_per_segment: int | None = None) -> ShootingTranscription:
        """The cached transcription for this structure, built on first use."""
        tr = self.transcription
        if nodes_per_segment is not None and nodes_per_segment != tr.nodes_per_segment:
            tr = dataclasses.replace(tr, nodes_per_segment=nodes_per_segment)
        h_max = h_max_bucket(self.t_bounds[1])
        constraints = self.constraints()
        key = structure_key(
            [p.spec() for p in self.scenarios], fe.structure_key, n_segments, tr.nodes_per_segment,
            tr.substeps, tr.graph, tr.map_parallelization, [c.key for c in constraints], self.solver.name,
            self.solver.tol, self.solver.max_iter, self.solver.print_level, sorted(self.solver.options.items()),
            h_max,
            # non-LTI budget constraints are linearised at the target: part of the structure
            [np.round(x, 12).tolist() for x in self.x_end]
            if self.end_mode == "budget" and not all(p.is_lti for p in self.scenarios) else None,
        )

        def build() -> ShootingTranscription:
            t0 = time.perf_counter()
            st = ShootingTranscription(self.scenarios, fe, tr, n_segments, constraints, self.solver, h_max)
            self.build_time_s += time.perf_counter() - t0
            return st

        return CACHE.get(("nlp", key), build)

    def state_scale(self, guesses: list[np.ndarray]) -> np.ndarray:
        """Per-state scale for the NLP: the largest magnitude over guesses and boundaries."""
        stack = np.vstack([np.abs(g) for g in guesses] + [np.abs(x)[None] for x in self.x_start + self.x_end])
        s = stack.max(axis=0)
        floor = 1e-6 * max(s.max(), 1e-12)
        return np.maximum(s, floor)

    def propagate(self, tr: ShootingTranscription, durations: np.ndarray, u_start: np.ndarray,
                  u_end: np.ndarray) -> list[np.ndarray]:
        """Node states of every scenario under a schedule, by the transcription's own stepper."""
        return [propagate_nodes(pl, tr, durations, u_start, u_end, x0) for pl, x0 in zip(self.scenarios, self.x_start)]

    def nlp_data(self, tr: ShootingTranscription, schedule: tuple[np.ndarray, np.ndarray, np.ndarray],
                 **data: Any) -> NLPData:
        """:class:`NLPData` of this move: ``data`` (``p0``, bounds, ``p_scale``, ``t_scale``), the limit, boundary
        states and budget, and node guesses propagated under ``schedule = (durations, u_start, u_end)``
        (they also set the state scale)."""
        guesses = self.propagate(tr, *schedule)
        return NLPData(limit=self.limit, x_start=self.x_start, x_end=self.x_end, x_guess=guesses,
                       x_scale=self.state_scale(guesses), budget=self.move.vibration_budget or 0.0, **data)

    def run(self, tr: ShootingTranscription, data: NLPData, stage: str, failure: str | None = None) -> NLPResult:
        """Solve one stage and log it; with a ``failure`` message, an unsuccessful solve is a :class:`SolveError`."""
        res = tr.solve(data)
        self.solve_log.append({"stage": stage, "iterations": res.iterations, "solve_time_s": res.solve_time_s,
                               "return_status": res.return_status, "success": res.success})
        log.info("%s: %s after %d iterations (%.3f s)", stage, res.return_status, res.iterations, res.solve_time_s)
        if failure is not None and not res.success:
            raise SolveError(f"{failure}: {res.return_status}", res.return_status)
        return res

    def stats(self, wall_start: float) -> dict[str, Any]:
        return {
            "iterations": sum(s["iterations"] for s in self.solve_log),
            "solve_time_s": time.perf_counter() - wall_start,
            "nlp_time_s": sum(s["solve_time_s"] for s in self.solve_log),
            "build_time_s": self.build_time_s,
            "return_status": self.solve_log[-1]["return_status"] if self.solve_log else "none",
            "stages": list(self.solve_log),
            # the solvers that ran, in order: an NLP stage is the NLP solver's; the LP and Newton stages
            # of the bang-bang front end say their own ("highs", "newton")
            "solver": ", ".join(dict.fromkeys(s.get("solver", self.solver.name) for s in self.solve_log))
                      or self.solver.name,
        }


def propagate_nodes(plant: Plant, tr: ShootingTranscription, durations: np.ndarray, u_start: np.ndarray,
                    u_end: np.ndarray, x0: np.ndarray) -> np.ndarray:
    """Node states ``(n_nodes+1, nx)`` of ``plant`` under a schedule (numeric evaluation)."""
    F = _numeric_stepper(plant, tr)
    m = tr.m
    X = [np.asarray(x0, float)]
    for k in range(tr.n_nodes):
        j = k // m
        i = k - j * m
        h = durations[j] / m
        ua = u_start[j] + (u_end[j] - u_start[j]) * (i / m)
        ub = u_start[j] + (u_end[j] - u_start[j]) * ((i + 1) / m)
        X.append(np.array(F(X[-1], ua, ub, max(h, 1e-300))).ravel())
    return np.array(X)


def _numeric_stepper(plant: Plant, tr: ShootingTranscription) -> Any:
    # keyed by the plant's spec, not id(plant): ids of collected plants are reused, which handed a
    # new plant (even one with another state count) the stepper of an old one
    key = ("stepper", structure_key(plant.spec()), tr.hold, tr.tr.substeps, tr.h_max)
    return CACHE.get(key, lambda: plant.discretize(tr.hold, tr.tr.substeps, tr.h_max))


def make_context(
    plant: Plant,
    move: Move,
    *,
    robust: int = 0,
    scenarios: Any = None,
    transcription: MultipleShooting | None = None,
    solver: SolverOptions | None = None,
) -> DesignContext:
    """Resolve a design problem (validation included) into a :class:`DesignContext`."""
    if not isinstance(plant, Plant):
        raise ProblemError(f"plant: expected a wb_ocp Plant, got {type(plant).__name__}")
    if not isinstance(move, Move):
        raise ProblemError(f"move: expected a wb_ocp Move, got {type(move).__name__}")
    plant.check_position(move.start, "move.start")
    plant.check_position(move.end, "move.end")
    design = plant.design_plant(robust)
    scales = validate_scenarios(scenarios)
    kept = [sc for sc in scales if any(v != 1.0 for v in sc.values())]
    plants = [design] + [design.scaled(**sc) for sc in kept]
    free_rigid = (False,) + tuple(any(sc.get(k, 1.0) != 1.0 for k in RIGID_SCALE_KEYS) for sc in kept)
    implied_rigid = (False,) + tuple(design.series_modes and not f for f in free_rigid[1:])
    if len(plants) > 1 and move.vibration_budget is None:
        # several scenarios cannot all end exactly at rest under one command without a much
        # longer move: each must end within the vibration limit instead (with a margin for
        # the linearised budget constraint and the integrator)
        move = move.replace(vibration_budget=SCENARIO_BUDGET_FRACTION * move.vibration_limit)
    x_start, x_end = (list(x) for x in zip(*(boundary_states(p, move) for p in plants)))
    rb = plant.rigid_body()
    if move.amplitude == 0.0:
        raise InfeasibleMoveError("move: zero amplitude")
    rigid = time_from_amplitude(move.amplitude, move.design_torque_limit, rb.inertia, rb.damping)
    guess, scale, at_rest = move_time_scales(design, move, x_start[0], x_end[0], rigid)
    return DesignContext(
        plant=design, scenarios=plants, move=move, x_start=x_start, x_end=x_end, rigid=rigid,
        transcription=default_transcription(plant, transcription), solver=solver or SolverOptions(),
        robust=robust, scenario_scales=scales, guess_time_s=guess, time_scale_s=scale, at_rest=at_rest,
        free_rigid_end=free_rigid if any(free_rigid) else (),
        implied_rigid_end=implied_rigid if any(implied_rigid) else (),
    )


def move_time_scales(plant: Plant, move: Move, x_start: np.ndarray, x_end: np.ndarray,
                     rigid: RigidBangBang) -> tuple[float, float, bool]:
    """``(guess, scale, at_rest)`` of a move's time from the plant's own time scales.

    ``guess``: the rigid body between the boundary states' positions and velocities
    (:func:`~wb_ocp.baselines.rigid_body.time_between_states`; the rigid bound when both are at rest);
    ``scale``: the largest of the guess, the rigid bound and the flexible modes' periods (a mode of
    seconds on a move the rigid body makes in milliseconds); ``at_rest``: both ends at rest.
    """
    t_rigid = rigid.move_time_s
    pi = plant.position_index
    v_unit = move.amplitude / t_rigid  # velocities below 1e-9 of the move's mean speed are rest
    # LTI: xdot = A x directly (plant.ode builds a CasADi Function, ~1 ms for every new robust copy)
    v = [float((plant.A @ x)[pi] if plant.is_lti else np.asarray(plant.ode(x, 0.0)).ravel()[pi])
         for x in (x_start, x_end)]
    v = [vi if abs(vi) > 1e-9 * v_unit else 0.0 for vi in v]
    at_rest = v[0] == 0.0 and v[1] == 0.0
    guess = t_rigid
    if not at_rest:
        t = time_between_states(float(x_start[pi]), float(x_end[pi]), v[0], v[1], rigid.torque_limit,
                                rigid.inertia, rigid.damping)
        guess = t if np.isfinite(t) and t > 0 else t_rigid
    periods = [2 * np.pi / w for w, _ in plant.flexible_modes() if w > 0]
    return guess, float(max([t_rigid, guess, *periods])), at_rest
