"""The orchestrator: the one path from a request to an immutable :class:`~wb_ocp.solution.Solution`.

``solve`` (a plant and a move), ``solve_problem`` (a :class:`~wb_ocp.ocp.problem.Problem`, e.g. a
TOML file: the one place a problem is unpacked) and ``resolve`` (a fast re-solve of a nearby move by
the front end's own method) all come through here, and only here:

1. the front end is looked up in the registry (:mod:`wb_ocp.front_ends`) and built from its options;
2. a warm start (a :class:`Solution` or a solution file) is loaded and handed to the front end's
   ``seed`` -- only when it was designed by the same front end, for a move in the same direction;
3. :func:`~wb_ocp.ocp.context.make_context` validates the request and resolves plants, scenarios,
   boundary states and constraints; built solvers come from the one cache (:mod:`wb_ocp.ocp.cache`);
4. the front end designs; the :class:`Solution` is built once, with the timing and how it was asked for.

The bond cycle (:func:`wb_ocp.cycle.solve_cycle`) and parameter sweeps (:func:`wb_ocp.sweep.sweep`)
are entry points of this layer too: they call :func:`solve_problem` for every move.
"""

from __future__ import annotations

import dataclasses
import functools
import json
import os
import time
from typing import Any

from .errors import ProblemError
from .front_ends import FrontEndResult, front_end_class, get_front_end
from .io import load_solution
from .ocp.context import DesignContext, make_context
from .ocp.problem import Move, Problem, SolverOptions
from .ocp.transcription import MultipleShooting
from .plants import from_spec
from .plants.base import Plant
from .solution import Solution
from .threads import limit_blas_threads

__all__ = ["solve", "solve_problem", "resolve", "load_warm_start"]


def load_warm_start(warm_start: Any) -> Solution | None:
    """``None``, a :class:`Solution`, or a path to a solution file (loaded and validated)."""
    if warm_start is None or isinstance(warm_start, Solution):
        return warm_start
    if isinstance(warm_start, (str, os.PathLike)):
        return load_solution(warm_start)
    raise ProblemError(f"warm_start: expected a Solution or a solution file path, got {type(warm_start).__name__}")


def _solution(fe: Any, res: FrontEndResult, move: Move, scenarios: list[Plant], stats: dict[str, Any],
              problem: dict[str, Any]) -> Solution:
    """The one place a :class:`Solution` is built (``scenarios[0]`` is the design plant)."""
    return Solution(
        status=res.status, command=res.command, move=move, plant_spec=scenarios[0].spec(), front_end=fe.name,
        front_end_options=fe.options(), decision=res.decision, node_times_s=res.node_times_s,
        node_states=res.node_states, scenario_specs=[p.spec() for p in scenarios], stats=stats,
        checks=dict(res.checks), problem=problem,
    )


@functools.lru_cache(maxsize=16)
def _nominal_plant(spec_json: str) -> Plant:
    """The nominal (robust order 0) plant of a design plant's spec, one object per spec and process: its ODE
    and the verification's DOP853 step are built once, not once per move (~2 ms a move of the bond cycle)."""
    return from_spec({**json.loads(spec_json), "robust_order": 0})


def _verify_on_grid(res: FrontEndResult, ctx: DesignContext) -> FrontEndResult:
    """Re-simulate a design at the drive rate with scipy (not its LP or RK4) on the nominal design plant:
    ``optimal`` only if the front end certified its minimum and the plant lands within the limits."""
    from .analysis.memo import evaluate_memo  # lazy: scipy.integrate is not needed to design (issue 11 item 4)

    spec = ctx.plant.spec()
    try:
        plant = _nominal_plant(json.dumps(spec, sort_keys=True))
    except TypeError:  # a spec that is not plain JSON (a user's plant): built for this move only
        plant = from_spec({**spec, "robust_order": 0})
    rep, _ = evaluate_memo(res.command, plant, target=ctx.move.end, limit=ctx.move.vibration_limit,
                           start=ctx.move.start)
    ok = rep.residual_vibration_m_s2 <= ctx.move.vibration_limit
    if not ctx.move.terminal_velocity:
        ok = ok and abs(rep.end_position_error) <= 1e-6 * max(ctx.move.amplitude, 1e-300) + 1e-9
    checks = {**res.checks}
    checks["drive_rate"] = {**checks.get("drive_rate", {}), "simulated_residual_m_s2": rep.residual_vibration_m_s2,
                            "simulated_end_position_error": rep.end_position_error,
                            "verified": bool(ok and res.status == "optimal")}
    return dataclasses.replace(res, status="optimal" if ok and res.status == "optimal" else "unverified",
                               checks=checks)


def _warm_start_fits(warm: Solution, front_end: str, ctx: DesignContext) -> str | None:
    """``None`` if ``warm`` may seed this design, else why it is ignored (the design is then solved cold,
    with every check of a cold solve). A seed from another front end, plant kind, robust order or state
    layout would start the design from another problem's extremal and could end on a wrong one (a
    linear-model solution seeding the nonlinear plant ended "optimal" at a longer time, fewer switches)."""
    spec, mine = warm.plant_spec, ctx.plant.spec()
    if warm.front_end != front_end:
        return f"ignored: designed by front end {warm.front_end!r}, not {front_end!r}; solved cold"
    if spec.get("kind") != mine.get("kind"):
        return f"ignored: designed on plant kind {spec.get('kind')!r}, not {mine.get('kind')!r}; solved cold"
    if int(spec.get("robust_order", 0)) != ctx.plant.robust_order:
        return (f"ignored: designed at robust order {spec.get('robust_order', 0)}, not {ctx.plant.robust_order}; "
                "solved cold")
    if bool(spec.get("amplifier_lag", False)) != bool(mine.get("amplifier_lag", False)):
        return "ignored: designed with another amplifier-lag model; solved cold"
    return None


@limit_blas_threads  # one BLAS thread around the solve unless the user chose (wb_ocp.threads)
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
    robustness: Any = None,
    **front_end_options: Any,
) -> Solution:
    """Design the minimum-time command of ``move`` on ``plant``.

    Parameters
    ----------
    plant : design plant (e.g. ``LinearWireBonder(inertia_factor=1.08)``)
    move : :class:`Move`
    front_end : a front-end name (``"bang-bang"``, ``"ramped-sinusoid"``, ``"s-curve"``) or instance
    robust : extra copies of the flexible mode in series (thesis eq. 6.26; the thesis uses 1)
    scenarios : list of scale dicts (``{"omega_scale": 1.05}``) of extra plants sharing the command;
        with several plants every one must end within the vibration budget (``move.vibration_budget``,
        default ``SCENARIO_BUDGET_FRACTION * move.vibration_limit``), not exactly at rest
    transcription, solver : :class:`MultipleShooting` (default
        :func:`~wb_ocp.ocp.context.default_transcription`), :class:`SolverOptions`
    warm_start : a :class:`Solution` (or path to a solution file) to seed from
    drive_rate_hz : the drive's sample rate (Hz; sets ``move.drive_rate_hz``): design the sampled-data
        minimum time on its grid (:mod:`wb_ocp.front_ends.bang_bang.sampled`), re-simulated here
    robustness : a :class:`~wb_ocp.ocp.box.Box`: the residual must stay within its budget over the
        whole box (scenario exchange, :func:`wb_ocp.robustness.solve_box`); ``scenarios`` are then
        designed for from the start
    **front_end_options : passed to the front end when ``front_end`` is a name

    Returns
    -------
    Solution
    """
    if robustness is not None:
        from .robustness import solve_box

        return solve_box(plant, move, front_end, robustness, robust=robust, scenarios=scenarios,
                         transcription=transcription, solver=solver, warm_start=warm_start,
                         drive_rate_hz=drive_rate_hz, **front_end_options)
    wall = time.perf_counter()
    fe = get_front_end(front_end, **front_end_options)
    warm = load_warm_start(warm_start)
    if transcription is not None and not isinstance(transcription, MultipleShooting):
        raise ProblemError(f"transcription: expected a MultipleShooting, got {type(transcription).__name__}")
    if solver is not None and not isinstance(solver, SolverOptions):
        raise ProblemError(f"solver: expected a SolverOptions, got {type(solver).__name__}")
    if drive_rate_hz is not None and isinstance(move, Move):
        move = move.replace(drive_rate_hz=drive_rate_hz)
    ctx = make_context(plant, move, robust=robust, scenarios=scenarios, transcription=transcription, solver=solver)
    if ctx.move.drive_rate_hz is not None and not fe.samples_on_grid:
        raise ProblemError(f"move.drive_rate_hz: front end {fe.name!r} has no design on a drive's sample grid; "
                           "use front_end kind = \"bang-bang\" (the time-optimal problem on the grid), or drop "
                           "drive_rate_hz")
    warm_note = None
    if warm is not None:
        warm_note = _warm_start_fits(warm, fe.name, ctx)
        if warm_note is None:
            ctx.seed = fe.seed(ctx, warm)
            warm_note = "used" if ctx.seed is not None else "not usable by the front end: solved cold"
    res = fe.design(ctx)
    if ctx.move.drive_rate_hz is not None:
        res = _verify_on_grid(res, ctx)
    stats = ctx.stats(wall)
    if warm_note is not None:
        stats["warm_start"] = warm_note
    return _solution(fe, res, ctx.move, ctx.scenarios, stats,
                     {"robust": ctx.robust, "scenarios": [dict(s) for s in ctx.scenario_scales],
                      "transcription": dataclasses.asdict(ctx.transcription),
                      "solver": {"name": ctx.solver.name, "tol": ctx.solver.tol}})


def solve_problem(problem: Problem, *, warm_start: Any = None, **overrides: Any) -> Solution:
    """Solve a :class:`Problem` (e.g. a loaded TOML file); keyword ``overrides`` replace its fields
    (``front_end="s-curve"``, ``robust=2``, ``move=...``)."""
    if not isinstance(problem, Problem):
        raise ProblemError(f"problem: expected a wb_ocp Problem, got {type(problem).__name__}")
    try:
        p = dataclasses.replace(problem, **overrides) if overrides else problem
    except TypeError as exc:
        raise ProblemError(f"problem: {exc}") from None
    return solve(p.plant, p.move, p.front_end, robust=p.robust, scenarios=list(p.scenarios) or None,
                 transcription=p.transcription, solver=p.solver, warm_start=warm_start, robustness=p.robustness,
                 **p.front_end_options)


def resolve(solution: Any, plant: Plant | None = None, move: Move | None = None) -> Solution:
    """Re-solve ``solution`` for a nearby ``plant`` and/or ``move`` by its front end's fast method
    (bang-bang: Newton steps on the switch times, :mod:`wb_ocp.front_ends.bang_bang.newton`).

    ``plant`` is the new nominal plant (the solution's robust order is added; default: the solution's
    design plant); ``move`` the new move (default: the solution's). ``solution`` may be a file path.
    """
    wall = time.perf_counter()
    sol = load_warm_start(solution)
    if sol is None:
        raise ProblemError("resolve: expected a Solution or a solution file path, got None")
    if plant is not None and not isinstance(plant, Plant):
        raise ProblemError(f"plant: expected a wb_ocp Plant, got {type(plant).__name__}")
    if move is not None and not isinstance(move, Move):
        raise ProblemError(f"move: expected a wb_ocp Move, got {type(move).__name__}")
    robust = int(sol.plant_spec.get("robust_order", 0))
    design = sol.design_plant() if plant is None else plant.robustified(robust)
    move = sol.move if move is None else move
    fe = front_end_class(sol.front_end, "solution.front_end")(**sol.front_end_options)
    res = fe.resolve(sol, design, move)
    return _solution(fe, res, move, [design], {**res.stats, "solve_time_s": time.perf_counter() - wall},
                     dict(sol.problem))
