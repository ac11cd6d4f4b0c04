"""NLP solvers the transcription can hand its problem to: a registry ``{name: options builder}``.

A builder turns :class:`~wb_ocp.ocp.problem.SolverOptions` into the ``(plugin, options)`` pair of
``casadi.nlpsol``. IPOPT is the default and the only one registered: FATROP (in the CasADi wheel)
needs a stage-wise NLP in which every shared decision (t_f, arc durations, front-end coefficients)
is carried along the horizon as an extra state; wb_ocp's transcription keeps them global, and
FATROP's structure detection rejects that (measured with CasADi 3.8.2). A solver that fits is one
function plus one line in :data:`SOLVERS`.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any


def ipopt_options(tol: float, max_iter: int, print_level: int, options: dict[str, Any]) -> tuple[str, dict[str, Any]]:
    """IPOPT with the solver's own log off (``print_level = 0``: solver logs never reach stdout)."""
    opts: dict[str, Any] = {
        "ipopt.print_level": int(print_level),
        "ipopt.sb": "yes",
        "print_time": 0,
        "ipopt.tol": tol,
        # IPOPT ends a square problem (as many free decisions as end conditions, e.g. an
        # S-curve at robust order 2) on constr_viol_tol alone, 1e-4 by default: far too loose
        # for the tip deflection (1 um of y is ~17 m/s^2 of residual vibration)
        "ipopt.constr_viol_tol": tol,
        "ipopt.max_iter": max_iter,
        "ipopt.mu_strategy": "adaptive",
    }
    opts.update({k if "." in k else f"ipopt.{k}": v for k, v in options.items()})
    return "ipopt", opts


#: The solver registry.
SOLVERS: dict[str, Callable[[float, int, int, dict[str, Any]], tuple[str, dict[str, Any]]]] = {
    "ipopt": ipopt_options,
}
