"""The one BLAS-thread policy of wb_ocp: one BLAS thread while wb_ocp works, unless the user chose.

wb_ocp's matrices are tiny (4x4 to 8x8 state matrices, a few hundred NLP variables): a BLAS thread
pool only hands work around, and on a machine busy with other jobs (2 cores, a CI runner) each
hand-off waits for a core. ``benchmarks/bench_threads.py`` measures it (``benchmarks/results/threads.md``).
So :func:`wb_ocp.solve` and every ``wb-ocp`` command run under :func:`blas_threads`, which limits the
BLAS libraries loaded in the process (numpy's and scipy's OpenBLAS, MKL, BLIS; through threadpoolctl)
to :func:`policy_threads` threads and restores the previous count afterwards:

* ``WB_OCP_BLAS_THREADS=N`` (N >= 1): N threads; ``WB_OCP_BLAS_THREADS=off``: leave BLAS alone;
* else, if the user set one of :data:`USER_VARIABLES` (``OPENBLAS_NUM_THREADS``, ``OMP_NUM_THREADS``, ...):
  leave BLAS alone (the library already follows the user's variable);
* else: 1 thread.

Nested calls (a cycle's moves, a sweep's values) are one limit: only the outermost call sets and
restores. Worker processes (:mod:`wb_ocp.parallel`) apply the policy in their own solves.
"""

from __future__ import annotations

import contextlib
import functools
import os
import sys
import threading
from collections.abc import Callable, Iterator
from typing import Any, TypeVar

from .errors import ProblemError

#: The package's own setting: a thread count >= 1, or ``off``.
VARIABLE = "WB_OCP_BLAS_THREADS"
#: Variables by which a user sets the BLAS threads; any of them set: wb_ocp leaves BLAS alone.
USER_VARIABLES = ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS", "BLIS_NUM_THREADS",
                  "GOTO_NUM_THREADS", "VECLIB_MAXIMUM_THREADS")
#: Threads when nobody chose.
DEFAULT_THREADS = 1
#: Set to the count while a limit is active, for BLAS libraries loaded then (they read them at load).
LIBRARY_VARIABLES = ("OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "BLIS_NUM_THREADS")

_lock = threading.Lock()
_depth = 0
_limiter: Any = None
_active: int | None = None
_saved_env: dict[str, str | None] = {}
_controller: Any = None
_controller_modules = -1

F = TypeVar("F", bound=Callable[..., Any])


def policy_threads(environ: Any = None) -> int | None:
    """The BLAS thread count wb_ocp sets, or None to leave BLAS alone (see the module docstring).

    Raises
    ------
    ProblemError
        ``WB_OCP_BLAS_THREADS`` is neither an integer >= 1 nor ``off``.
    """
    env = os.environ if environ is None else environ
    own = str(env.get(VARIABLE, "")).strip().lower()
    if own:
        if own in ("off", "none", "0"):
            return None
        try:
            n = int(own)
        except ValueError:
            n = 0
        if n < 1:
            raise ProblemError(f"{VARIABLE}: must be an integer >= 1 or 'off', got {env.get(VARIABLE)!r}")
        return n
    if any(str(env.get(v, "")).strip() for v in USER_VARIABLES):
        return None
    return DEFAULT_THREADS


def _blas_controller() -> Any:
    """A threadpoolctl controller of the loaded libraries, rebuilt when modules were imported since
    (a new extension may have loaded another BLAS); building one scans the process (~1.5 ms)."""
    global _controller, _controller_modules
    if _controller is None or len(sys.modules) != _controller_modules:
        from threadpoolctl import ThreadpoolController

        _controller, _controller_modules = ThreadpoolController(), len(sys.modules)
    return _controller


@contextlib.contextmanager
def blas_threads() -> Iterator[int | None]:
    """Run the body with BLAS at :func:`policy_threads` threads; yields that count (None: left alone).

    The outermost of nested uses decides, sets and restores: it limits the BLAS libraries loaded now
    (threadpoolctl) and sets :data:`LIBRARY_VARIABLES` for the body, so that a BLAS loaded during
    it (a lazily imported scipy) and worker processes it starts take the same count; a library
    loaded during the body keeps that count afterwards.
    """
    global _depth
    with _lock:
        n = _active if _depth > 0 else policy_threads()
        if n is not None:
            if _depth == 0:
                _enter(n)
            _depth += 1
    if n is None:
        yield None
        return
    try:
        yield n
    finally:
        with _lock:
            _depth -= 1
            if _depth == 0:
                _leave()


def _enter(n: int) -> None:
    global _limiter, _saved_env, _active
    _saved_env = {v: os.environ.get(v) for v in LIBRARY_VARIABLES}
    try:
        for v in LIBRARY_VARIABLES:
            os.environ[v] = str(n)
        _limiter = _blas_controller().limit(limits=n, user_api="blas")
    except BaseException:
        _leave()
        raise
    _active = n


def _leave() -> None:
    global _limiter, _saved_env, _active
    for v, old in _saved_env.items():
        if old is None:
            os.environ.pop(v, None)
        else:
            os.environ[v] = old
    _saved_env = {}
    if _limiter is not None:
        _limiter.restore_original_limits()
    _limiter, _active = None, None


def limit_blas_threads(func: F) -> F:
    """Decorator: ``func`` runs under :func:`blas_threads`."""

    @functools.wraps(func)
    def wrapper(*args: Any, **kwargs: Any) -> Any:
        with blas_threads():
            return func(*args, **kwargs)

    return wrapper  # type: ignore[return-value]


def blas_thread_counts() -> list[dict[str, Any]]:
    """``{"library", "api", "threads"}`` of each BLAS library loaded now (for reports and benchmarks)."""
    from threadpoolctl import threadpool_info

    return [{"library": d.get("internal_api"), "api": d.get("user_api"), "threads": d.get("num_threads"),
             "path": d.get("filepath")} for d in threadpool_info() if d.get("user_api") == "blas"]
