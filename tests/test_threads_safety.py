"""A cycle's moves designed in threads (wb_ocp.parallel): the same designs as one after the other, and the
shared pieces (the solver cache, buffered Functions, the native solvers) safe between threads.

Source of every expected number: the same computation run in one thread (a design does not depend on the
threads; the numbers must agree bit for bit). Without :func:`wb_ocp.parallel.native_solver` two threads in one
IPOPT crashed the process and two in one DAQP ``conic`` returned other numbers (CasADi 3.8.2), which the
IPOPT (s-curve) and QP tests below would show.
"""

from __future__ import annotations

import threading
import time

import casadi as ca
import numpy as np
import pytest

import wb_ocp.cycle as cycle_module
from tests.conftest import PROBLEMS
from wb_ocp import parallel
from wb_ocp.cycle import solve_cycle
from wb_ocp.errors import ProblemError
from wb_ocp.io import load_problem
from wb_ocp.numeric import Buffered
from wb_ocp.ocp.cache import Cache
from wb_ocp.ocp.problem import Cycle, Move
from wb_ocp.parallel import auto_threads, threads_supported
from wb_ocp.plants import LinearWireBonder


def _same_moves(a, b):
    assert [m.index for m in a.moves] == [m.index for m in b.moves]
    for x, y in zip(a.moves, b.moves):
        assert x.move_time_s == y.move_time_s and x.solution.status == y.solution.status
        np.testing.assert_array_equal(x.solution.command.values, y.solution.command.values)
        np.testing.assert_array_equal(x.solution.command.knots_s, y.solution.command.knots_s)
        assert x.report == y.report
    assert a.cycle_time_s == b.cycle_time_s


def _thread_names(monkeypatch):
    names = []
    design = cycle_module._design_move

    def recording(job):
        names.append(threading.current_thread().name)
        return design(job)

    monkeypatch.setattr(cycle_module, "_design_move", recording)
    return names


def test_robust_bond_cycle_in_two_threads_is_the_cycle_in_order(monkeypatch):
    """problems/bond_cycle.toml (nonlinear + lag, robust 2, 20 kHz): the arc Newton, the sampled search's
    LPs and QPs and the DOP853 checks of five moves, two at a time."""
    prob = load_problem(PROBLEMS / "bond_cycle.toml")
    in_order = solve_cycle(prob, threads=1)
    names = _thread_names(monkeypatch)
    seen = []
    threaded = solve_cycle(prob, threads=2, progress=lambda k, n, cm: seen.append((k, n, cm.index)))
    _same_moves(in_order, threaded)
    assert all(n.startswith("wb_ocp") for n in names) and len(set(names)) == 2  # both threads designed
    assert [k for k, _, _ in seen] == [1, 2, 3, 4, 5] and sorted(i for _, _, i in seen) == [1, 2, 3, 4, 5]
    assert all(m.solution.status == "optimal" for m in threaded.moves)


def test_ipopt_designs_in_threads_are_the_designs_in_order(monkeypatch):
    """S-curve moves on the linear model: IPOPT solves of one cached multiple-shooting solver, two threads."""
    names = _thread_names(monkeypatch)
    plant = LinearWireBonder()
    cyc = Cycle.build(np.radians([30.3, 0.0, 16.5, 0.0]), ["a", "b", "c"], 0.1608,
                      Move(0.0, 1.0, torque_limit=1.6949, vibration_limit=10.0))
    in_order = solve_cycle(plant, cyc, front_end="s-curve", threads=1)
    threaded = solve_cycle(plant, cyc, front_end="s-curve", threads=2)
    _same_moves(in_order, threaded)
    assert len(set(names[len(cyc.moves):])) == 2
    # by default IPOPT's front ends stay in one thread (IPOPT runs one at a time: threads would not pay)
    del names[:]
    _same_moves(in_order, solve_cycle(plant, cyc, front_end="s-curve"))
    assert set(names) == {"MainThread"}


def test_smoothing_qps_in_threads_give_the_numbers_of_one_thread():
    from wb_ocp.front_ends.bang_bang.sampled import solve_qp

    rng = np.random.default_rng(7)
    n, m = 40, 20
    H, A = np.eye(n) * 2.0, rng.normal(size=(m, n))
    gs = [rng.normal(size=n) for _ in range(120)]

    def run(g):
        x, plugin = solve_qp(H, g, A, -np.ones(m), np.ones(m), -np.ones(n), np.ones(n), np.zeros(n))
        return x, plugin

    want = [run(g) for g in gs]
    got: list = [None] * len(gs)

    def worker(k0):
        for k in range(k0, len(gs), 2):
            got[k] = run(gs[k])

    threads = [threading.Thread(target=worker, args=(k,)) for k in (0, 1)]
    [t.start() for t in threads]
    [t.join() for t in threads]
    for (xw, pw), (xg, pg) in zip(want, got):
        assert pw == pg and np.array_equal(xw, xg)


def test_a_buffered_function_shared_by_threads_gives_each_its_own_numbers():
    x, u = ca.SX.sym("x", 4), ca.SX.sym("u")
    e = x
    for _ in range(10):
        e = ca.sin(e) * 0.9 + ca.cos(e) * u
    f = ca.Function("f", [x, u], [e, ca.jacobian(e, x)]).mapaccum("f", 100)
    b = Buffered(f)
    rng = np.random.default_rng(3)
    inputs = [(rng.normal(size=4), float(rng.normal())) for _ in range(400)]
    want = [[np.array(v).ravel(order="F") for v in f(*a)] for a in inputs]
    got: list = [None] * len(inputs)

    def worker(k0):
        for k in range(k0, len(inputs), 2):
            got[k] = b(*inputs[k])

    threads = [threading.Thread(target=worker, args=(k,)) for k in (0, 1)]
    [t.start() for t in threads]
    [t.join() for t in threads]
    for w, g in zip(want, got):
        assert all(np.array_equal(p, q) for p, q in zip(w, g))


def test_the_cache_keeps_one_object_per_key_between_threads():
    cache = Cache(size=4)
    builds = []

    def build():
        time.sleep(0.02)  # both threads miss before either stores
        obj = object()
        builds.append(obj)
        return obj

    got = [None] * 6

    def worker(i):
        got[i] = cache.get("k", build)

    threads = [threading.Thread(target=worker, args=(i,)) for i in range(6)]
    [t.start() for t in threads]
    [t.join() for t in threads]
    assert len({id(o) for o in got}) == 1 and any(got[0] is b for b in builds)  # every thread: the one stored
    assert cache.hits + cache.misses == 6 and len(cache) == 1
    for k in range(10):  # LRU eviction still holds
        cache.get(k, object)
    assert len(cache) == 4 and "k" not in cache


def test_thread_count_input(monkeypatch):
    assert threads_supported()  # the PyPI wheel's flags (CasadiMeta.compiler_flags())
    assert auto_threads(5, cores=2) == 2 and auto_threads(1, cores=8) == 1 and auto_threads(3, cores=1) == 1
    monkeypatch.setattr(parallel, "threads_supported", lambda: False)  # another CasADi build: one thread
    assert auto_threads(5, cores=2) == 1
    monkeypatch.undo()
    cyc = Cycle.build(np.radians([30.3, 0.0]), ["a"], 0.1, Move(0.0, 1.0, torque_limit=1.6949))
    for bad in (0, "many", 2.5):
        with pytest.raises(ProblemError, match=r"threads: .*integer in \[1, 64\]"):
            solve_cycle(LinearWireBonder(), cyc, threads=bad)


def test_auto_threads_run_a_rerun_of_the_same_moves_in_one_thread(monkeypatch):
    """``threads="auto"``: two bang-bang moves cold in one thread per core (2 on a 2-core machine, monkeypatched
    so on any), re-run warm from their own designs in one (each is then a warm re-solve and the GIL-bound check:
    0.10 s in two threads against 0.08 s in one, bench_cycle_speed), and threaded again when one warm start is
    of another move. The designs are the same either way (the warm ones from the cold ones: the same moves)."""
    monkeypatch.setattr(parallel, "usable_cores", lambda: 2)
    cyc = Cycle.build(np.radians([30.3, 0.0, 20.0]), ["down", "up"], 0.1, Move(0.0, 1.0, torque_limit=1.6949))
    cold = solve_cycle(LinearWireBonder(), cyc)
    assert cold.meta["threads"] == 2 and cold.meta["workers"] == 1
    sols = [m.solution for m in cold.moves]
    warm = solve_cycle(LinearWireBonder(), cyc, warm_start=sols)
    assert warm.meta["threads"] == 1
    for a, b in zip(cold.moves, warm.moves):
        assert b.move_time_s == pytest.approx(a.move_time_s, rel=1e-9)
    other = solve_cycle(LinearWireBonder(), cyc, warm_start=[sols[0], sols[0]])  # move 1's design for move 2 too
    assert other.meta["threads"] == 2
    assert solve_cycle(LinearWireBonder(), cyc, threads=1).meta["threads"] == 1
