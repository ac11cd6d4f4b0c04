"""NLP solvers the transcription can hand its problem to: a registry ``{name: options builder}``.

A builder turns :class:`~wb_ocp.ocp.problem.SolverOptions` into the ``(plugin, options)`` pair of
``casadi.nlpsol``. IPOPT is the default and the only one registered: FATROP (in the CasADi wheel)
needs a stage-wise NLP in which every shared decision (t_f, arc durations, front-end coefficients)
is carried along the horizon as an extra state; wb_ocp's transcription keeps them global, and
FATROP's structure detection rejects that (measured with CasADi 3.8.2). A solver that fits is one
function plus one line in :data:`SOLVERS`.
"""

from __future__ import annotations

import re
from collections.abc import Callable
from typing import Any

from ..errors import ProblemError
from ..parallel import native_solver

#: IPOPT options that read or write a path (or load a library from one): never from a problem file.
#: Any option whose name contains ``file`` or ends in ``lib`` is refused too (a future IPOPT's).
IPOPT_FILE_OPTIONS = frozenset({"output_file", "option_file_name", "file_print_level", "file_append",
                                "hsllib", "pardisolib", "print_options_documentation"})


def ipopt_option_name(key: str) -> str:
    """IPOPT's name for a ``[solver] options`` key (``ipopt.`` prefix optional); refuses file options."""
    name = key[len("ipopt."):] if key.startswith("ipopt.") else key
    if not re.fullmatch(r"[A-Za-z][A-Za-z0-9_]*", name):
        raise ProblemError(f"solver.options.{key}: not an IPOPT option name (letters, digits, '_'; "
                           "an optional 'ipopt.' prefix)")
    if name in IPOPT_FILE_OPTIONS or "file" in name or name.endswith("lib"):
        raise ProblemError(f"solver.options.{key}: refused: IPOPT file options (reading or writing a path) "
                           "cannot be set from a problem; the solver log goes to stderr with print_level")
    return name


def check_ipopt_options(options: Any) -> None:
    """Check ``[solver] options`` for IPOPT: a table of numbers, strings or booleans, no file option
    (:data:`IPOPT_FILE_OPTIONS`), each accepted by IPOPT itself (tried one by one on a one-variable
    problem: nothing of the real NLP is built); raises :class:`ProblemError` naming the key."""
    import casadi as ca

    if not isinstance(options, dict):
        raise ProblemError(f"solver.options: expected a table of solver options, got {options!r}")
    x = ca.SX.sym("x")
    for k, v in options.items():
        if not isinstance(k, str):
            raise ProblemError(f"solver.options: option names are strings, got {k!r}")
        name = ipopt_option_name(k)
        if isinstance(v, (dict, list, tuple)) or v is None or (isinstance(v, str) and "\0" in v):
            raise ProblemError(f"solver.options.{k}: expected a number, string or boolean, got {v!r}")
        try:
            with native_solver():
                ca.nlpsol("check", "ipopt", {"x": x, "f": x**2}, {f"ipopt.{name}": v, "print_time": 0,
                                                                  "ipopt.print_level": 0})
        except RuntimeError as exc:
            detail = str(exc).strip().splitlines()[-1].split(": ", 1)[-1].strip()
            raise ProblemError(f"solver.options.{k}: ipopt rejects {v!r}: {detail}") from None


def ipopt_options(tol: float, max_iter: int, print_level: int, options: dict[str, Any]) -> tuple[str, dict[str, Any]]:
    """IPOPT with the solver's own log off by default (``print_level = 0``; the CLI sends a log asked
    for with ``print_level > 0`` to stderr, never to stdout)."""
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
    opts.update({f"ipopt.{ipopt_option_name(k)}": v for k, v in options.items()})
    return "ipopt", opts


#: Option checkers, one per registered solver: ``check(options)`` raises :class:`ProblemError`.
CHECKS: dict[str, Callable[[Any], None]] = {"ipopt": check_ipopt_options}

#: The solver registry.
SOLVERS: dict[str, Callable[[float, int, int, dict[str, Any]], tuple[str, dict[str, Any]]]] = {
    "ipopt": ipopt_options,
}
