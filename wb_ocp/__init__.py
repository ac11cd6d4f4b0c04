"""wb_ocp: time-optimal, low-vibration motion commands for flexible servo axes.

The stable top-level API::

    import wb_ocp
    plant = wb_ocp.LinearWireBonder(inertia_factor=1.08)
    sol = wb_ocp.solve(plant, wb_ocp.Move(0.5288, 0.0), "bang-bang", robust=1)
    report, traj = wb_ocp.evaluate(sol, plant)
    wb_ocp.save_solution(sol, "descent.json")
"""

from __future__ import annotations

from importlib import import_module
from typing import Any

__version__ = "0.1.0"

from .analysis import Trajectory, evaluate, simulate  # noqa: E402
from .command import Command  # noqa: E402
from .errors import InfeasibleMoveError, ProblemError, SolutionFileError, SolveError, WbOcpError  # noqa: E402
from .io import export_csv, load_problem, load_solution, loads_problem, save_solution  # noqa: E402
from .ocp.problem import Cycle, Move, Problem, SolverOptions  # noqa: E402
from .ocp.solve import solve  # noqa: E402
from .ocp.transcription import MultipleShooting  # noqa: E402
from .params import THESIS_MACHINE, MachineParams  # noqa: E402
from .plants import LinearWireBonder, LTIPlant, NonlinearWireBonder, TwoMassPlant, from_spec  # noqa: E402
from .solution import Solution  # noqa: E402

# modules loaded on first use (they import more, or build on the ones above)
_LAZY = {
    "solve_cycle": ("wb_ocp.cycle", "solve_cycle"),
    "sensitivity": ("wb_ocp.analysis.sensitivity", None),
    "closed_loop": ("wb_ocp.analysis.closed_loop", None),
    "sweep": ("wb_ocp.sweep", None),
    "newton_resolve": ("wb_ocp.warm", "newton_resolve"),
    "identify": ("wb_ocp.identification", "identify"),
    "identification": ("wb_ocp.identification", None),
}


def __getattr__(name: str) -> Any:
    if name in _LAZY:
        mod, attr = _LAZY[name]
        m = import_module(mod)
        return getattr(m, attr) if attr else m
    raise AttributeError(f"module 'wb_ocp' has no attribute {name!r}")


__all__ = [
    "__version__", "MachineParams", "THESIS_MACHINE", "LinearWireBonder", "NonlinearWireBonder", "LTIPlant",
    "TwoMassPlant", "from_spec", "Move", "Problem", "Cycle", "SolverOptions", "MultipleShooting", "solve",
    "Solution", "Command", "simulate", "evaluate", "Trajectory", "load_problem", "loads_problem", "save_solution",
    "load_solution", "export_csv", "WbOcpError", "ProblemError", "SolveError", "InfeasibleMoveError",
    "SolutionFileError", "solve_cycle", "sensitivity", "closed_loop", "sweep", "newton_resolve",
    "identify", "identification",
]
