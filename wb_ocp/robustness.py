"""Minimum-time designs robust over a whole box of plant-parameter errors, by scenario exchange.

A :class:`~wb_ocp.ocp.box.Box` (e.g. omega +-5 %, J +-10 %, b +-10 %) is the specification: the
residual vibration must stay within the budget at **every** point of it. :func:`solve_box` meets it
by the exchange method of semi-infinite programming:

1. design on a small scenario set -- the nominal plant and the two omega edges
   (:meth:`Box.initial_scenarios`) -- every scenario ending within ``design_fraction`` of the budget
   (the scenario design of :func:`wb_ocp.solve`, :class:`~wb_ocp.ocp.constraints.EndWithinBudget`);
2. search the box for the worst residual of that command on the nominal plant
   (:func:`~wb_ocp.analysis.worst_case.worst_in_box`: a coarse grid, vectorised on LTI plants and on
   parameter families, then a local pattern search from the worst grid points);
3. if the worst is within ``budget * (1 + tol)``, stop; else add the worst point as a scenario (and
   up to ``points_per_exchange - 1`` other local maxima above the budget) and re-solve, warm-started
   from the last design. After ``max_exchanges`` additions it is a
   :class:`~wb_ocp.errors.SolveError` naming the worst point and its residual, never a result.

Every front end and plant works (the exchange only adds scenarios; the sub-designs are the ordinary
scenario designs, the amplifier lag and the drive-rate grid included). On the non-LTI plants each sample
count of a scenario design is decided by the min-peak LP over every scenario's end rows (the amplitude
circles as inscribed polygons: :mod:`~wb_ocp.front_ends.bang_bang.sequential`), not by IPOPT: the box cycle in
9.4 s instead of 216 s by IPOPT per N (``benchmarks/results/box_cycle.md``). On the slider crank the
per-step derivative blocks it differentiates with are one set per plant family
(:meth:`~wb_ocp.plants.base.Plant.parameter_family`): every scenario, move and exchange passes its values
(machine parameters and scales) to the same built (with ``WB_OCP_COMPILE=1``: compiled) Functions; the end
rows are built per scenario (its linearisation at the target) and cached.

If the search finds the worst point among the scenarios already designed for (the linearised end
constraint let it exceed the budget there), the scenarios' design budget is tightened by
:data:`TIGHTEN` instead.

The robust-order seed is an upper bound. Its worst residual over the box is searched as well; when it
is within the budget the seed is itself a box design, so the exchange can only improve on it: sampled
sub-designs search at most the seed's sample count (the bang-bang front end's ``max_samples``), a
failed sub-design is retried once from the seed's command, and if it fails again, the exchange does not
converge in ``max_exchanges`` or converges longer than the seed, the seed is the result
(``checks["box"]["result"] == "robust-order seed"``, with the ``reason``). The search is bounded and
the result never longer than the seed nor above the budget at the worst point found.
"""

from __future__ import annotations

import dataclasses
import logging
import time
from typing import Any

from .analysis.worst_case import worst_in_box
from .errors import InfeasibleMoveError, ProblemError, SolveError
from .front_ends import FrontEnd, front_end_class
from .ocp.box import Box
from .ocp.problem import Move, validate_scenarios
from .plants.base import Plant
from .solution import Solution

log = logging.getLogger(__name__)

#: Factor applied to the scenarios' design budget when the worst point is one of them already.
TIGHTEN = 0.9

__all__ = ["Box", "solve_box", "format_point", "box_summary"]


def format_point(point: dict[str, float]) -> str:
    """``omega x1.05, inertia x0.9`` (the scales of a box point)."""
    return ", ".join(f"{k.removesuffix('_scale')} x{v:.4g}" for k, v in point.items())


def box_summary(solution: Solution) -> dict[str, Any] | None:
    """The box design's report of ``solution`` (its ``checks["box"]``) for JSON output, or None:
    budget, scenarios used (the nominal one first), exchanges, worst point and residual found."""
    info = solution.checks.get("box")
    if not info:
        return None
    return {k: info[k] for k in ("budget_m_s2", "result", "reason", "n_scenarios", "exchanges", "worst_point",
                                 "worst_residual_m_s2", "scenarios", "seeded_by") if k in info}


def _same(a: dict[str, float], b: dict[str, float], keys: Any) -> bool:
    return all(abs(a.get(k, 1.0) - b.get(k, 1.0)) <= 1e-9 for k in keys)


def _sub_design(front_end: Any, options: dict[str, Any], max_samples: int | None) -> tuple[Any, dict[str, Any]]:
    """``(front_end, options)`` of the exchange's scenario designs: a sampled search bounded by ``max_samples``
    (the box-feasible seed's count; the smaller of it and the user's ``max_samples``), where the front end
    has that option (the bang-bang front end's sampled search)."""
    if max_samples is None:
        return front_end, options
    given = front_end.options() if isinstance(front_end, FrontEnd) else dict(options)
    cls = type(front_end) if isinstance(front_end, FrontEnd) else front_end_class(front_end)
    if "max_samples" not in {f.name for f in dataclasses.fields(cls.Options)}:
        return front_end, options
    bound = min(max_samples, given.get("max_samples") or max_samples)
    if isinstance(front_end, FrontEnd):
        return cls(**{**given, "max_samples": bound}), options
    return front_end, {**options, "max_samples": bound}


def _samples(sol: Solution | None) -> int | None:
    """The sample count of a drive-rate design (``decision.samples``), else None."""
    samples = getattr(getattr(sol, "decision", None), "samples", None)
    return None if samples is None else len(samples)


def solve_box(
    plant: Plant,
    move: Move,
    front_end: Any = "bang-bang",
    box: Box | None = None,
    *,
    robust: int = 0,
    scenarios: Any = None,
    warm_start: Any = None,
    **solve_options: Any,
) -> Solution:
    """Design ``move`` on ``plant`` so that the residual stays within ``box``'s budget over the whole box.

    The robust-order seed (:attr:`Box.seed_robust_order`, without a ``warm_start``) is searched over the
    box too. If its worst residual is within the budget it is a box-feasible design and bounds the
    exchange: a sampled sub-design never searches beyond the seed's sample count (the front end's
    ``max_samples``), and if a sub-design fails, the exchange does not converge in ``box.max_exchanges``,
    or its converged design is longer than the seed, the seed is returned
    (``checks["box"]["result"] == "robust-order seed"``, ``"reason"`` says why).

    Parameters
    ----------
    plant, move, front_end, robust : as for :func:`wb_ocp.solve` (``plant`` is the nominal plant; the box
        scales it, and the worst case is searched on it, robust copies excluded)
    box : the :class:`Box`
    scenarios : extra scale dicts designed for from the start (besides :meth:`Box.initial_scenarios`)
    warm_start : seed of the first design (later designs are seeded by the previous one)
    **solve_options : ``transcription``, ``solver``, ``drive_rate_hz`` and front-end options for
        :func:`wb_ocp.solve`

    Returns
    -------
    Solution
        The exchange's last design, or the robust-order seed; ``checks["box"]`` and ``stats["box"]`` hold
        the budget, ``result`` (``"exchange"`` | ``"robust-order seed"``) and ``reason``, the scenarios
        used, the worst point and residual of the returned design, the number of exchanges and the history.

    Raises
    ------
    SolveError
        Without a box-feasible seed: the worst residual is still above ``budget * (1 + tol)`` after
        ``box.max_exchanges`` exchanges (the message names the worst point and residual), or a
        sub-design failed. Never a design whose worst residual found over the box exceeds the budget.
    """
    from .design import solve

    if not isinstance(box, Box):
        raise ProblemError(f"robustness: expected a wb_ocp Box, got {type(box).__name__}")
    if not isinstance(move, Move):
        raise ProblemError(f"move: expected a wb_ocp Move, got {type(move).__name__}")
    wall = time.perf_counter()
    budget = box.budget_for(move)
    within = budget * (1.0 + box.tol)
    design_budget = box.design_fraction * budget
    keys = list(box.axes)
    scen = [dict(s) for s in validate_scenarios(scenarios)] + box.initial_scenarios()
    history: list[dict[str, Any]] = []
    search_time = 0.0
    warm = warm_start
    seeded_by = "warm start" if warm_start is not None else None
    fallback: tuple[Solution, Any] | None = None  # the box-feasible robust-order seed and its worst case
    seed_warm = None  # the seed as a warm start of the scenario designs
    if warm is None and box.seed_robust_order > robust:
        # a cold scenario design from the rigid guess often fails (IPOPT's iteration limit on the grid
        # stage); a robust-order design is insensitive to omega errors too and seeds it well
        try:
            seed = solve(plant, move, front_end, robust=box.seed_robust_order, **solve_options)
        except (SolveError, InfeasibleMoveError) as exc:
            log.info("box design: the robust-order seed failed (%s); solving cold", exc)
        else:
            warm = seed_warm = seed.replace(plant_spec={**seed.plant_spec, "robust_order": robust}, scenario_specs=[])
            t0 = time.perf_counter()
            seed_wc = worst_in_box(seed, plant, box, start=move.start)
            search_time += time.perf_counter() - t0
            ok = seed_wc.residual_m_s2 <= within
            seeded_by = (f"robust order {box.seed_robust_order} ({seed.move_time_s * 1e3:.4f} ms, worst "
                         f"{seed_wc.residual_m_s2:.4g} m/s^2 over the box: {'within' if ok else 'above'} the budget)")
            log.info("box design: seed %s", seeded_by)
            if ok:
                fallback = (seed, seed_wc)
    max_samples = _samples(fallback[0]) if fallback else None
    fe, options = _sub_design(front_end, solve_options, max_samples)
    exchanges = 0
    reason = None  # why the seed is returned (None: the exchange's design)
    converged = False
    while True:
        design_move = move.replace(vibration_budget=design_budget)
        try:
            sol = solve(plant, design_move, fe, robust=robust, scenarios=scen, warm_start=warm, **options)
        except (SolveError, InfeasibleMoveError) as exc:
            msg = f"box design, exchange {exchanges} ({len(scen) + 1} scenarios): {exc}"
            if seed_warm is not None and warm is not seed_warm:
                # the previous exchange's design seeded it: retry from the robust-order seed's command
                log.info("%s; retrying from the robust-order seed", msg)
                warm = seed_warm
                continue
            if fallback is None:
                raise SolveError(msg, getattr(exc, "status", "infeasible")) from None
            reason = msg
            break
        t0 = time.perf_counter()
        wc = worst_in_box(sol, plant, box, start=move.start)
        history.append({"exchange": exchanges, "scenarios": len(scen) + 1, "move_time_s": sol.move_time_s,
                        "design_budget_m_s2": design_budget, "status": sol.status,
                        "worst_point": dict(wc.point), "worst_residual_m_s2": wc.residual_m_s2,
                        "search_evaluations": wc.evaluations, "search_time_s": time.perf_counter() - t0})
        search_time += history[-1]["search_time_s"]
        log.info("box exchange %d: %.4f ms (%d scenarios, design %.1f s), worst %.3g m/s^2 at %s (search %.1f s)",
                 exchanges, sol.move_time_s * 1e3, len(scen) + 1, sol.solve_time_s, wc.residual_m_s2,
                 format_point(wc.point), history[-1]["search_time_s"])
        if wc.residual_m_s2 <= within:
            converged = True
            if fallback is not None and sol.move_time_s > fallback[0].move_time_s * (1 + 1e-12):
                reason = (f"the exchange converged at {sol.move_time_s * 1e3:.4f} ms, longer than the seed "
                          f"({fallback[0].move_time_s * 1e3:.4f} ms)")
            break
        if exchanges >= box.max_exchanges:
            msg = (f"box design did not converge in {box.max_exchanges} exchanges: worst residual "
                   f"{wc.residual_m_s2:.4g} m/s^2 > budget {budget:g} m/s^2 at {format_point(wc.point)} "
                   f"(move time {sol.move_time_s * 1e3:.4f} ms, {len(scen) + 1} scenarios)")
            if fallback is None:
                raise SolveError(msg, "box_not_converged")
            reason = msg
            break
        exchanges += 1
        if any(_same(wc.point, s, keys) for s in scen) or _same(wc.point, {}, keys):
            design_budget *= TIGHTEN  # the linearised end constraint let a designed scenario exceed the budget
        else:  # the worst point, and other local maxima over the budget (fewer re-solves)
            added = 0
            for pt, r in [(wc.point, wc.residual_m_s2)] + wc.local_maxima:
                if added < box.points_per_exchange and r > within and \
                        not any(_same(pt, s, keys) for s in scen) and not _same(pt, {}, keys):
                    scen.append(dict(pt))
                    added += 1
        warm = sol
    if reason is not None:  # the box-feasible seed: never longer, never above the budget
        sol, wc = fallback
        log.info("box design: returning the robust-order seed (%.4f ms, worst %.3g m/s^2): %s",
                 sol.move_time_s * 1e3, wc.residual_m_s2, reason)
    info = {
        "box": box.to_dict(), "budget_m_s2": budget, "design_budget_m_s2": design_budget,
        "result": "exchange" if reason is None else "robust-order seed", "reason": reason,
        "scenarios": [{}] + [dict(s) for s in scen], "n_scenarios": len(scen) + 1, "exchanges": exchanges,
        "worst_point": dict(wc.point), "worst_residual_m_s2": wc.residual_m_s2,
        "grid_worst_point": dict(wc.grid_worst_point), "grid_worst_m_s2": wc.grid_worst_m_s2,
        "search_method": wc.method, "converged": converged, "seeded_by": seeded_by, "max_samples": max_samples,
        "history": history,
    }
    stats = {**sol.stats, "box": {"exchanges": exchanges, "n_scenarios": len(scen) + 1,
                                  "wall_time_s": time.perf_counter() - wall, "search_time_s": search_time},
             "solve_time_s": time.perf_counter() - wall}
    problem = {**sol.problem, "box": box.to_dict()}
    return dataclasses.replace(sol, checks={**sol.checks, "box": info}, stats=stats, problem=problem)
