"""The minimum-time OCP: moves, the design context, the multiple-shooting transcription, its
constraints, solvers and cache. It knows no front end and no file: the orchestrator
(:mod:`wb_ocp.design`) puts them together."""

from .problem import Move, SolverOptions
from .transcription import MultipleShooting

__all__ = ["Move", "SolverOptions", "MultipleShooting"]
