"""wb_ocp: time-optimal, low-vibration motion commands for flexible servo axes.

The stable top-level API::

    import wb_ocp
    plant = wb_ocp.LinearWireBonder(inertia_factor=1.08)
    sol = wb_ocp.solve(plant, wb_ocp.Move(0.5288, 0.0), "bang-bang", robust=1)
    report, traj = wb_ocp.evaluate(sol, plant)
    wb_ocp.save_solution(sol, "descent.json")

Every name is loaded on first use (PEP 562), so ``import wb_ocp`` costs nothing and importing one
layer (``wb_ocp.plants``) does not load the layers above it (see ``docs/architecture.md``).
"""

from __future__ import annotations

from importlib import import_module
from typing import Any

__version__ = "0.1.0"

#: name -> (module, attribute or None for the module itself)
_API: dict[str, tuple[str, str | None]] = {
    **{n: ("wb_ocp.analysis", n) for n in ("Trajectory", "evaluate", "simulate")},
    "Command": ("wb_ocp.command", "Command"),
    **{n: ("wb_ocp.errors", n) for n in ("InfeasibleMoveError", "ProblemError", "SolutionFileError", "SolveError",
                                         "WbOcpError")},
    **{n: ("wb_ocp.io", n) for n in ("export_csv", "load_problem", "load_solution", "loads_problem",
                                     "save_solution")},
    **{n: ("wb_ocp.ocp.problem", n) for n in ("Cycle", "Move", "Problem", "SolverOptions")},
    "MultipleShooting": ("wb_ocp.ocp.transcription", "MultipleShooting"),
    **{n: ("wb_ocp.design", n) for n in ("solve", "solve_problem", "resolve")},
    "newton_resolve": ("wb_ocp.design", "resolve"),
    **{n: ("wb_ocp.params", n) for n in ("THESIS_MACHINE", "MachineParams")},
    **{n: ("wb_ocp.plants", n) for n in ("LinearWireBonder", "LTIPlant", "NonlinearWireBonder", "TwoMassPlant",
                                         "from_spec")},
    "Solution": ("wb_ocp.solution", "Solution"),
    "Box": ("wb_ocp.ocp.box", "Box"),
    "solve_box": ("wb_ocp.robustness", "solve_box"),
    "solve_cycle": ("wb_ocp.cycle", "solve_cycle"),
    "sensitivity": ("wb_ocp.analysis.sensitivity", None),
    "closed_loop": ("wb_ocp.analysis.closed_loop", None),
    "sweep": ("wb_ocp.sweep", None),
    "identify": ("wb_ocp.identification", "identify"),
    "identification": ("wb_ocp.identification", None),
}


def __getattr__(name: str) -> Any:
    if name in _API:
        mod, attr = _API[name]
        m = import_module(mod)
        value = getattr(m, attr) if attr else m
        globals()[name] = value
        return value
    raise AttributeError(f"module 'wb_ocp' has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted([*globals(), *_API])


__all__ = ["__version__", *_API]
