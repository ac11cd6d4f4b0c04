"""Small helpers shared by the benchmark scripts: timing, environment record, JSON + Markdown output.

Results go to ``benchmarks/results/<name>.json`` (machine-readable, every number) and
``benchmarks/results/<name>.md`` (a table for people). Both are written atomically.

The speed benchmarks (``bench_linear.py``, ``bench_nonlinear.py``, ``bench_cycle.py``,
``bench_scaling.py``) share one protocol, :func:`interleaved`: every (case, method) runs in a
**fresh process** (``python bench_X.py --worker SPEC``), which imports everything, loads the
IPOPT and HiGHS libraries once on a trivial problem (library loading counts as import), then
times *cold* = build + first solve and *warm* = further solves of the built problem; the rounds
interleave the methods of a case (rotating their order) so that the load of a shared machine
hits all of them alike; the tables report medians over the rounds and ratios of medians.
The wb_ocp under test is whatever ``import wb_ocp`` gives (set ``PYTHONPATH`` to a checkout).
"""

from __future__ import annotations

import cProfile
import io
import json
import math
import os
import platform
import pstats
import statistics
import subprocess
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from wb_ocp.io import write_atomic

RESULTS = Path(__file__).resolve().parent / "results"


def environment() -> dict[str, Any]:
    """Versions, CPU and load average at the time of the run (timings depend on them)."""
    import casadi
    import numpy
    import scipy

    import wb_ocp

    env: dict[str, Any] = {
        "date_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
        "python": platform.python_version(),
        "platform": platform.platform(),
        "processor": platform.processor() or platform.machine(),
        "cpu_count": os.cpu_count(),
        "wb_ocp": wb_ocp.__version__,
        "casadi": casadi.__version__,
        "numpy": numpy.__version__,
        "scipy": scipy.__version__,
    }
    if hasattr(os, "getloadavg"):
        env["load_average_1_5_15"] = [round(v, 2) for v in os.getloadavg()]
    return env


class Stopwatch:
    """Context manager measuring wall time and process CPU time (all threads) of a block, in s."""

    def __enter__(self) -> "Stopwatch":
        self._w, self._c = time.perf_counter(), time.process_time()
        return self

    def __exit__(self, *exc: Any) -> None:
        self.wall_s = time.perf_counter() - self._w
        self.cpu_s = time.process_time() - self._c


def timing_summary(times_s: Sequence[float]) -> dict[str, Any]:
    """First (cold) time, and median/min/max of the later (warm) times; ``None`` if absent."""
    times = [float(t) for t in times_s]
    warm = times[1:]
    return {
        "first_s": times[0] if times else None,
        "warm_median_s": statistics.median(warm) if warm else None,
        "warm_min_s": min(warm) if warm else None,
        "warm_max_s": max(warm) if warm else None,
        "median_all_s": statistics.median(times) if times else None,
        "all_s": times,
    }


def clean_json(o: Any) -> Any:
    """JSON-able copy: numpy scalars/arrays to Python, non-finite floats to strings."""
    if isinstance(o, dict):
        return {str(k): clean_json(v) for k, v in o.items()}
    if isinstance(o, (list, tuple)):
        return [clean_json(v) for v in o]
    if hasattr(o, "tolist"):
        return clean_json(o.tolist())
    if isinstance(o, float) and not math.isfinite(o):
        return str(o)
    return o


def markdown_table(headers: Sequence[str], rows: Sequence[Sequence[Any]]) -> str:
    """A GitHub Markdown table; cells are ``str()``-ed (format numbers before)."""
    lines = ["| " + " | ".join(headers) + " |", "|" + "|".join("---" for _ in headers) + "|"]
    lines += ["| " + " | ".join(str(c) for c in row) + " |" for row in rows]
    return "\n".join(lines) + "\n"


def write_results(name: str, data: dict[str, Any], markdown: str, folder: Path = RESULTS) -> tuple[Path, Path]:
    """Write ``<name>.json`` and ``<name>.md`` into ``folder``; returns both paths."""
    j = write_atomic(folder / f"{name}.json", json.dumps(clean_json(data), indent=2) + "\n")
    m = write_atomic(folder / f"{name}.md", markdown)
    return j, m


# ---------------------------------------------------------------------------------------------
# fresh-process, interleaved timing protocol (see the module docstring)

#: Environment of every worker process: one BLAS thread (tiny matrices; see bench notes).
BLAS_ENV = {"OPENBLAS_NUM_THREADS": "1", "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}


@dataclass
class Outcome:
    """What one method's solve returns: the command to re-simulate and a few numbers."""

    move_time_s: float | None
    command: Any = None
    iterations: int | None = None
    status: str = "ok"
    extra: dict[str, Any] = field(default_factory=dict)


def preload_libraries() -> None:
    """Load the IPOPT plugin and HiGHS on trivial problems, and import every module of wb_ocp, so that no
    method's cold time pays a library's loading or an import (wb_ocp imports some of its modules only when
    a design needs them; on a machine that writes no bytecode cache, ``PYTHONDONTWRITEBYTECODE``, each of
    those imports compiles its source again: ~30 ms in a warm bond cycle)."""
    import importlib
    import pkgutil

    import casadi as ca
    import highspy  # noqa: F401  (the sampled search's LPs; wb_ocp imports it on first use)
    import scipy.integrate  # noqa: F401  (the re-simulation's solve_ivp, likewise)
    from scipy.optimize import linprog

    import wb_ocp

    for m in pkgutil.walk_packages(wb_ocp.__path__, "wb_ocp."):
        if not m.name.endswith("__main__"):  # (that one runs the command line)
            importlib.import_module(m.name)

    x = ca.SX.sym("x")
    ca.nlpsol("preload", "ipopt", {"x": x, "f": (x - 1) ** 2},
              {"print_time": False, "ipopt.print_level": 0, "ipopt.sb": "yes"})(x0=0)
    linprog([1.0], bounds=[(0, 1)], method="highs")


def time_cold_warm(make: Callable[[], Callable[[], Outcome]], warm: int) -> tuple[Outcome, float, list[float]]:
    """``cold`` = ``make()`` (build) + the first call; then ``warm`` further calls of the built solver."""
    t0 = time.perf_counter()
    solver = make()
    out = solver()
    cold = time.perf_counter() - t0
    warm_s = []
    for _ in range(warm):
        t0 = time.perf_counter()
        out = solver()
        warm_s.append(time.perf_counter() - t0)
    return out, cold, warm_s


def spawn_worker(script: Path, spec: dict[str, Any], timeout_s: float) -> dict[str, Any]:
    """Run ``python script --worker SPEC`` in a fresh process; its last stdout line is the JSON result."""
    env = {**os.environ, **BLAS_ENV}
    # wb_ocp as on a fresh machine: no compiled Functions from the user's disk cache (they load even with
    # compiling off), unless the caller chose a cache folder
    env.setdefault("WB_OCP_CACHE_DIR", "off")
    t0 = time.perf_counter()
    try:
        p = subprocess.run([sys.executable, str(script), "--worker", json.dumps(spec)], capture_output=True,
                           text=True, env=env, timeout=timeout_s)
    except subprocess.TimeoutExpired:
        return {"status": f"timeout after {timeout_s:.0f} s", "failed": True}
    lines = [ln for ln in p.stdout.splitlines() if ln.startswith("{")]
    if p.returncode != 0 or not lines:
        tail = (p.stderr or p.stdout).strip().splitlines()[-3:]
        return {"status": "worker failed: " + " | ".join(tail)[:300], "failed": True}
    out = json.loads(lines[-1])
    out["process_wall_s"] = time.perf_counter() - t0
    return out


def interleaved(script: Path, groups: Sequence[Sequence[dict[str, Any]]], rounds: int, timeout_s: float = 900.0,
                log: Callable[[str], None] | None = None) -> list[list[list[dict[str, Any]]]]:
    """Run every spec of every group ``rounds`` times, one fresh process each, interleaved.

    Round ``k`` runs group after group; inside a group (the methods of one case) the order is
    rotated by ``k``. A spec's ``"rounds"`` key caps its own number of rounds (slow peers).
    Round 0 asks the worker to verify its command (``spec["verify"] = True``).
    Returns ``runs[group][spec][round]``.
    """
    runs = [[[] for _ in g] for g in groups]
    for k in range(rounds):
        for gi, g in enumerate(groups):
            order = list(range(len(g)))
            order = order[k % len(order):] + order[:k % len(order)] if order else order
            for si in order:
                spec = g[si]
                if k >= spec.get("rounds", rounds):
                    continue
                res = spawn_worker(script, {**spec, "verify": k == 0}, timeout_s)
                runs[gi][si].append(res)
                if log:
                    log(f"round {k + 1}/{rounds} {spec.get('label', spec)}: cold {_fmt(res.get('cold_s'))} s, "
                        f"warm {_fmt(median_or_none(res.get('warm_s') or []))} s, {res.get('status')}")
    return runs


def _fmt(v: float | None) -> str:
    return "-" if v is None else f"{v:.3f}"


def median_or_none(v: Sequence[float | None]) -> float | None:
    vals = [float(x) for x in v if x is not None]
    return statistics.median(vals) if vals else None


def summarise_runs(runs: Sequence[dict[str, Any]]) -> dict[str, Any]:
    """Medians over rounds: cold, warm (median of each round's warm median); round 0's outcome."""
    ok = [r for r in runs if not r.get("failed")]
    first = runs[0] if runs else {}
    return {
        "rounds": len(runs), "rounds_ok": len(ok),
        "cold_median_s": median_or_none([r.get("cold_s") for r in ok]),
        "warm_median_s": median_or_none([median_or_none(r.get("warm_s") or []) for r in ok]),
        "cold_all_s": [r.get("cold_s") for r in ok],
        "status": first.get("status"), "move_time_s": first.get("move_time_s"),
        "iterations": first.get("iterations"), "verify": first.get("verify"), "extra": first.get("extra", {}),
    }


def ratio(a: float | None, b: float | None) -> float | None:
    """``a / b`` (a peer's time over wb_ocp's), ``None`` if either is missing."""
    return None if a is None or b is None or b <= 0 else a / b


def profile_top(fn: Callable[[], Any], top: int = 30) -> dict[str, Any]:
    """cProfile ``fn()``: wall time and the ``top`` functions by cumulative and by own time."""
    prof = cProfile.Profile()
    t0 = time.perf_counter()
    prof.enable()
    fn()
    prof.disable()
    wall = time.perf_counter() - t0
    st = pstats.Stats(prof, stream=io.StringIO())

    def rows(key: str) -> list[dict[str, Any]]:
        st.sort_stats(key)
        out = []
        for func in st.fcn_list[:top]:  # type: ignore[attr-defined]
            cc, nc, tt, ct, _ = st.stats[func]  # type: ignore[attr-defined]
            fname, line, name = func
            short = "/".join(Path(fname).parts[-2:]) if fname != "~" else ""
            out.append({"function": f"{short}:{line}({name})" if short else name, "ncalls": nc,
                        "tottime_s": tt, "cumtime_s": ct})
        return out

    return {"wall_s": wall, "by_cumulative": rows("cumulative"), "by_tottime": rows("tottime")}


def profile_markdown(p: dict[str, Any], top: int = 10) -> str:
    """Markdown of a :func:`profile_top` result: the ``top`` functions by own time, then the Python
    functions by cumulative time (where the time goes, stage by stage)."""
    own = [[f"`{r['function']}`", r["ncalls"], f"{r['tottime_s']:.3f}", f"{r['cumtime_s']:.3f}"]
           for r in p["by_tottime"][:top]]
    cum = [[f"`{r['function']}`", r["ncalls"], f"{r['tottime_s']:.3f}", f"{r['cumtime_s']:.3f}"]
           for r in p["by_cumulative"] if ".py:" in r["function"]][:top]
    head = ["function", "calls", "own s", "cumulative s"]
    return ("By own time:\n\n" + markdown_table(head, own) + "\nPython functions by cumulative time:\n\n"
            + markdown_table(head, cum))


def worker_entry(argv: Sequence[str], run: Callable[[dict[str, Any]], dict[str, Any]]) -> bool:
    """If ``argv`` is ``--worker SPEC``: preload libraries, run ``run(spec)``, print its JSON; True."""
    if len(argv) < 2 or argv[0] != "--worker":
        return False
    spec = json.loads(argv[1])
    preload_libraries()
    out = run(spec)
    line = json.dumps(clean_json(out))
    print(line, flush=True)
    try:  # every result also goes to a run log, so an interrupted driver's rounds can be rebuilt
        with open(runlog_path(sys.argv[0]), "a") as fh:
            fh.write(json.dumps({"spec": clean_json(spec), "result": json.loads(line)}) + "\n")
    except OSError:
        pass
    return True


def runlog_path(script: str | Path) -> Path:
    """Where the workers of ``script`` append their results (``$WB_BENCH_RUNLOG_DIR``, default /tmp): one
    file per script path and ``PYTHONPATH`` (the wb_ocp under test), so checkouts do not mix."""
    import hashlib

    folder = Path(os.environ.get("WB_BENCH_RUNLOG_DIR", "/tmp"))
    key = f"{Path(script).resolve()}|{os.environ.get('PYTHONPATH', '')}"
    return folder / f"wb_ocp_{Path(script).stem}_{hashlib.sha1(key.encode()).hexdigest()[:8]}_runs.jsonl"


def runs_from_log(script: str | Path, groups: Sequence[Sequence[dict[str, Any]]], rounds: int
                  ) -> list[list[list[dict[str, Any]]]]:
    """Rebuild :func:`interleaved`'s ``runs`` from the run log (specs matched by their label), keeping
    the last ``rounds`` results of each spec; an interrupted run gives fewer rounds, never invented ones."""
    by_label: dict[str, list[dict[str, Any]]] = {}
    path = runlog_path(script)
    for ln in path.read_text().splitlines() if path.exists() else []:
        try:
            rec = json.loads(ln)
        except ValueError:
            continue
        by_label.setdefault(str(rec["spec"].get("label")), []).append(rec["result"] | {"verified":
                                                                                       rec["spec"].get("verify")})
    out = []
    for g in groups:
        row = []
        for spec in g:
            res = by_label.get(str(spec.get("label")), [])[-spec.get("rounds", rounds):]
            res.sort(key=lambda r: not r.get("verified"))  # the verified round first (summarise_runs reads it)
            row.append(res)
        out.append(row)
    return out


def fmt_s(v: float | None, digits: int = 3) -> str:
    """Seconds for a table (``-`` if missing)."""
    return "-" if v is None else f"{v:.{digits}f}"


def fmt_ratio(v: float | None) -> str:
    """A ratio for a table (``-`` if missing)."""
    return "-" if v is None else f"{v:.2f}×"


def last_logged(script: str | Path, method: str) -> dict[str, Any] | None:
    """The last logged result of ``method`` (e.g. the profile worker) in ``script``'s run log."""
    path = runlog_path(script)
    found = None
    for ln in path.read_text().splitlines() if path.exists() else []:
        try:
            rec = json.loads(ln)
        except ValueError:
            continue
        if rec["spec"].get("method") == method:
            found = rec["result"]
    return found


def stage_markdown(cases: Sequence[dict[str, Any]]) -> str:
    """wb_ocp's stages per case (IPOPT iterations and solve time, from round 0): where its time goes."""
    rows = []
    for c in cases:
        w = c["methods"].get("wb_ocp", {})
        stages = (w.get("extra") or {}).get("stages") or []
        if stages:
            rows.append([c["move"], c["robust"], "; ".join(
                f"{s.get('stage')}: {s.get('iterations')} it, {s.get('solve_time_s') or 0:.2f} s" for s in stages),
                f"{w.get('cold_median_s') or 0:.2f}"])
    if not rows:
        return ""
    return markdown_table(["move", "r", "wb_ocp stages (round 0: IPOPT iterations, solve time)", "cold median (s)"],
                          rows)


def claim_markdown(cases: Sequence[dict[str, Any]], summary: dict[str, Any], peers: Sequence[str],
                   exclude: Sequence[str] = ()) -> str:
    """The headline, computed from the run: wb_ocp's speed against the fastest converged peer of each
    case (cold and warm, as "x faster" or "x slower"), and how much longer the peers' moves are."""
    per = summary.get("per_case", [])
    cold = [c["speedup_cold_vs_best"] for c in per if c.get("speedup_cold_vs_best")]
    warm = [c["speedup_warm_vs_best"] for c in per if c.get("speedup_warm_vs_best")]

    def say(v: list[float]) -> str:
        if not v:
            return "no converged peer"
        lo, med, hi = min(v), statistics.median(v), max(v)
        if hi < 1:
            return f"wb_ocp is {1 / hi:.1f}-{1 / lo:.1f}x slower (median {1 / med:.1f}x)"
        if lo >= 1:
            return f"wb_ocp is {lo:.1f}-{hi:.1f}x faster (median {med:.1f}x)"
        return f"wb_ocp ranges from {1 / lo:.1f}x slower to {hi:.1f}x faster (median ratio {med:.2f})"

    dts = []
    for c in cases:
        w = c["methods"].get("wb_ocp", {}).get("move_time_s")
        for k, m in c["methods"].items():
            if k in peers and k not in exclude and w is not None and m.get("move_time_s") is not None:
                dts.append((m["move_time_s"] - w) * 1e6)
    longer = (f" The peers' moves are {min(dts):+.2f} to {max(dts):+.2f} µs longer than wb_ocp's (their grid "
              "quantises the switch times); every command was re-simulated independently.") if dts else ""
    return (f"**Result of this run** (against the fastest converged peer of each case, {len(per)} cases): "
            f"cold, {say(cold)}; warm, {say(warm)}.{longer}\n")


#: The five thesis moves on the nonlinear slider crank (``problems/nonlinear/*.toml``) and the robust orders
#: of the benchmarks that sweep them with and without the amplifier lag.
NONLINEAR_MOVES = ("descent_first_bond", "ascent_loop", "descent_second_bond", "ascent_clamp", "rise_reset")
NONLINEAR_ROBUST = (0, 1, 2)


def timed_design(call: Callable[[], Any]) -> tuple[Any, dict[str, Any]]:
    """``call()`` (a design) timed: ``(solution, row)`` with the row's ``cold_s``, ``status`` and ``move_time_s``;
    if it raises, ``(None, row)`` with the failure as the row's status (a failed design is a row, not a crash)."""
    t0 = time.perf_counter()
    try:
        sol = call()
    except Exception as exc:
        return None, {"cold_s": time.perf_counter() - t0, "status": f"failed: {type(exc).__name__}: {exc}"[:200],
                      "failed": True}
    return sol, {"cold_s": time.perf_counter() - t0, "status": sol.status, "move_time_s": sol.move_time_s}


def nonlinear_case(spec: dict[str, Any]) -> tuple[Any, Any, Any]:
    """``(problem, plant, move)`` of a nonlinear sweep's ``spec``: the move's problem file (``move``), the slider
    crank of its parameters with or without the lag (``lag``), and its move, or the one between ``start_deg``
    and ``end_deg`` if given (a random case, on the problem file's settings)."""
    import math

    from wb_ocp.io import load_problem
    from wb_ocp.plants.slider_crank import NonlinearWireBonder

    prob = load_problem(Path(__file__).resolve().parent.parent / "problems" / "nonlinear" / f"{spec['move']}.toml")
    move = prob.move
    if "start_deg" in spec:
        move = move.replace(start=math.radians(spec["start_deg"]), end=math.radians(spec["end_deg"]))
    return prob, NonlinearWireBonder(prob.plant.params, amplifier_lag=spec["lag"]), move


def nonlinear_thesis_cases(moves: Sequence[str]) -> list[dict[str, Any]]:
    """The nonlinear sweep: every move at every robust order of :data:`NONLINEAR_ROBUST`, lag off and on."""
    return [{"move": m, "robust": r, "lag": lag} for lag in (False, True) for r in NONLINEAR_ROBUST for m in moves]


def nonlinear_sweep(script: Path, methods: Sequence[str], cases: Sequence[dict[str, Any]], rounds: int,
                    timeout_s: float, **extra: Any) -> list[dict[str, Any]]:
    """Every method on every case (a dict with ``move``, ``robust``, ``lag`` and whatever else the worker reads),
    each in a fresh process, interleaved (:func:`interleaved`; ``extra`` goes into every spec). One row per
    case: the case's keys and per method its first successful run with the median ``cold_s`` over the rounds
    (``failed`` when no round succeeded)."""
    groups = [[{"method": k, **extra, **c, "label": f"{c.get('label', c['move'])} r={c['robust']} lag={c['lag']} {k}"}
               for k in methods] for c in cases]
    runs = interleaved(script, groups, rounds, timeout_s, log=lambda s: print(s, flush=True))
    out = []
    for c, per in zip(cases, runs):
        row: dict[str, Any] = dict(c)
        for k, rs in zip(methods, per):
            ok = [x for x in rs if not x.get("failed")]
            row[k] = {**(ok[0] if ok else rs[0]), "cold_s": median_or_none([x.get("cold_s") for x in ok]),
                      "failed": not ok}
        out.append(row)
    return out
