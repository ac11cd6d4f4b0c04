"""Symbolic matrix exponential for exact discretisation of LTI plants with a free step.

``exp(M h)`` by scaling and squaring of a Taylor series, built once as a CasADi Function
of the step ``h``. The matrix is balanced first (``scipy.linalg.matrix_balance``), so the
flexible mode's omega^2 entries do not blow up the norm that sets the number of squarings.
"""

from __future__ import annotations

import math

import casadi as ca
import numpy as np
from scipy.linalg import matrix_balance

TAYLOR_ORDER = 12
#: Taylor series is applied to ``M h / 2^s`` with norm below this.
SCALED_NORM = 0.5


def expm_function(M: np.ndarray, h_max: float, name: str = "expm") -> ca.Function:
    """CasADi Function ``h -> exp(M h)`` exact to ~1e-14 for ``0 <= h <= h_max``."""
    M = np.asarray(M, dtype=float)
    Mb, T = matrix_balance(M, permute=False, separate=False)
    Tinv = np.diag(1.0 / np.diag(T))
    norm = max(float(np.linalg.norm(Mb, 1)) * h_max, 1e-300)
    squarings = max(0, math.ceil(math.log2(norm / SCALED_NORM)))
    h = ca.SX.sym("h")
    E = taylor_squaring(ca.DM(Mb) * (h / 2.0**squarings), squarings)
    E = ca.mtimes(ca.mtimes(ca.DM(T), E), ca.DM(Tinv))
    return ca.Function(name, [h], [E], ["h"], ["expm"])


def taylor_squaring(X: ca.SX, squarings: int) -> ca.SX:
    """``exp(X)^(2^squarings)``: Taylor series of order ``TAYLOR_ORDER`` of the (already scaled,
    small-norm) symbolic matrix ``X``, then repeated squaring."""
    n = X.shape[0]
    E = ca.SX.eye(n)
    term = ca.SX.eye(n)
    for k in range(1, TAYLOR_ORDER + 1):
        term = ca.mtimes(term, X) / k
        E = E + term
    for _ in range(squarings):
        E = ca.mtimes(E, E)
    return E


def zoh_discretize(A: np.ndarray, B: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """Exact zero-order-hold ``(Phi, Gamma)`` of ``xdot = A x + B u`` over a step ``dt`` (numeric).

    ``Phi = exp(A dt)``, ``Gamma = int_0^dt exp(A s) ds B``, read off ``scipy.linalg.expm`` of the
    augmented matrix ``[[A, B], [0, 0]] dt``, balanced first (the flexible mode's ``omega^2``
    entries make it badly scaled; balancing keeps the small entries of the exponential accurate).

    Parameters
    ----------
    A : (nx, nx) array; B : (nx,) or (nx, 1) array; dt : step (s), > 0

    Returns
    -------
    Phi : (nx, nx) array; Gamma : (nx,) array
    """
    from scipy.linalg import expm

    A = np.asarray(A, dtype=float)
    n = A.shape[0]
    M = np.zeros((n + 1, n + 1))
    M[:n, :n] = A
    M[:n, n] = np.asarray(B, dtype=float).ravel()
    Mb, T = matrix_balance(M * float(dt), permute=False, separate=False)
    d = np.diag(T)
    E = (d[:, None] * expm(Mb)) / d[None, :]
    return E[:n, :n], E[:n, n]
