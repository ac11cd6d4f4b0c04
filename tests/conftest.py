import atexit
import os
import shutil
import tempfile
from pathlib import Path

import pytest
from hypothesis import settings

# Random tests draw only valid inputs; in CI they also run derandomized (a fixed seed, no example
# database), so a CI verdict never depends on luck. Locally they explore, keeping their database out
# of the checkout (``.hypothesis/`` is git-ignored). ``--hypothesis-profile=ci`` selects it by hand.
settings.register_profile("ci", derandomize=True, database=None, print_blob=True)
if os.environ.get("CI"):
    settings.load_profile("ci")

os.environ.setdefault("MPLBACKEND", "Agg")
# Small-matrix BLAS calls (scipy expm of 6x6 in the switching-function check) run ~100x slower with
# OpenBLAS threads on a loaded machine (measured 27 ms vs 0.22 ms per expm); one thread is always faster here.
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
# The run's own on-disk cache (wb_ocp.ocp.cache: saved and compiled Functions), empty at the start and removed at
# the end: a developer's ~/.cache/wb_ocp (filled by the benchmarks or the demo) would otherwise run compiled code
# where a fresh CI machine runs CasADi's virtual machine. A WB_OCP_CACHE_DIR set by the user is kept.
if "WB_OCP_CACHE_DIR" not in os.environ:
    os.environ["WB_OCP_CACHE_DIR"] = tempfile.mkdtemp(prefix="wb_ocp_test_cache_")
    atexit.register(shutil.rmtree, os.environ["WB_OCP_CACHE_DIR"], True)

ROOT = Path(__file__).resolve().parent.parent
PROBLEMS = ROOT / "problems"


@pytest.fixture
def problems_dir() -> Path:
    return PROBLEMS
