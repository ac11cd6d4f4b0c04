"""Equations of motion from energies: a small generic Lagrange helper on CasADi SX.

Write the kinetic energy ``T(q, qd)``, the potential ``U(q)``, the Rayleigh dissipation
``R(q, qd)`` and the generalised force ``Q(q, qd, u)`` as CasADi expressions; the helper
derives Lagrange's equations

    d/dt dT/dqd - dT/dq + dU/dq + dR/dqd = Q

symbolically, using ``d/dt dT/dqd = (d2T/dqd dqd) qdd + (d2T/dqd dq) qd``, i.e.

    M(q) qdd + c(q, qd) + dU/dq + dR/dqd = Q,   M = d2T/dqd2,  c = (d2T/dqd dq) qd - dT/dq,

and solves for ``qdd``. ``T`` must be quadratic in ``qd`` (every mechanical system is), so that
``M`` depends on ``q`` only.

Example: add a coordinate by writing energies, not equations. A pendulum (mass ``m``, length
``L``) hanging from a cart (mass ``mc``) driven by a force ``u``:

>>> import casadi as ca
>>> q, qd, u = ca.SX.sym("q", 2), ca.SX.sym("qd", 2), ca.SX.sym("u")
>>> x, phi = q[0], q[1]
>>> mc, m, L, g = 1.0, 0.2, 0.5, 9.81
>>> tip_velocity = ca.jacobian(ca.vertcat(x + L * ca.sin(phi), -L * ca.cos(phi)), q) @ qd
>>> T = 0.5 * mc * qd[0] ** 2 + 0.5 * m * ca.sumsqr(tip_velocity)
>>> U = -m * g * L * ca.cos(phi)
>>> system = LagrangianSystem(q, qd, T, U, 0, ca.vertcat(u, 0), u)
>>> round(float(system.eom([0, 0], [0, 0], 1.2)[0]), 9)  # hanging still: the cart alone feels u at first
1.2
"""

from __future__ import annotations

from functools import cached_property
from typing import Any

import casadi as ca

from ..errors import ProblemError


def _symbolic_column(key: str, value: Any) -> ca.SX:
    if not isinstance(value, ca.SX) or not value.is_column() or not value.is_valid_input():
        raise ProblemError(f"{key}: expected a purely symbolic CasADi SX column vector, got {value!r}")
    return value


def _expression(key: str, value: Any, rows: int) -> ca.SX:
    try:
        expr = ca.SX(value)
    except (NotImplementedError, TypeError, RuntimeError):
        raise ProblemError(f"{key}: expected a CasADi SX expression or a number, got {value!r}") from None
    if expr.shape == (1, 1) and rows > 1 and not isinstance(value, ca.SX):
        expr = ca.repmat(expr, rows, 1)
    if expr.shape != (rows, 1):
        raise ProblemError(f"{key}: expected shape ({rows}, 1), got {expr.shape}")
    return expr


class LagrangianSystem:
    """Equations of motion derived from energies (see the module docstring for an example).

    Parameters
    ----------
    q : SX (n, 1), generalised coordinates (purely symbolic)
    qd : SX (n, 1), generalised velocities (purely symbolic)
    T : SX scalar, kinetic energy ``T(q, qd)``, J; quadratic in ``qd``
    U : SX scalar or number, potential energy ``U(q)``, J
    R : SX scalar or number, Rayleigh dissipation function ``R(q, qd)``, W
        (``R = 1/2 qd' D qd`` gives the damping force ``D qd``)
    Q : SX (n, 1) or number, generalised (non-conservative) force, may depend on ``u``
    u : SX (m, 1) purely symbolic input, or ``None`` for an autonomous system
    parameters : SX (k, 1) purely symbolic, or ``None``: symbols (machine parameters) that
        T, U, R, Q may depend on besides ``q, qd, u``. They stay free in the Functions, which
        then evaluate only symbolically (parameter fitting, :mod:`wb_ocp.identification`).
    """

    def __init__(self, q: ca.SX, qd: ca.SX, T: Any, U: Any, R: Any, Q: Any, u: ca.SX | None = None,
                 parameters: ca.SX | None = None) -> None:
        self.parameters = None if parameters is None else _symbolic_column("parameters", parameters)
        self.q = _symbolic_column("q", q)
        self.qd = _symbolic_column("qd", qd)
        n = self.q.numel()
        if self.qd.numel() != n:
            raise ProblemError(f"qd: expected {n} velocities to match q, got {self.qd.numel()}")
        self.u = ca.SX.sym("u", 0) if u is None else _symbolic_column("u", u)
        self.T = _expression("T", T, 1)
        self.U = _expression("U", U, 1)
        self.R = _expression("R", R, 1)
        self.Q = _expression("Q", Q, n)
        if ca.depends_on(self.U, self.qd):
            raise ProblemError("U: the potential energy must not depend on the velocities qd")
        dT_dqd = ca.gradient(self.T, self.qd)
        self._M = ca.jacobian(dT_dqd, self.qd)
        if ca.depends_on(self._M, self.qd):
            raise ProblemError("T: the kinetic energy must be quadratic in qd (mass matrix depends on qd)")
        # c(q, qd): velocity terms of d/dt dT/dqd - dT/dq (Coriolis, centrifugal)
        self._c = ca.mtimes(ca.jacobian(dT_dqd, self.q), self.qd) - ca.gradient(self.T, self.q)
        self._G = ca.gradient(self.U, self.q)
        self._D = ca.gradient(self.R, self.qd)
        # common subexpressions eliminated (the same values): the slider-crank's acceleration repeats the
        # rod angle's sin/cos, 136 -> 101 SX operations, and every RK4 step and derivative shrinks with it
        self._qdd = ca.cse(ca.solve(self._M, self.Q - self._c - self._G - self._D))
        # building every Function now reports free symbols (a typo in T, U, R, Q) at once
        for name in ("eom", "mass", "gravity", "energy", "inverse_dynamics"):
            getattr(self, name)

    # --- symbolic pieces -------------------------------------------------------------
    @property
    def n(self) -> int:
        """Number of generalised coordinates."""
        return self.q.numel()

    @property
    def mass_matrix(self) -> ca.SX:
        """Symbolic mass matrix ``M(q) = d2T/dqd2``, shape ``(n, n)``."""
        return self._M

    @property
    def acceleration_expr(self) -> ca.SX:
        """Symbolic ``qdd(q, qd, u)``, shape ``(n, 1)``."""
        return self._qdd

    def acceleration(self, q: Any, qd: Any, u: Any = None) -> Any:
        """``qdd`` at numeric or symbolic ``q, qd, u`` (``u=None``: zero input); inlines the EOM."""
        return self.eom(q, qd, ca.DM.zeros(self.u.shape) if u is None else u)

    # --- CasADi Functions --------------------------------------------------------------
    def _function(self, name: str, inputs: list[tuple[str, ca.SX]], outputs: list[tuple[str, ca.SX]]) -> ca.Function:
        opts = {} if self.parameters is None else {"allow_free": True}
        try:
            fun = ca.Function(
                name, [v for _, v in inputs], [v for _, v in outputs], [k for k, _ in inputs], [k for k, _ in outputs],
                opts,
            )
        except RuntimeError as exc:
            raise ProblemError(
                f"{name}: T, U, R, Q may only depend on q, qd and u (free symbol?): {str(exc).splitlines()[-1]}"
            ) from None
        if self.parameters is not None:
            stray = [str(s) for s in fun.free_sx() if not ca.depends_on(s, self.parameters)]
            if stray:
                raise ProblemError(f"{name}: T, U, R, Q depend on undeclared symbols {', '.join(stray)}")
        return fun

    @cached_property
    def eom(self) -> ca.Function:
        """``(q, qd, u) -> qdd``, the forward dynamics."""
        return self._function("eom", [("q", self.q), ("qd", self.qd), ("u", self.u)], [("qdd", self._qdd)])

    @cached_property
    def mass(self) -> ca.Function:
        """``q -> M``, the mass matrix ``(n, n)``."""
        return self._function("mass", [("q", self.q)], [("M", self._M)])

    @cached_property
    def gravity(self) -> ca.Function:
        """``q -> dU/dq``, the generalised gravity force (the force that holds the system at rest)."""
        return self._function("gravity", [("q", self.q)], [("dU_dq", self._G)])

    @cached_property
    def energy(self) -> ca.Function:
        """``(q, qd) -> T + U``, the mechanical energy, J."""
        return self._function("energy", [("q", self.q), ("qd", self.qd)], [("E", self.T + self.U)])

    @cached_property
    def inverse_dynamics(self) -> ca.Function:
        """``(q, qd, qdd) -> M qdd + c + dU/dq + dR/dqd``, the generalised force a motion needs."""
        qdd = ca.SX.sym("qdd", self.n)
        f = ca.mtimes(self._M, qdd) + self._c + self._G + self._D
        return self._function("inverse_dynamics", [("q", self.q), ("qd", self.qd), ("qdd", qdd)], [("Q", f)])
