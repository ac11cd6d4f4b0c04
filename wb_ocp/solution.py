"""The result of a design: a command you can evaluate, with the data that made it.

A :class:`Solution` owns its command (:class:`~wb_ocp.command.Command`), the design plant's
spec, the move, the front end and its decision values, the design transcription's node
trajectories and the solver statistics. It is what solution files hold
(:mod:`wb_ocp.io`), what warm starts read, and what simulation, plots and export take.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from .command import Command
from .ocp.problem import Move


@dataclass
class Solution:
    """A designed command and how it was obtained.

    Attributes
    ----------
    status : "optimal" (converged), "grid" (switch refinement failed; grid result kept),
        or the solver's return status
    command : the input command (torque, N*m; force, N)
    move : the move that was designed
    plant_spec : spec of the nominal design plant (robust copies included)
    scenario_specs : specs of every design scenario (the nominal one first)
    front_end : front-end name
    front_end_options : options that rebuild the front end
    decision : the front end's decision values (e.g. arc signs and durations), JSON-able
    node_times_s : (K+1,) shooting-node times of the design transcription
    node_states : (K+1, nx) node states of the nominal scenario
    stats : solver statistics: iterations, solve_time_s, return_status, stages, build_time_s
    checks : optimality checks (e.g. the bang-bang switching function)
    """

    status: str
    command: Command
    move: Move
    plant_spec: dict[str, Any]
    front_end: str
    front_end_options: dict[str, Any] = field(default_factory=dict)
    decision: dict[str, Any] = field(default_factory=dict)
    node_times_s: np.ndarray = field(default_factory=lambda: np.zeros(0))
    node_states: np.ndarray = field(default_factory=lambda: np.zeros((0, 0)))
    scenario_specs: list[dict[str, Any]] = field(default_factory=list)
    stats: dict[str, Any] = field(default_factory=dict)
    checks: dict[str, Any] = field(default_factory=dict)
    problem: dict[str, Any] = field(default_factory=dict)

    @property
    def move_time_s(self) -> float:
        return self.command.duration_s

    @property
    def peak_torque_Nm(self) -> float:
        return self.command.peak()

    @property
    def switch_times_s(self) -> list[float]:
        return [float(t) for t in self.command.switch_times()]

    @property
    def iterations(self) -> int:
        return int(self.stats.get("iterations", -1))

    @property
    def solve_time_s(self) -> float:
        return float(self.stats.get("solve_time_s", float("nan")))

    def torque(self, t: Any) -> np.ndarray:
        """Command at times ``t`` (s)."""
        return self.command.torque(t)

    def design_plant(self):
        """Rebuild the nominal design plant from its spec."""
        from .plants import from_spec

        return from_spec(self.plant_spec)

    def summary(self) -> dict[str, Any]:
        """The SPEC 7 keys that need no simulation."""
        return {
            "status": self.status,
            "move": self.move.name,
            "move_time_s": self.move_time_s,
            "switch_times_s": self.switch_times_s if self.front_end == "bang-bang" else [],
            "peak_torque_Nm": self.peak_torque_Nm,
            "solve_time_s": self.solve_time_s,
            "iterations": self.iterations,
            "front_end": self.front_end,
            "plant": self.plant_spec.get("kind", "?"),
            "robust_order": int(self.plant_spec.get("robust_order", 0)),
            "drive_rate_hz": self.move.drive_rate_hz,
            "samples": len(self.decision["samples"]) if "samples" in self.decision else None,
        }

    def plot(self, path: str | None = None, **kwargs: Any) -> Any:
        """Torque and tip-acceleration figure; see :func:`wb_ocp.plotting.plot_solution`."""
        from .plotting import plot_solution

        return plot_solution(self, path, **kwargs)
