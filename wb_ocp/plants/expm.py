"""The one home of exact discretisation: matrix exponentials of LTI plants.

Every exact step in wb_ocp comes from here: the transcription's continuity constraints, the
Newton re-solve of switch times, the thesis's discrete least squares, the sampled-data design.

* :func:`hold_matrix` builds the augmented matrix whose exponential holds the zero- or
  first-order-hold step: ``exp([[A, B, 0], [0, 0, 1], [0, 0, 0]] h) = [[Phi, G0, G1], ...]``
  and ``x(h) = Phi x0 + G0 u0 + G1 (u1 - u0) / h``.
* :func:`expm_function` is ``h -> exp(M h)`` as a CasADi Function (free step ``h``), by scaling
  and squaring of a Taylor series; :func:`expm_sx` the same on a symbolic matrix (``A`` and ``B``
  as parameters). The matrix is balanced first (``scipy.linalg.matrix_balance``), so the
  flexible mode's omega^2 entries do not blow up the norm that sets the number of squarings.
* :func:`zoh_discretize` is the numeric zero-order-hold ``(Phi, Gamma)`` at a fixed step;
  :func:`expm_stack` the numeric ``exp(M d_j)`` of many steps at once (the LTI arcs, the switching function).
"""

from __future__ import annotations

import math

import casadi as ca
import numpy as np
from scipy.linalg import expm, matrix_balance

TAYLOR_ORDER = 12
#: Taylor series is applied to ``M h / 2^s`` with norm below this.
SCALED_NORM = 0.5


def hold_matrix(A: np.ndarray, B: np.ndarray, foh: bool = False) -> np.ndarray:
    """``[[A, B], [0, 0]]`` (zero-order hold) or ``[[A, B, 0], [0, 0, 1], [0, 0, 0]]`` (first-order hold)."""
    A = np.asarray(A, float)
    n = A.shape[0]
    m = n + (2 if foh else 1)
    M = np.zeros((m, m))
    M[:n, :n] = A
    M[:n, n] = np.asarray(B, float).ravel()
    if foh:
        M[n, n + 1] = 1.0
    return M


def balancing(M: np.ndarray, h_max: float) -> tuple[np.ndarray, int]:
    """Diagonal balancing ``T`` (powers of two) of ``M`` and the squarings for steps up to ``h_max``."""
    Mb, T = matrix_balance(np.asarray(M, float), permute=False, separate=False)
    norm = max(float(np.linalg.norm(Mb, 1)) * h_max, 1e-300)
    return np.diag(T).copy(), max(0, math.ceil(math.log2(norm / SCALED_NORM)))


def expm_sx(M: ca.SX, h: ca.SX, t_diag: np.ndarray, squarings: int) -> ca.SX:
    """``exp(M h)`` of a (possibly symbolic) matrix, balanced by ``diag(t_diag)`` (see :func:`balancing`)."""
    T = ca.DM(np.diag(t_diag))
    Tinv = ca.DM(np.diag(1.0 / np.asarray(t_diag, float)))
    Mb = ca.mtimes(ca.mtimes(Tinv, M), T)
    E = taylor_squaring(Mb * (h / 2.0**squarings), squarings)
    return ca.mtimes(ca.mtimes(T, E), Tinv)


def expm_function(M: np.ndarray, h_max: float, name: str = "expm") -> ca.Function:
    """CasADi Function ``h -> exp(M h)`` exact to ~1e-14 for ``0 <= h <= h_max``."""
    t_diag, squarings = balancing(M, h_max)
    h = ca.SX.sym("h")
    return ca.Function(name, [h], [expm_sx(ca.DM(np.asarray(M, float)), h, t_diag, squarings)], ["h"], ["expm"])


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


#: Coefficients of the Taylor polynomial of order ``TAYLOR_ORDER`` in Paterson-Stockmeyer form:
#: ``sum_i X4^i sum_j PS_COEFFS[i, j] X^j`` (``j < 4``).
PS_COEFFS = np.array([[1.0 / math.factorial(4 * i + j) if 4 * i + j <= TAYLOR_ORDER else 0.0 for j in range(4)]
                      for i in range(TAYLOR_ORDER // 4 + 1)])


def balanced_for_stack(M: np.ndarray) -> tuple[np.ndarray, float, np.ndarray]:
    """``(Mb, |Mb|_1, ratio)`` with ``exp(M d) = expm_stack(Mb, d, |Mb|_1) * ratio``: ``M`` balanced once
    (``scipy.linalg.matrix_balance``: a flexible mode's omega^2 entries then set no squarings), for many calls."""
    Mb, T = matrix_balance(np.asarray(M, float), permute=False, separate=False)
    t = np.diag(T)
    return Mb, float(np.abs(Mb).sum(axis=0).max(initial=0.0)), t[:, None] / t[None, :]


def expm_stack(M: np.ndarray, d: np.ndarray, norm1: float | None = None) -> np.ndarray:
    """``exp(M d_j)`` of one square matrix and every scalar ``d_j`` at once, ``(K, m, m)`` (numpy).

    Taylor series of order :data:`TAYLOR_ORDER` on ``M d_j / 2^s_j`` scaled to 1-norm <= :data:`SCALED_NORM`
    (``s_j`` per step), then ``s_j`` squarings; batched over the steps (stacked matrix products, not one
    ``scipy.linalg.expm`` call per step). The polynomial by Paterson-Stockmeyer (powers up to ``X^4``, then
    Horner in ``X^4``: 6 products instead of 11). Truncation 0.5^13 / 13! ~ 2e-14 of the norm; balance a badly
    scaled ``M`` first (:func:`balanced_for_stack`). ``norm1``: ``M``'s 1-norm if already known."""
    M = np.asarray(M, float)
    d = np.asarray(d, float).ravel()
    norm = (float(np.abs(M).sum(axis=0).max(initial=0.0)) if norm1 is None else norm1) * np.abs(d)
    with np.errstate(divide="ignore"):
        sq = np.maximum(0, np.ceil(np.log2(norm / SCALED_NORM))).astype(int)  # per step
    X = M[None] * (d / 2.0**sq)[:, None, None]
    X2 = X @ X
    powers = np.stack([np.broadcast_to(np.eye(M.shape[0]), X.shape), X, X2, X2 @ X])  # (4, K, m, m)
    X4 = X2 @ X2
    blocks = np.tensordot(PS_COEFFS, powers, axes=(1, 0))  # (TAYLOR_ORDER // 4 + 1, K, m, m)
    E = blocks[-1]
    for b in blocks[-2::-1]:  # sum_i blocks[i] X4^i by Horner
        E = b + X4 @ E
    for i in range(int(sq.max(initial=0))):
        E = np.where((sq > i)[:, None, None], E @ E, E)
    return E


def zoh_discretize(A: np.ndarray, B: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """Exact zero-order-hold ``(Phi, Gamma)`` of ``xdot = A x + B u`` over a step ``dt``.

    The augmented matrix is balanced first: the flexible mode's ``omega^2`` entries make it badly
    scaled, and balancing keeps the small entries of the exponential accurate.
    """
    n = np.asarray(A).shape[0]
    Mb, T = matrix_balance(hold_matrix(A, B) * dt, permute=False, separate=False)
    d = np.diag(T)
    E = (d[:, None] * expm(Mb)) / d[None, :]
    return E[:n, :n], E[:n, n]
