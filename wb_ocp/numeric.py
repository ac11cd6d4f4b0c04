"""Numeric calls of small CasADi Functions from Python loops, without the per-call conversion cost.

``f(x, u)`` on numpy arrays converts every argument to a ``DM`` and every result back: about 50 us per call
on a 5-state ODE, where the evaluation itself takes about 1 us. A right-hand side that scipy's DOP853
calls 17,000 times to check the robust bond cycle spent 1.1 s there (issue 11). :class:`Buffered` evaluates
through CasADi's copy-free buffer interface (``Function.buffer``, CasADi >= 3.6): the arguments are written
into fixed numpy arrays and the Function writes its results into others; 1.3 us per call measured on the
same ODE, the same numbers bit for bit (same evaluation, only the transfer differs).

A :class:`Buffered` holds one set of buffers per thread that calls it (a cycle's moves designed in threads
share the plants and so their buffered Functions, :mod:`wb_ocp.parallel`); a call is not re-entrant within
its thread.
"""

from __future__ import annotations

import threading
from typing import Any

import casadi as ca
import numpy as np


class _Buffers:
    """One thread's argument and result arrays of ``f``, wired to a ``Function.buffer`` (None: not possible)."""

    def __init__(self, f: ca.Function, dense: bool) -> None:
        self.args = [np.zeros(f.nnz_in(i)) for i in range(f.n_in())]
        self.res = [np.zeros(f.nnz_out(i)) for i in range(f.n_out())]
        self.trigger = None
        if dense and hasattr(f, "buffer"):
            buf, self.trigger = f.buffer()
            for i, a in enumerate(self.args):
                buf.set_arg(i, memoryview(a))
            for i, r in enumerate(self.res):
                buf.set_res(i, memoryview(r))
            self._buf = buf  # keeps the buffer (and its views of the arrays) alive


class Buffered:
    """``f`` with dense inputs, called with numbers or numpy arrays, returning flat float arrays (one per
    output, column-major for a matrix output, like ``np.array(f(...)).ravel(order="F")``); a single-output
    Function returns its array itself. Without ``Function.buffer`` (older CasADi) it calls ``f`` as usual."""

    def __init__(self, f: ca.Function) -> None:
        self.f = f
        self._n_in = f.n_in()
        self._dense = all(f.sparsity_in(i).is_dense() for i in range(f.n_in())) and \
            all(f.sparsity_out(i).is_dense() for i in range(f.n_out()))
        self._vector = [min(f.size_in(i)) <= 1 for i in range(f.n_in())]  # a vector or a number: no reshaping
        self._local = threading.local()
        self._local.b = _Buffers(f, self._dense)  # the creating thread's, made now

    def __call__(self, *args: Any) -> Any:
        if len(args) != self._n_in:
            raise TypeError(f"{self.f.name()}: expected {self._n_in} arguments, got {len(args)}")
        b = getattr(self._local, "b", None)
        if b is None:  # the first call from this thread
            b = self._local.b = _Buffers(self.f, self._dense)
        if b.trigger is None:
            out = [np.array(v, float).ravel(order="F") for v in self.f(*args)] if self.f.n_out() > 1 else \
                [np.array(self.f(*args), float).ravel(order="F")]
        else:
            for a, v, vec in zip(b.args, args, self._vector):
                a[:] = v if vec else np.ravel(v, order="F")
            b.trigger()
            if len(b.res) == 1:
                return b.res[0].copy()
            out = [r.copy() for r in b.res]
        return out[0] if len(out) == 1 else out


def suffix_products(A: np.ndarray) -> np.ndarray:
    """``P[i] = A[N-1] @ ... @ A[i+1]`` (``P[N-1] = I``) of a stack ``A (N, n, n)``: an inclusive suffix scan in
    ``log2 N`` batched products (Hillis-Steele), not ``N`` products in a Python loop (the transitions from each
    step of a chain to its end: the arc Newton's costates, the sampled end state's Jacobian). The products are
    associated otherwise than a loop's, so they agree with it to rounding, not bit for bit."""
    Q = A.copy()
    s = 1
    while s < len(Q):
        Q[:-s] = Q[s:] @ Q[:-s]
        s *= 2
    P = np.empty_like(A)
    P[:-1], P[-1] = Q[1:], np.eye(A.shape[1])
    return P
