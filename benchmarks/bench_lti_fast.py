"""Speed of the bang-bang LTI fast path (issue 11 item 2) against the strongest linear peers, same run.

For thesis moves (``problems/thesis/*.toml``: linear plant, Table 7.3 inertia factors) and robust
orders 0..3, each method runs in a **fresh process** (``cold`` = build + first solve, imports excluded:
every module the method uses is imported before the clock starts; that includes scipy.optimize and
casadi for everyone), then re-solves in the same process:

* **wb_ocp** -- ``wb_ocp.solve(plant, move, robust=r)``: the LTI fast path (structure LP + exact Newton +
  Pontryagin's check; IPOPT only if a check fails). ``warm`` = the same call again (no warm start);
  ``warm_start`` = ``solve(..., warm_start=previous)`` of the same move; ``nearby`` = a warm start for
  the move 1 degree longer; ``resolve`` = ``wb_ocp.resolve(previous, move=nearby)`` (Newton only).
* **wb_ocp IPOPT path** -- the same with ``lti_fast=False`` (today's grid + arcs NLP stages), for reference.
* **condensed SX nlpsol** and **HiGHS min-peak LP + Brent root in T** -- the peers of issue 11, taken
  from ``benchmarks/bench_linear.py`` (``make_nlpsol``, ``make_lp``; N = 200 intervals); if this
  checkout's copy does not have them yet, from the ``bench`` engineer's worktree (read only).

Rounds are interleaved (every method of every case once per round); the tables give medians.
Ratios are peer time / wb_ocp time (> 1: wb_ocp faster). Run::

    PYTHONPATH=$PWD OPENBLAS_NUM_THREADS=1 python benchmarks/bench_lti_fast.py [--rounds 3] [--quick] [--name NAME]

Writes ``benchmarks/results/lti_fast.json`` and ``lti_fast.md`` (``NAME.json`` and ``NAME.md`` with ``--name``).
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import math
import os
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))

MOVES = ("descent_first_bond", "ascent_loop", "descent_second_bond", "ascent_clamp", "rise_reset")
ROBUST = (0, 1, 2, 3)
METHODS = ("wb_ocp", "wb_ocp_ipopt", "nlpsol", "lp")
PEERS = ("nlpsol", "lp")
LABELS = {"wb_ocp": "wb_ocp (LTI fast path)", "wb_ocp_ipopt": "wb_ocp IPOPT path (lti_fast=false)",
          "nlpsol": "condensed SX nlpsol (exact ZOH, IPOPT)", "lp": "HiGHS min-peak LP + Brent root"}
BENCH_WORKTREE = Path("/work/wt_bench/benchmarks/bench_linear.py")
WARM_REPEATS = 5


def _peers_module() -> Any:
    """``bench_linear`` with the issue-11 peers (``make_nlpsol``, ``make_lp``, ``Case``)."""
    for path in (HERE / "bench_linear.py", BENCH_WORKTREE):
        if path.exists() and "def make_lp" in path.read_text():
            sys.path.insert(0, str(path.parent))
            spec = importlib.util.spec_from_file_location("bench_linear_peers", path)
            mod = importlib.util.module_from_spec(spec)
            spec.loader.exec_module(mod)
            return mod
    raise RuntimeError("no bench_linear.py with make_lp/make_nlpsol found")


def _median(v: list[float]) -> float | None:
    v = sorted(x for x in v if x is not None)
    return v[len(v) // 2] if v else None


def worker(spec: dict[str, Any]) -> dict[str, Any]:
    """One (method, move, robust) in this fresh process."""
    method, move, r = spec["method"], spec["move"], int(spec["robust"])
    # imports, excluded from the clock (for every method)
    import casadi  # noqa: F401
    import scipy.linalg  # noqa: F401
    import scipy.optimize  # noqa: F401
    import scipy.sparse  # noqa: F401

    import wb_ocp.front_ends.bang_bang.lti  # noqa: F401
    from wb_ocp.design import resolve, solve
    from wb_ocp.io import load_problem

    prob = load_problem(HERE.parent / "problems" / "thesis" / f"{move}.toml")
    out: dict[str, Any] = {}
    if method in ("wb_ocp", "wb_ocp_ipopt"):
        kw = {} if method == "wb_ocp" else {"lti_fast": False}
        t0 = time.perf_counter()
        try:
            sol = solve(prob.plant, prob.move, robust=r, **kw)
        except Exception as exc:  # a failure is a result
            return {"failed": f"{type(exc).__name__}: {str(exc)[:160]}"}
        out["cold_s"] = time.perf_counter() - t0
        warm = []
        for _ in range(WARM_REPEATS):
            t0 = time.perf_counter()
            solve(prob.plant, prob.move, robust=r, **kw)
            warm.append(time.perf_counter() - t0)
        out["warm_s"], out["warm_min_s"] = _median(warm), min(warm)
        near_move = prob.move.replace(end=prob.move.end + math.copysign(math.radians(1.0), prob.move.end
                                                                         - prob.move.start))
        for key, call in (("warm_start_s", lambda: solve(prob.plant, prob.move, robust=r, warm_start=sol, **kw)),
                          ("nearby_s", lambda: solve(prob.plant, near_move, robust=r, warm_start=sol, **kw)),
                          ("resolve_s", lambda: resolve(sol, move=near_move))):
            ts = []
            for _ in range(WARM_REPEATS):
                t0 = time.perf_counter()
                try:
                    res = call()
                except Exception:  # e.g. Newton failing: no number
                    ts = []
                    break
                ts.append(time.perf_counter() - t0)
            out[key] = _median(ts)
            out[key[:-2] + "_min_s"] = min(ts) if ts else None
            if key == "warm_start_s" and ts:
                out["warm_start_move_time_s"] = res.move_time_s
        out.update(move_time_s=sol.move_time_s, status=sol.status, iterations=sol.iterations,
                   fast=("lti_fast" in sol.checks), stages=[s["stage"] for s in sol.stats["stages"]],
                   switching_function=sol.checks.get("switching_function"))
        return out
    bl = _peers_module()
    case = bl.Case(move, r)
    t0 = time.perf_counter()
    try:
        run = bl.MAKERS[method](case, bl.N_INTERVALS)
        res = run()
    except Exception as exc:
        return {"failed": f"{type(exc).__name__}: {str(exc)[:160]}"}
    out["cold_s"] = time.perf_counter() - t0
    warm = []
    for _ in range(WARM_REPEATS):
        t0 = time.perf_counter()
        run()
        warm.append(time.perf_counter() - t0)
    out.update(warm_s=_median(warm), move_time_s=res.move_time_s, status=res.status, iterations=res.iterations)
    return out


def spawn(spec: dict[str, Any], timeout_s: float = 600.0) -> dict[str, Any]:
    env = {**os.environ, "OPENBLAS_NUM_THREADS": "1", "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1",
           "PYTHONPATH": str(HERE.parent) + os.pathsep + os.environ.get("PYTHONPATH", "")}
    try:
        p = subprocess.run([sys.executable, __file__, "--worker", json.dumps(spec)], capture_output=True, text=True,
                           env=env, timeout=timeout_s)
    except subprocess.TimeoutExpired:
        return {"failed": f"timeout after {timeout_s:.0f} s"}
    lines = [ln for ln in p.stdout.splitlines() if ln.startswith("{")]
    if p.returncode != 0 or not lines:
        return {"failed": " | ".join((p.stderr or p.stdout).strip().splitlines()[-2:])[:300]}
    return json.loads(lines[-1])


def import_time() -> dict[str, Any]:
    """``import wb_ocp; wb_ocp.solve`` in fresh processes: seconds and whether scipy.integrate is loaded."""
    code = ("import time, sys; t = time.perf_counter(); import wb_ocp; wb_ocp.solve; "
            "print(time.perf_counter() - t, 'scipy.integrate' in sys.modules, 'scipy.optimize' in sys.modules)")
    env = {**os.environ, "PYTHONPATH": str(HERE.parent)}
    runs = []
    for _ in range(3):
        p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env)
        t, integ, opt = p.stdout.split()
        runs.append((float(t), integ == "True", opt == "True"))
    return {"import_solve_s": _median([r[0] for r in runs]), "scipy_integrate_loaded": runs[0][1],
            "scipy_optimize_loaded": runs[0][2]}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--worker", help=argparse.SUPPRESS)
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--quick", action="store_true", help="descent_first_bond only, r = 0..3")
    ap.add_argument("--name", default="lti_fast", help="results file name (default lti_fast)")
    ap.add_argument("--render-only", action="store_true")
    args = ap.parse_args(argv)
    if args.worker:
        print(json.dumps(worker(json.loads(args.worker))))
        return 0
    from _common import RESULTS, environment, write_results

    if args.render_only:
        data = json.loads((RESULTS / f"{args.name}.json").read_text())
        write_results(args.name, data, markdown(data))
        return 0
    moves = ("descent_first_bond",) if args.quick else MOVES
    cases = [(m, r) for m in moves for r in ROBUST]
    runs: dict[str, dict[str, list[dict[str, Any]]]] = {f"{m} r={r}": {k: [] for k in METHODS} for m, r in cases}
    for rnd in range(args.rounds):
        for m, r in cases:
            for method in METHODS:
                if method == "wb_ocp_ipopt" and (r > 2 or rnd > 0):
                    continue  # reference answers only (slow; r = 3 exceeds its iteration limit)
                res = spawn({"method": method, "move": m, "robust": r})
                runs[f"{m} r={r}"][method].append(res)
                print(f"round {rnd + 1} {m} r={r} {method}: "
                      + (res.get("failed") or f"cold {1e3 * res['cold_s']:.1f} ms, warm {1e3 * res['warm_s']:.2f} ms"),
                      flush=True)
    rows = {}
    for key, per in runs.items():
        row: dict[str, Any] = {}
        for method, rs in per.items():
            ok = [x for x in rs if "failed" not in x]
            if not ok:
                row[method] = {"failed": rs[0]["failed"] if rs else "not run"}
                continue
            agg = {k: _median([x.get(k) for x in ok]) for k in
                   ("cold_s", "warm_s", "warm_start_s", "nearby_s", "resolve_s") if any(x.get(k) for x in ok)}
            agg.update({k: min(x[k] for x in ok if x.get(k)) for k in
                        ("warm_min_s", "warm_start_min_s", "nearby_min_s", "resolve_min_s")
                        if any(x.get(k) for x in ok)} if method == "wb_ocp" else {})
            agg["cold_min_s"] = min(x["cold_s"] for x in ok)
            agg.update({k: ok[0].get(k) for k in ("move_time_s", "status", "iterations", "fast", "stages",
                                                   "switching_function") if k in ok[0]})
            agg["runs"] = len(ok)
            row[method] = agg
        wb = row.get("wb_ocp", {})
        for k in ("cold_s", "warm_s"):
            peers = [row[p][k] for p in PEERS if k in row.get(p, {})]
            if wb.get(k) and peers:
                row[f"best_peer_{k}"] = min(peers)
                row[f"ratio_{k}"] = min(peers) / wb[k]
        ip = row.get("wb_ocp_ipopt", {})
        if wb.get("move_time_s") and ip.get("move_time_s"):
            row["rel_diff_vs_ipopt"] = wb["move_time_s"] / ip["move_time_s"] - 1.0
        rows[key] = row
    data = {"environment": environment(), "rounds": args.rounds, "cases": rows, "import": import_time(),
            "command": "PYTHONPATH=$PWD OPENBLAS_NUM_THREADS=1 python benchmarks/bench_lti_fast.py"
                       + (" --quick" if args.quick else "") + f" --rounds {args.rounds}"
                       + (f" --name {args.name}" if args.name != "lti_fast" else "")}
    j, md = write_results(args.name, data, markdown(data))
    print(f"wrote {j} and {md}")
    return 0


def _ms(v: Any) -> str:
    return "—" if v is None else f"{1e3 * v:.1f}" if v >= 0.01 else f"{1e3 * v:.2f}"


def markdown(data: dict[str, Any]) -> str:
    env = data["environment"]
    lines = ["# LTI fast path vs the linear peers (issue 11)", "",
             f"Run: `{data['command']}` on {env.get('date_utc')}, {env.get('cpu_count')} cores, load average "
             f"{env.get('load_average_1_5_15')}; {data['rounds']} interleaved rounds, fresh process per method "
             "and case, medians. Cold = build + first solve (imports excluded, for every method); warm = the "
             "same call again in that process. Ratios: best peer / wb_ocp (> 1: wb_ocp faster; target ≥ 5 cold).",
             "", "| case | wb_ocp cold | warm | warm start (same) | nearby (warm start) | resolve | "
             "nlpsol cold / warm | LP cold / warm | ratio cold | ratio warm | move time (ms) | vs IPOPT path | path |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for key, row in data["cases"].items():
        wb, nl, lp = row.get("wb_ocp", {}), row.get("nlpsol", {}), row.get("lp", {})

        def pair(d: dict[str, Any]) -> str:
            return d["failed"][:30] if "failed" in d else f"{_ms(d.get('cold_s'))} / {_ms(d.get('warm_s'))}"

        rc, rw = row.get("ratio_cold_s"), row.get("ratio_warm_s")
        rel = row.get("rel_diff_vs_ipopt")
        lines.append("| " + " | ".join([
            key, _ms(wb.get("cold_s")), _ms(wb.get("warm_s")), _ms(wb.get("warm_start_s")), _ms(wb.get("nearby_s")),
            _ms(wb.get("resolve_s")), pair(nl), pair(lp), "—" if rc is None else f"{rc:.1f}×",
            "—" if rw is None else f"{rw:.1f}×",
            "—" if wb.get("move_time_s") is None else f"{1e3 * wb['move_time_s']:.6f}",
            "—" if rel is None else f"{rel:+.1e}", "fast" if wb.get("fast") else "IPOPT fallback"]) + " |")
    lines += ["", "Least-disturbed runs (the minimum over rounds and repeats; with a load average far above the core "
              "count, medians include time slices lost to other processes):", "",
              "| case | wb_ocp cold min | warm min | warm start (same) min | nearby min | resolve min | "
              "best peer cold min |", "|---|---|---|---|---|---|---|"]
    for key, row in data["cases"].items():
        wb = row.get("wb_ocp", {})
        peer = [row[p]["cold_min_s"] for p in PEERS if "cold_min_s" in row.get(p, {})]
        lines.append("| " + " | ".join([key, _ms(wb.get("cold_min_s")), _ms(wb.get("warm_min_s")),
                                         _ms(wb.get("warm_start_min_s")), _ms(wb.get("nearby_min_s")),
                                         _ms(wb.get("resolve_min_s")), _ms(min(peer) if peer else None)]) + " |")
    ip_rows = [(k, r["wb_ocp_ipopt"]) for k, r in data["cases"].items() if "cold_s" in r.get("wb_ocp_ipopt", {})]
    if ip_rows:
        lines += ["", "Today's IPOPT path (`lti_fast = false`, one round, reference answers):", "",
                  "| case | cold (ms) | warm (ms) | move time (ms) | its switching check (sign agreement) |",
                  "|---|---|---|---|---|"]
        for k, d in ip_rows:
            sf = d.get("switching_function") or {}
            lines.append(f"| {k} | {_ms(d.get('cold_s'))} | {_ms(d.get('warm_s'))} | {1e3 * d['move_time_s']:.6f} | "
                         f"{sf.get('sign_agreement')} |")
    imp = data.get("import", {})
    lines += ["", f"`import wb_ocp; wb_ocp.solve` in a fresh process: {imp.get('import_solve_s', 0):.3f} s; "
              f"scipy.integrate loaded: {imp.get('scipy_integrate_loaded')}, scipy.optimize loaded: "
              f"{imp.get('scipy_optimize_loaded')} (both are imported on first use).", "",
              "Notes: the peers solve on a 200-interval grid (a grid-quantised time); wb_ocp gives exact switch "
              "times. `vs IPOPT path` is wb_ocp's move time relative to the IPOPT path's (where that path's own "
              "switching-function check fails, the fast path's certified extremal is shorter).", ""]
    return "\n".join(lines)


if __name__ == "__main__":
    sys.exit(main())
