"""The one parallelism policy of wb_ocp (cycle moves, sweep chains), and the progress bar of long runs.

* Threads in the process first (a cycle's bang-bang moves): CasADi (>= 3.7) releases the GIL while a
  Function evaluates, and those designs spend most of their time there (the arc Newton's RK4 chains, the
  sample Jacobians, the DOP853 re-simulation), so two threads design two moves at once with no start-up and
  no copies (the robust bond cycle: 0.90-1.20 s instead of 1.22-1.62 s, README "Speed"); the built
  Functions are shared (:data:`wb_ocp.ocp.cache.CACHE` is locked, every
  :class:`~wb_ocp.numeric.Buffered` keeps one set of buffers per thread). Building them in two threads at
  once is safe only in a CasADi built with thread-safe symbolics (``ca.jacobian`` and ``ca.cse`` release the
  GIL too; the PyPI wheels are built with ``CASADI_WITH_THREADSAFE_SYMBOLICS``): :func:`threads_supported`
  checks the build, and without it every design runs in one thread. The native solvers are not
  thread-safe: two IPOPT solves (MUMPS) at once crashed, two DAQP QPs of one CasADi ``conic`` returned wrong
  numbers and its HiGHS plugin crashed (CasADi 3.8.2; tests/test_threads_safety.py fails without the lock);
  so every solver call runs under :func:`native_solver` (one at a time per process; a small share of a bang-bang design,
  most of a box-robust one: the demo's box cycle took 448 s in two threads, 281 s in two processes).
* Processes where threads do not reach (the sweeps; a cycle's moves with ``workers > 1``).
* The ``spawn`` start method, always: a forked child inherits the parent's OpenBLAS and CasADi
  threads and locks in whatever state they were (a hang seen with Dask workers), and ``spawn`` is
  what macOS and Windows use anyway. A spawned worker imports wb_ocp afresh (about 1 s with CasADi),
  so work goes to a pool only when it pays: more than one job and more than one worker, and with
  ``workers="auto"`` (:func:`auto_workers`) only on idle cores and when the jobs save more than the start-up.
* Work travels as plain data (plant specs, solution dicts): every worker builds its own solvers
  (the cache of :mod:`wb_ocp.ocp.cache` is per process).
"""

from __future__ import annotations

import contextlib
import multiprocessing
import threading
from collections.abc import Iterator
from concurrent.futures import ProcessPoolExecutor, ThreadPoolExecutor
from typing import Any

START_METHOD = "spawn"


#: Wall time to start a pool of 2 spawned workers that import wb_ocp (measured 1.5-3 s on the 2 shared
#: cores of benchmarks/results/cycle_speed.md; "pool_startup" there).
POOL_STARTUP_S = 2.5
#: A pool is used by ``workers="auto"`` only if it should save this many times its start-up.
POOL_PAYBACK = 2.0


def worth_a_pool(jobs: int, workers: int) -> bool:
    """Whether ``jobs`` independent jobs should go to a pool of ``workers`` processes."""
    return jobs > 1 and workers > 1


def idle_cores() -> int:
    """Cores this process may use minus the 1-minute load average (rounded), at least 1: on a machine
    others are using, a second worker only waits for a core."""
    import os

    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else 0.0
    return max(1, usable_cores() - int(round(load)))


def auto_workers(jobs: int, job_s: float, cores: int | None = None) -> int:
    """Workers for ``jobs`` independent jobs of about ``job_s`` seconds each: as many as there are idle
    cores (:func:`idle_cores`, or ``cores``) and jobs, but 1 unless the pool saves at least
    :data:`POOL_PAYBACK` times :data:`POOL_STARTUP_S` of wall time."""
    w = min(jobs, idle_cores() if cores is None else cores)
    if w <= 1:
        return 1
    saved = jobs * job_s - (-(-jobs // w)) * job_s  # the serial time minus the longest worker's share
    return w if saved >= POOL_PAYBACK * POOL_STARTUP_S else 1


#: One native solver call at a time in this process (see the module's docstring).
_SOLVER_LOCK = threading.RLock()


@contextlib.contextmanager
def native_solver() -> Iterator[None]:
    """The block runs no native solver call (IPOPT, CasADi ``conic``, HiGHS) concurrently with another thread's."""
    with _SOLVER_LOCK:
        yield


def usable_cores() -> int:
    """Cores this process may run on."""
    import os

    try:
        return len(os.sched_getaffinity(0))
    except (AttributeError, OSError):
        return os.cpu_count() or 1


def threads_supported() -> bool:
    """Whether this CasADi build is safe for designs in threads (thread-safe symbolics and memory checkout:
    ``CASADI_WITH_THREADSAFE_SYMBOLICS`` and ``CASADI_WITH_THREAD`` among ``casadi.CasadiMeta.compiler_flags()``)."""
    import casadi as ca

    flags = set(ca.CasadiMeta.compiler_flags().split())
    return {"-DCASADI_WITH_THREADSAFE_SYMBOLICS", "-DCASADI_WITH_THREAD"} <= flags


def auto_threads(jobs: int, cores: int | None = None) -> int:
    """Threads for ``jobs`` independent designs in this process: one per core it may use (:func:`usable_cores`,
    or ``cores``), at most one per job; 1 if this CasADi is not safe for it (:func:`threads_supported`). Not only
    the idle cores (as :func:`auto_workers`): a thread costs no start-up, and on a core that another job holds it
    only shares it."""
    if not threads_supported():
        return 1
    return max(1, min(jobs, usable_cores() if cores is None else cores))


def thread_pool(threads: int) -> ThreadPoolExecutor:
    """A pool of ``threads`` threads under the policy above."""
    return ThreadPoolExecutor(max_workers=threads, thread_name_prefix="wb_ocp")


def process_pool(workers: int) -> ProcessPoolExecutor:
    """A pool of ``workers`` processes under the policy above."""
    return ProcessPoolExecutor(max_workers=workers, mp_context=multiprocessing.get_context(START_METHOD))


def progress_bar(total: int | None, desc: str, disable: bool = False) -> Any:
    """The tqdm bar of a long run (cycle moves, sweep values, the demo's designs) on stderr, gone when done."""
    import sys

    from tqdm import tqdm

    return tqdm(total=total, desc=desc, disable=disable, file=sys.stderr, leave=False)
