"""Residual vibration, percentage residual vibration and settling time (thesis 1.3, 7.2).

One home for the vibration metrics: every benchmark, test and CLI report uses these.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np

from ..errors import ProblemError
from ..plants.base import Plant
from .simulate import Trajectory, simulate

#: Default end-position tolerance of a verdict, as a fraction of the move's amplitude.
DEFAULT_POSITION_TOL = 1e-4
#: Default end-velocity tolerance of ``at_rest``, as a fraction of amplitude / move time.
DEFAULT_VELOCITY_TOL = 1e-3


def residual_vibration(traj: Trajectory) -> float:
    """max |tip acceleration| after the move ends (m/s^2)."""
    after = traj.t >= traj.move_end_s
    return float(np.max(np.abs(traj.tip[after]))) if after.any() else 0.0


def peak_tip_acceleration(traj: Trajectory) -> float:
    """max |tip acceleration| during the move (m/s^2)."""
    during = traj.t <= traj.move_end_s
    return float(np.max(np.abs(traj.tip[during])))


def percentage_residual(traj: Trajectory) -> float:
    """100 * residual / peak tip acceleration during the move."""
    peak = peak_tip_acceleration(traj)
    return 100.0 * residual_vibration(traj) / peak if peak > 0 else 0.0


def settling_time(traj: Trajectory, limit: float) -> float:
    """Time after the move end until |tip acceleration| stays below ``limit`` (s).

    ``inf`` if it has not settled by the end of the simulated window.
    """
    after = traj.t >= traj.move_end_s
    t, a = traj.t[after], np.abs(traj.tip[after])
    over = np.flatnonzero(a > limit)
    if over.size == 0:
        return 0.0
    if over[-1] == len(a) - 1:
        return float("inf")
    return float(t[over[-1] + 1] - traj.move_end_s)


@dataclass
class VibrationReport:
    """Evaluation of one command on one plant (SI units)."""

    residual_vibration_m_s2: float
    percentage_residual: float
    peak_tip_acceleration_m_s2: float
    settling_time_s: float
    end_position_error: float
    end_velocity: float
    peak_torque_Nm: float
    vibration_limit_m_s2: float
    plant: str

    @property
    def within_limit(self) -> bool:
        return self.residual_vibration_m_s2 <= self.vibration_limit_m_s2

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d["within_limit"] = self.within_limit
        return d


def end_tolerances(move: Any, move_time_s: float, position_tol: float | None = None,
                   velocity_tol: float | None = None) -> tuple[float, float]:
    """``(position_tol, velocity_tol)`` of a verdict on ``move``: the given ones (plant position units, and
    per second), else ``DEFAULT_POSITION_TOL * amplitude`` and ``DEFAULT_VELOCITY_TOL * amplitude / move_time_s``.

    Raises :class:`ProblemError` for a tolerance that is not a finite number >= 0.
    """
    amp = max(move.amplitude, 1e-300)
    ptol = DEFAULT_POSITION_TOL * amp if position_tol is None else position_tol
    vtol = DEFAULT_VELOCITY_TOL * amp / max(move_time_s, 1e-300) if velocity_tol is None else velocity_tol
    for k, v in (("position_tol", ptol), ("velocity_tol", vtol)):
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not (v >= 0 and math.isfinite(v)):
            raise ProblemError(f"{k}: must be a finite number >= 0, got {v!r}")
    return float(ptol), float(vtol)


def end_verdict(residual_m_s2: float, end_position_error: float, end_velocity: float, limit: float,
                position_tol: float, velocity_tol: float, target_velocity: float = 0.0) -> tuple[bool, bool]:
    """``(within_limit, at_rest)`` of a simulated move: the one rule of every verdict (drive table, simulation).

    ``within_limit``: residual <= ``limit`` and ``|end_position_error| <= position_tol``; ``at_rest``: that,
    and ``|end_velocity - target_velocity| <= velocity_tol``.
    """
    within = bool(residual_m_s2 <= limit and abs(end_position_error) <= position_tol)
    return within, bool(within and abs(end_velocity - target_velocity) <= velocity_tol)


def physical_states(plant: Plant) -> int:
    """States of ``plant`` before its fictitious robust copies and its input-lag state."""
    return plant.nx - 2 * plant.robust_order - (1 if plant.input_lag_s > 0 else 0)


def check_evaluation_plant(design: Plant, plant: Any, key: str = "evaluation plant") -> Plant:
    """``plant`` if a command designed on ``design`` can be judged on it, else :class:`ProblemError`.

    Refused: not a :class:`Plant`; another position unit (rad vs m); another position state; another
    number of physical states (robust copies and an amplifier lag excepted). Positions, end errors and
    tolerances would otherwise mix units or states.
    """
    if not isinstance(plant, Plant):
        raise ProblemError(f"{key}: expected a Plant, got {type(plant).__name__}")
    if design is None:
        return plant
    mine = (design.position_unit, design.position_index, physical_states(design))
    theirs = (plant.position_unit, plant.position_index, physical_states(plant))
    if mine != theirs:
        raise ProblemError(
            f"{key}: {plant.spec().get('kind', plant.name)!r} (position {plant.state_names[plant.position_index]!r} "
            f"in {plant.position_unit}, {theirs[2]} physical states) does not match the design plant "
            f"{design.spec().get('kind', design.name)!r} (position {design.state_names[design.position_index]!r} "
            f"in {design.position_unit}, {mine[2]} physical states); judge the command on a plant of the same "
            "kind of machine")
    return plant


def design_plant_of(command: Any) -> Plant | None:
    """The nominal design plant of a solution (anything with ``plant_spec``), else None."""
    spec = getattr(command, "plant_spec", None)
    if not isinstance(spec, dict):
        return None
    from ..plants import from_spec

    return from_spec({**spec, "robust_order": 0})


def evaluate(command: Any, plant: Plant, *, target: float | None = None, limit: float | None = None,
             start: float | None = None, after_s: float | None = None) -> tuple[VibrationReport, Trajectory]:
    """Simulate ``command`` on ``plant`` and report residual vibration, settling and end error.

    ``target``/``limit`` default to the solution's move end and vibration limit.

    Raises
    ------
    ProblemError
        ``plant`` is not a :class:`Plant`, or (for a solution) its position unit or state layout
        differs from the design plant's (:func:`check_evaluation_plant`).
    """
    check_evaluation_plant(design_plant_of(command), plant)
    move = getattr(command, "move", None)
    if target is None:
        target = move.end if move is not None else 0.0
    if limit is None:
        limit = move.vibration_limit if move is not None else 10.0
    traj = simulate(command, plant, start=start, after_s=after_s)
    xe = traj.at_end()
    pi = plant.position_index
    report = VibrationReport(
        residual_vibration_m_s2=residual_vibration(traj),
        percentage_residual=percentage_residual(traj),
        peak_tip_acceleration_m_s2=peak_tip_acceleration(traj),
        settling_time_s=settling_time(traj, limit),
        end_position_error=float(xe[pi] - target),
        end_velocity=float(xe[pi + 1]) if plant.nx > pi + 1 else 0.0,
        peak_torque_Nm=float(np.max(np.abs(traj.u[traj.t <= traj.move_end_s]))),
        vibration_limit_m_s2=float(limit),
        plant=plant.spec().get("kind", plant.name),
    )
    return report, traj
