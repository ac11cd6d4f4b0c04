"""The report of a designed move: the README's ``--json`` keys plus its evaluation on a plant (CLI ``--json``)."""

from __future__ import annotations

from typing import Any

from ..plants import from_spec
from ..plants.base import Plant
from .vibration import end_tolerances, end_verdict, evaluate


def nominal_plant(sol: Any) -> Plant:
    """The solution's design plant without the fictitious robust copies."""
    return from_spec({**sol.plant_spec, "robust_order": 0})


def solution_report(sol: Any, plant: Plant | None = None, *, position_tol: float | None = None,
                    velocity_tol: float | None = None) -> dict[str, Any]:
    """Summary of ``sol`` evaluated on ``plant`` (default: its nominal design plant), with the simulation's
    own verdict.

    Keys: status (the design's, also ``design_status``), move_time_s, switch_times_s, peak_torque_Nm,
    residual_vibration_m_s2, percentage_residual, settling_time_s, end_position_error, end_velocity,
    solve_time_s, iterations, front_end, plant, evaluation_plant, and the verdict on ``plant``
    (:func:`~wb_ocp.analysis.vibration.end_verdict`, the drive table's rule): ``within_limit`` (residual
    within the limit and ``|end_position_error| <= position_tol``), ``at_rest`` (that, and the end velocity
    within ``velocity_tol`` of the move's), ``position_tol``, ``velocity_tol``.

    Parameters
    ----------
    position_tol : end-position tolerance (plant position units); default ``1e-4 * |end - start|``
    velocity_tol : end-velocity tolerance of ``at_rest``; default ``1e-3 * |end - start| / move_time``

    Raises
    ------
    ProblemError
        An evaluation plant of another position unit or state layout than the design plant's, or a bad tolerance.
    """
    plant = plant or nominal_plant(sol)
    ptol, vtol = end_tolerances(sol.move, sol.command.duration_s, position_tol, velocity_tol)
    rep, _ = evaluate(sol, plant)
    out, d = sol.summary(), rep.to_dict()
    out.update({k: d[k] for k in ("residual_vibration_m_s2", "percentage_residual", "settling_time_s",
                                  "end_position_error", "end_velocity", "vibration_limit_m_s2")})
    within, at_rest = end_verdict(rep.residual_vibration_m_s2, rep.end_position_error, rep.end_velocity,
                                  rep.vibration_limit_m_s2, ptol, vtol, sol.move.terminal_velocity or 0.0)
    out.update({"design_status": out.get("status"), "within_limit": within, "at_rest": at_rest,
                "position_tol": ptol, "velocity_tol": vtol})
    out["evaluation_plant"] = plant.spec().get("kind")
    return out
