"""``solve``: from a plant and a move to a :class:`~wb_ocp.solution.Solution`.

:class:`DesignContext` resolves what every front end needs once: the design plant
(robust copies added), the plant scenarios sharing one command, boundary states, the
rigid-body lower bound, scaling, and access to the cached multiple-shooting solvers.
"""

from __future__ import annotations

import dataclasses
import logging
import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ..baselines.rigid_body import RigidBangBang, time_from_amplitude
from ..errors import InfeasibleMoveError, ProblemError
from ..plants.base import Plant
from .problem import Move, SolverOptions, boundary_states, validate_scenarios
from .transcription import (
    SOLVER_CACHE,
    FrontEndNLP,
    MultipleShooting,
    NLPData,
    NLPResult,
    ShootingTranscription,
    h_max_bucket,
    structure_key,
)

log = logging.getLogger(__name__)

#: Move-time search box relative to the rigid-body bound.
T_MIN_FACTOR = 0.5
T_MAX_FACTOR = 20.0
#: Residual-vibration budget of a multi-scenario design without an explicit ``vibration_budget``,
#: as a fraction of the move's ``vibration_limit``.
SCENARIO_BUDGET_FRACTION = 0.8
#: Shooting nodes per segment (bang-bang arc) on non-LTI plants when no transcription is given:
#: with 4 RK4 substeps each, 48 steps per arc re-simulate to within 0.1 m/s^2 (benchmarks/bench_nonlinear.py).
NONLINEAR_NODES_PER_SEGMENT = 12


def default_transcription(plant: Plant, transcription: MultipleShooting | None = None) -> MultipleShooting:
    """The transcription to use on ``plant``, starting from ``transcription`` (or the defaults).

    LTI arcs are integrated exactly, so they get one node per segment whatever was asked for;
    non-LTI plants get ``NONLINEAR_NODES_PER_SEGMENT`` RK4 nodes per segment unless more than one
    was asked for (one node per arc is far too coarse there: it re-simulates off by hundreds of
    m/s^2). The one home of this rule: problem files, the CLI and cycles call it.
    """
    import dataclasses as _dc

    from ..plants.lti import LTIPlant

    tr = transcription or MultipleShooting()
    if isinstance(plant, LTIPlant):
        return _dc.replace(tr, nodes_per_segment=1) if tr.nodes_per_segment != 1 else tr
    if tr.nodes_per_segment == 1:
        return _dc.replace(tr, nodes_per_segment=NONLINEAR_NODES_PER_SEGMENT)
    return tr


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
    warm_start : a previous :class:`~wb_ocp.solution.Solution` to seed from, or None
    """

    plant: Plant
    scenarios: list[Plant]
    move: Move
    x_start: list[np.ndarray]
    x_end: list[np.ndarray]
    rigid: RigidBangBang
    transcription: MultipleShooting
    solver: SolverOptions
    warm_start: Any = None
    robust: int = 0
    scenario_scales: tuple[dict[str, float], ...] = ()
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
        return T_MIN_FACTOR * self.rigid.move_time_s, T_MAX_FACTOR * self.rigid.move_time_s

    @property
    def hold_after(self) -> float:
        if self.move.terminal_velocity:
            return self.plant.moving_input(self.move.end, self.move.terminal_velocity)
        return self.plant.hold_input(self.move.end)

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
        budget_targets = self.x_end if self.end_mode == "budget" else None
        key = structure_key(
            [p.spec() for p in self.scenarios], fe.structure_key, n_segments, tr.nodes_per_segment,
            tr.substeps, tr.graph, tr.map_parallelization, self.end_mode, self.solver.name, self.solver.tol,
            self.solver.max_iter, self.solver.print_level, sorted(self.solver.options.items()), h_max,
            # non-LTI budget constraints are linearised at the target: part of the structure
            [np.round(x, 12).tolist() for x in budget_targets]
            if budget_targets and not _all_lti(self.scenarios) else None,
        )

        def build() -> ShootingTranscription:
            t0 = time.perf_counter()
            st = ShootingTranscription(
                self.scenarios, fe, tr, n_segments, self.end_mode, self.solver, h_max,
                budget_targets=budget_targets,
            )
            self.build_time_s += time.perf_counter() - t0
            return st

        return SOLVER_CACHE.get(key, build)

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

    def run(self, tr: ShootingTranscription, data: NLPData, stage: str) -> NLPResult:
        res = tr.solve(data)
        self.solve_log.append({"stage": stage, "iterations": res.iterations, "solve_time_s": res.solve_time_s,
                               "return_status": res.return_status, "success": res.success})
        log.info("%s: %s after %d iterations (%.3f s)", stage, res.return_status, res.iterations, res.solve_time_s)
        return res

    def stats(self, wall_start: float) -> dict[str, Any]:
        return {
            "iterations": sum(s["iterations"] for s in self.solve_log),
            "solve_time_s": time.perf_counter() - wall_start,
            "nlp_time_s": sum(s["solve_time_s"] for s in self.solve_log),
            "build_time_s": self.build_time_s,
            "return_status": self.solve_log[-1]["return_status"] if self.solve_log else "none",
            "stages": list(self.solve_log),
            "solver": self.solver.name,
        }


def _all_lti(plants: list[Plant]) -> bool:
    from ..plants.lti import LTIPlant

    return all(isinstance(p, LTIPlant) for p in plants)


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


_STEPPERS: dict[tuple[str, str, int, float], Any] = {}
_STEPPERS_MAX = 256


def _numeric_stepper(plant: Plant, tr: ShootingTranscription) -> Any:
    # keyed by the plant's spec, not id(plant): ids of collected plants are reused, which handed a
    # new plant (even one with another state count) the stepper of an old one
    key = (structure_key(plant.spec()), tr.hold, tr.tr.substeps, tr.h_max)
    if key not in _STEPPERS:
        if len(_STEPPERS) >= _STEPPERS_MAX:
            _STEPPERS.clear()
        _STEPPERS[key] = plant.discretize(tr.hold, tr.tr.substeps, tr.h_max)
    return _STEPPERS[key]


def make_context(
    plant: Plant,
    move: Move,
    *,
    robust: int = 0,
    scenarios: Any = None,
    transcription: MultipleShooting | None = None,
    solver: SolverOptions | None = None,
    warm_start: Any = None,
) -> DesignContext:
    """Resolve a design problem (validation included) into a :class:`DesignContext`."""
    if not isinstance(plant, Plant):
        raise ProblemError(f"plant: expected a wb_ocp Plant, got {type(plant).__name__}")
    if not isinstance(move, Move):
        raise ProblemError(f"move: expected a wb_ocp Move, got {type(move).__name__}")
    plant.check_position(move.start, "move.start")
    plant.check_position(move.end, "move.end")
    design = plant.robustified(robust)
    scales = validate_scenarios(scenarios)
    plants = [design] + [design.scaled(**sc) for sc in scales if any(v != 1.0 for v in sc.values())]
    if len(plants) > 1 and move.vibration_budget is None:
        # several scenarios cannot all end exactly at rest under one command without a much
        # longer move: each must end within the vibration limit instead (with a margin for
        # the linearised budget constraint and the integrator)
        move = move.replace(vibration_budget=SCENARIO_BUDGET_FRACTION * move.vibration_limit)
    transcription = default_transcription(plant, transcription)
    x_start, x_end = [], []
    for p in plants:
        a, b = boundary_states(p, move)
        x_start.append(a)
        x_end.append(b)
    rb = plant.rigid_body()
    if move.amplitude == 0.0:
        raise InfeasibleMoveError("move: zero amplitude")
    rigid = time_from_amplitude(move.amplitude, move.design_torque_limit, rb.inertia, rb.damping)
    return DesignContext(
        plant=design, scenarios=plants, move=move, x_start=x_start, x_end=x_end, rigid=rigid,
        transcription=transcription or MultipleShooting(), solver=solver or SolverOptions(),
        warm_start=warm_start, robust=robust, scenario_scales=scales,
    )


def solve(
    plant: Plant,
    move: Move,
    front_end: Any = "bang-bang",
    *,
    robust: int = 0,
    scenarios: Any = None,
    transcription: MultipleShooting | None = None,
    solver: SolverOptions | None = None,
    warm_start: Any = None,
    drive_rate_hz: float | None = None,
    **front_end_options: Any,
):
    """Design the minimum-time command of ``move`` on ``plant``.

    Parameters
    ----------
    plant : design plant (e.g. ``LinearWireBonder(inertia_factor=1.08)``)
    move : :class:`Move`
    front_end : a front-end name (``"bang-bang"``, ``"ramped-sinusoid"``, ``"s-curve"``) or instance
    robust : extra copies of the flexible mode in series (SPEC 3.2; the thesis uses 1)
    scenarios : list of scale dicts (``{"omega_scale": 1.05}``) of extra plants sharing the command;
        with several plants every one must end within the vibration budget (``move.vibration_budget``,
        default ``SCENARIO_BUDGET_FRACTION * move.vibration_limit``), not exactly at rest
    transcription, solver : :class:`MultipleShooting` (default :func:`default_transcription`), :class:`SolverOptions`
    warm_start : a :class:`~wb_ocp.solution.Solution` (or path to a solution file) to seed from
    drive_rate_hz : the drive's sample rate (Hz; sets ``move.drive_rate_hz``): design the sampled-data
        minimum time on its grid, seeded by the continuous optimum (:mod:`wb_ocp.ocp.sampled`)
    **front_end_options : passed to the front end when ``front_end`` is a name

    Returns
    -------
    Solution
    """
    from ..front_ends import get_front_end

    wall = time.perf_counter()
    fe = get_front_end(front_end, **front_end_options)
    if isinstance(warm_start, str) or hasattr(warm_start, "__fspath__"):
        from ..io import load_solution

        warm_start = load_solution(warm_start)
    if drive_rate_hz is not None:
        move = move.replace(drive_rate_hz=drive_rate_hz)
    ctx = make_context(plant, move, robust=robust, scenarios=scenarios, transcription=transcription,
                       solver=solver, warm_start=warm_start)
    if ctx.move.drive_rate_hz is not None:
        from .sampled import design_on_grid

        sol = design_on_grid(ctx, fe)
    else:
        sol = fe.design(ctx)
    sol.stats = ctx.stats(wall)
    sol.scenario_specs = [p.spec() for p in ctx.scenarios]
    sol.problem = {"robust": robust, "scenarios": [dict(s) for s in ctx.scenario_scales],
                   "transcription": vars(ctx.transcription).copy(),
                   "solver": {"name": ctx.solver.name, "tol": ctx.solver.tol}}
    return sol
