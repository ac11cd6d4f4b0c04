"""The one process-pool policy of wb_ocp (cycle moves, sweep chains), and the progress bar of long runs.

* Processes, not threads: CasADi's solvers and Python's GIL make threads no faster here.
* The ``spawn`` start method, always: a forked child inherits the parent's OpenBLAS and CasADi
  threads and locks in whatever state they were (a hang seen with Dask workers), and ``spawn`` is
  what macOS and Windows use anyway. A spawned worker imports wb_ocp afresh (about 1 s with CasADi),
  so work goes to a pool only when it pays: more than one job and more than one worker.
* Work travels as plain data (plant specs, solution dicts): every worker builds its own solvers
  (the cache of :mod:`wb_ocp.ocp.cache` is per process).
"""

from __future__ import annotations

import multiprocessing
from concurrent.futures import ProcessPoolExecutor
from typing import Any

START_METHOD = "spawn"


def worth_a_pool(jobs: int, workers: int) -> bool:
    """Whether ``jobs`` independent jobs should go to a pool of ``workers`` processes."""
    return jobs > 1 and workers > 1


def process_pool(workers: int) -> ProcessPoolExecutor:
    """A pool of ``workers`` processes under the policy above."""
    return ProcessPoolExecutor(max_workers=workers, mp_context=multiprocessing.get_context(START_METHOD))


def progress_bar(total: int | None, desc: str, disable: bool = False) -> Any:
    """The tqdm bar of a long run (cycle moves, sweep values, the demo's designs) on stderr, gone when done."""
    import sys

    from tqdm import tqdm

    return tqdm(total=total, desc=desc, disable=disable, file=sys.stderr, leave=False)
