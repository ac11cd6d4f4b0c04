"""The report of a designed move: SPEC 7 keys plus evaluation on a plant (CLI ``--json``)."""

from __future__ import annotations

from typing import Any

from ..plants import from_spec
from ..plants.base import Plant
from .vibration import evaluate


def nominal_plant(sol: Any) -> Plant:
    """The solution's design plant without the fictitious robust copies."""
    return from_spec({**sol.plant_spec, "robust_order": 0})


def solution_report(sol: Any, plant: Plant | None = None) -> dict[str, Any]:
    """Summary of ``sol`` evaluated on ``plant`` (default: its nominal design plant).

    Keys: status, move_time_s, switch_times_s, peak_torque_Nm, residual_vibration_m_s2,
    percentage_residual, settling_time_s, end_position_error, solve_time_s, iterations,
    front_end, plant, evaluation_plant, within_limit.
    """
    plant = plant or nominal_plant(sol)
    rep, _ = evaluate(sol, plant)
    out, d = sol.summary(), rep.to_dict()
    out.update({k: d[k] for k in ("residual_vibration_m_s2", "percentage_residual", "settling_time_s",
                                  "end_position_error", "end_velocity", "vibration_limit_m_s2", "within_limit")})
    out["evaluation_plant"] = plant.spec().get("kind")
    return out
