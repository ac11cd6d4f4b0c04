"""Numeric calls of small CasADi Functions from Python loops, without the per-call conversion cost.

``f(x, u)`` on numpy arrays converts every argument to a ``DM`` and every result back: about 50 us per call
on a 5-state ODE, where the evaluation itself takes about 1 us. A right-hand side that scipy's DOP853
calls 17,000 times to check the robust bond cycle spent 1.1 s there (issue 11). :class:`Buffered` evaluates
through CasADi's copy-free buffer interface (``Function.buffer``, CasADi >= 3.6): the arguments are written
into fixed numpy arrays and the Function writes its results into others; 1.3 us per call measured on the
same ODE, the same numbers bit for bit (same evaluation, only the transfer differs).

A :class:`Buffered` holds one set of buffers: it is not re-entrant and not for sharing between threads
(each worker process builds its own plants and so its own buffers).
"""

from __future__ import annotations

from typing import Any

import casadi as ca
import numpy as np


class Buffered:
    """``f`` with dense inputs, called with numbers or numpy arrays, returning flat float arrays (one per
    output, column-major for a matrix output, like ``np.array(f(...)).ravel(order="F")``); a single-output
    Function returns its array itself. Without ``Function.buffer`` (older CasADi) it calls ``f`` as usual."""

    def __init__(self, f: ca.Function) -> None:
        self.f = f
        self._args = [np.zeros(f.nnz_in(i)) for i in range(f.n_in())]
        self._res = [np.zeros(f.nnz_out(i)) for i in range(f.n_out())]
        dense = all(f.sparsity_in(i).is_dense() for i in range(f.n_in())) and \
            all(f.sparsity_out(i).is_dense() for i in range(f.n_out()))
        self._vector = [min(f.size_in(i)) <= 1 for i in range(f.n_in())]  # a vector or a number: no reshaping
        self._trigger = None
        if dense and hasattr(f, "buffer"):
            buf, self._trigger = f.buffer()
            for i, a in enumerate(self._args):
                buf.set_arg(i, memoryview(a))
            for i, r in enumerate(self._res):
                buf.set_res(i, memoryview(r))
            self._buf = buf  # keeps the buffer (and its views of the arrays) alive

    def __call__(self, *args: Any) -> Any:
        if len(args) != len(self._args):
            raise TypeError(f"{self.f.name()}: expected {len(self._args)} arguments, got {len(args)}")
        if self._trigger is None:
            out = [np.array(v, float).ravel(order="F") for v in self.f(*args)] if self.f.n_out() > 1 else \
                [np.array(self.f(*args), float).ravel(order="F")]
        else:
            for a, v, vec in zip(self._args, args, self._vector):
                a[:] = v if vec else np.ravel(v, order="F")
            self._trigger()
            if len(self._res) == 1:
                return self._res[0].copy()
            out = [r.copy() for r in self._res]
        return out[0] if len(out) == 1 else out
