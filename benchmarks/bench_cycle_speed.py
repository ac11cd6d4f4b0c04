"""Speed of the robust bond cycle (issue 11): cold in a fresh process, and warm from its own files.

``problems/bond_cycle.toml``: five moves on the nonlinear slider crank with the amplifier lag, robust
order 2, designed at the 20 kHz drive rate. Every run is a fresh Python process (``--child``); its
imports (wb_ocp, scipy.integrate, highspy) and the loading of the IPOPT plugin are excluded, as in the other
benchmarks; everything after them (building the solvers, every stage, the verification and the cycle's
evaluation) is included. Modes, interleaved round by round:

* ``cold``: no on-disk cache (``WB_OCP_CACHE_DIR=off``): what a first run on a machine costs, with the
  default threads (``threads="auto"``: the moves in one thread per core, :mod:`wb_ocp.parallel`; each run
  records how many);
* ``cold_1_thread`` / ``warm_1_thread``: the same with ``threads=1`` (one move after the other);
* ``cold_compiled``: the on-disk cache holds the compiled sample-step derivatives (made once by
  ``WB_OCP_COMPILE=1``; that compile is timed separately as ``compile_once``);
* ``warm``: warm-started from the output files of a cold run (``wb-ocp cycle --warm-start DIR``):
  the same problem, so the drive-rate stage re-solves each move's N from its own samples and takes
  over the N-1 probe; no grid stage, no arc refinement;
* ``warm_compiled``: the same with the compiled derivatives;
* ``pool_startup``: a 2-process pool (:mod:`wb_ocp.parallel`, spawn) importing wb_ocp, doing nothing.
* ``baseline_cold`` / ``baseline_warm`` (with ``--baseline ROOT``): ``cold`` and ``warm`` with another wb_ocp
  (the code before a change), in the same rounds, so the two are compared on the same host minutes.

Wall time and process CPU time (``time.process_time``: less sensitive to the other users of a
shared machine) are reported; medians over the rounds. Per-stage sums come from each move's
``stats["stages"]`` (the design's own log).

    python benchmarks/bench_cycle_speed.py [--rounds 3] [--warm-rounds 5] [--baseline ROOT]
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parent))

from _common import preload_libraries  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
PROBLEM = ROOT / "problems" / "bond_cycle.toml"
RESULTS = Path(__file__).resolve().parent / "results"


def child(out_dir: str, warm_dir: str | None, workers: int, threads: int | None) -> dict[str, Any]:
    """One run in this (fresh) process: the cycle, timed after the imports."""
    t_imp = time.perf_counter()
    import scipy.integrate  # noqa: F401  (the design's lazy imports, as the other benchmarks' cold)

    from wb_ocp.cycle import solve_cycle
    from wb_ocp.io import load_problem
    from wb_ocp.ocp import cache

    preload_libraries()  # the IPOPT plugin and HiGHS loaded before the clock, as in bench_nonlinear/bench_linear
    import_s = time.perf_counter() - t_imp
    w0, c0 = time.perf_counter(), time.process_time()
    prob = load_problem(PROBLEM)
    res = solve_cycle(prob, warm_start=warm_dir, workers=workers, **({} if threads is None else {"threads": threads}))
    wall, cpu = time.perf_counter() - w0, time.process_time() - c0
    used = res.meta.get("threads")
    if used is None:  # a baseline that does not record it
        try:
            from wb_ocp.parallel import auto_threads

            used = (threads or auto_threads(len(res.moves))) if workers == 1 else 1
        except ImportError:  # a baseline before threads: one move after the other
            used = 1
    res.save(out_dir)
    stages: dict[str, dict[str, float]] = {}
    moves = []
    for m in res.moves:
        st = m.solution.stats
        for s in st["stages"]:
            kind = ("grid" if "grid" in s["stage"] else "arcs" if "arcs" in s["stage"] else
                    "seed" if "seed" in s["stage"] else "sampled_smoothing" if "smoothing" in s["stage"] else
                    "sampled_feasible" if s.get("success") else "sampled_probe")
            d = stages.setdefault(kind, {"solve_s": 0.0, "iterations": 0, "count": 0})
            d["solve_s"] += s["solve_time_s"]
            d["iterations"] += s["iterations"]
            d["count"] += 1
        dr = m.solution.checks.get("drive_rate", {})
        moves.append({"name": m.name, "move_time_s": m.move_time_s, "samples": dr.get("samples"),
                      "solve_time_s": st["solve_time_s"], "nlp_time_s": st["nlp_time_s"],
                      "build_time_s": st["build_time_s"], "certified": dr.get("certified"),
                      "residual_m_s2": m.report.residual_vibration_m_s2, "status": m.solution.status,
                      "samples_values": list(m.solution.decision.samples or [])})
    rest = sum(m["solve_time_s"] - m["nlp_time_s"] for m in moves)
    return {"import_s": import_s, "wall_s": wall, "cpu_s": cpu, "cycle_time_s": res.cycle_time_s, "threads": used,
            "moves": moves, "stages": stages, "outside_nlp_s": rest,
            "disk": dict(getattr(cache, "DISK_COUNTS", {}))}


def pool_startup() -> dict[str, float]:
    """Wall time to start a 2-process spawn pool and import wb_ocp in both workers."""
    from wb_ocp.parallel import process_pool

    t = time.perf_counter()
    with process_pool(2) as pool:
        list(pool.map(_import_wb_ocp, range(2)))
    return {"wall_s": time.perf_counter() - t}


def _import_wb_ocp(_: int) -> float:
    t = time.perf_counter()
    import wb_ocp.cycle  # noqa: F401

    return time.perf_counter() - t


def run_child(args: list[str], env: dict[str, str]) -> dict[str, Any]:
    cmd = [sys.executable, str(Path(__file__).resolve()), "--child", *args]
    p = subprocess.run(cmd, env=env, capture_output=True, text=True, check=True)
    return json.loads(p.stdout.strip().splitlines()[-1])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--rounds", type=int, default=3, help="rounds of the cold modes")
    ap.add_argument("--warm-rounds", type=int, default=5, help="rounds of the warm modes")
    ap.add_argument("--workers", type=int, default=1, help="workers of the cycle (also runs cold with 2 once)")
    ap.add_argument("--baseline", metavar="ROOT", help="also run the cold and warm modes with the wb_ocp of ROOT "
                    "(e.g. `git archive <commit> | tar -x -C ROOT`), interleaved with the rounds")
    ap.add_argument("--child", nargs="+", help=argparse.SUPPRESS)
    a = ap.parse_args()
    if a.child:
        if a.child[0] == "pool":
            print(json.dumps(pool_startup()))
            return
        out, warm, workers = a.child[0], (a.child[1] if a.child[1] != "-" else None), int(a.child[2])
        threads = int(a.child[3]) if len(a.child) > 3 and a.child[3] != "-" else None
        print(json.dumps(child(out, warm, workers, threads)))
        return

    base = {**os.environ, "PYTHONPATH": str(ROOT), "OPENBLAS_NUM_THREADS": "1"}
    base.pop("WB_OCP_COMPILE", None)
    tmp = Path(tempfile.mkdtemp(prefix="bench_cycle_speed_"))
    disk = tmp / "disk_cache"
    env_off = {**base, "WB_OCP_CACHE_DIR": "off"}
    env_disk = {**base, "WB_OCP_CACHE_DIR": str(disk)}
    # the compile, once (a cold run with compiling on fills the cache)
    compile_run = run_child([str(tmp / "compile_out"), "-", "1"], {**env_disk, "WB_OCP_COMPILE": "1"})
    runs: dict[str, list[dict[str, Any]]] = {"cold": [], "cold_1_thread": [], "cold_compiled": [], "warm": [],
                                             "warm_1_thread": [], "warm_compiled": [], "baseline_cold": [],
                                             "baseline_warm": [], "pool_startup": []}
    env_base = {**env_off, "PYTHONPATH": str(Path(a.baseline).resolve())} if a.baseline else None
    seed = tmp / "compile_out"
    for r in range(max(a.rounds, a.warm_rounds)):
        if r < a.rounds:
            runs["cold"].append(run_child([str(tmp / f"cold{r}"), "-", "1"], env_off))
            runs["cold_1_thread"].append(run_child([str(tmp / f"cold1t{r}"), "-", "1", "1"], env_off))
            runs["cold_compiled"].append(run_child([str(tmp / f"coldc{r}"), "-", "1"], env_disk))
        src = tmp / "cold0" if (tmp / "cold0").exists() else seed
        runs["warm"].append(run_child([str(tmp / f"warm{r}"), str(src), "1"], env_off))
        runs["warm_1_thread"].append(run_child([str(tmp / f"warm1t{r}"), str(src), "1", "1"], env_off))
        runs["warm_compiled"].append(run_child([str(tmp / f"warmc{r}"), str(src), "1"], env_disk))
        if env_base is not None:  # the code before this work: cold, and warm from its own first cold run's files
            if r < a.rounds:
                runs["baseline_cold"].append(run_child([str(tmp / f"base_cold{r}"), "-", "1"], env_base))
            runs["baseline_warm"].append(run_child([str(tmp / f"base_warm{r}"), str(tmp / "base_cold0"), "1"],
                                                   env_base))
        runs["pool_startup"].append(run_child(["pool"], env_off))
    parallel = run_child([str(tmp / "par"), "-", "2"], env_off)

    ref = runs["cold"][0]

    def same_answer(run: dict[str, Any]) -> dict[str, float]:
        pairs = list(zip(run["moves"], ref["moves"]))
        dt = max(abs(m["move_time_s"] - r["move_time_s"]) / r["move_time_s"] for m, r in pairs)
        du = max(max((abs(x - y) for x, y in zip(m["samples_values"], r["samples_values"])), default=0.0)
                 for m, r in zip(run["moves"], ref["moves"]))
        return {"max_rel_move_time_diff": dt, "max_abs_sample_diff_Nm": du}

    def med(rs: list[dict[str, Any]], k: str) -> float:
        return statistics.median(x[k] for x in rs)

    summary = {}
    for mode, rs in runs.items():
        if not rs:
            continue
        s = {"rounds": len(rs), "wall_s_median": med(rs, "wall_s"), "wall_s_all": [x["wall_s"] for x in rs]}
        if mode != "pool_startup":
            s.update({"threads": sorted({x["threads"] for x in rs})})
            s.update({"cpu_s_median": med(rs, "cpu_s"), "cycle_time_s": rs[0]["cycle_time_s"],
                      "import_s_median": med(rs, "import_s"), **same_answer(rs[0]),
                      "stages_first_round": rs[0]["stages"], "outside_nlp_s_first_round": rs[0]["outside_nlp_s"],
                      "disk": rs[0]["disk"]})
        summary[mode] = s
    summary["compile_once"] = {"wall_s": compile_run["wall_s"], "cpu_s": compile_run["cpu_s"],
                               "disk": compile_run["disk"], **same_answer(compile_run)}
    summary["cold_workers_2"] = {"wall_s": parallel["wall_s"], "cpu_s": parallel["cpu_s"], **same_answer(parallel)}
    env = {"date_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()), "cpu_count": os.cpu_count(),
           "load_average_1_5_15": list(os.getloadavg()) if hasattr(os, "getloadavg") else None,
           "python": sys.version.split()[0]}
    import casadi

    env["casadi"] = casadi.__version__
    out = {"problem": str(PROBLEM.relative_to(ROOT)), "environment": env, "summary": summary, "baseline": a.baseline,
           "moves_cold_first_round": [{k: v for k, v in m.items() if k != "samples_values"} for m in ref["moves"]],
           "runs": {k: [{kk: vv for kk, vv in x.items() if kk != "moves"} for x in v] for k, v in runs.items()}}
    from wb_ocp.io import write_atomic

    RESULTS.mkdir(exist_ok=True)
    write_atomic(RESULTS / "cycle_speed.json", json.dumps(out, indent=1, default=float))
    write_atomic(RESULTS / "cycle_speed.md", markdown(out))
    print(markdown(out))


def markdown(out: dict[str, Any]) -> str:
    s, env = out["summary"], out["environment"]
    lines = [
        "# Bond cycle speed (`problems/bond_cycle.toml`, robust order 2, nonlinear + lag, 20 kHz)",
        "",
        f"Generated by `python benchmarks/bench_cycle_speed.py` on {env['date_utc']}, {env['cpu_count']} cores "
        f"shared (load average {env['load_average_1_5_15']}), CasADi {env['casadi']}, OPENBLAS 1 thread. "
        "Every run is a fresh process; its imports (wb_ocp, scipy.integrate, highspy) and the IPOPT plugin's loading "
        "are excluded. Medians of interleaved rounds; "
        "CPU = process CPU time (the machine is shared, so wall time includes waiting for a core).",
        "",
        "| mode | rounds | threads | wall (s) | CPU (s) | cycle time (ms) | same answer as cold (move times, "
        "samples) |",
        "|---|---|---|---|---|---|---|",
    ]
    for mode in ("cold", "cold_1_thread", "cold_compiled", "warm", "warm_1_thread", "warm_compiled",
                 "baseline_cold", "baseline_warm"):
        if mode in s:
            m = s[mode]
            lines.append(f"| {mode} | {m['rounds']} | {', '.join(map(str, m['threads']))} | "
                         f"{m['wall_s_median']:.2f} | {m['cpu_s_median']:.2f} | {m['cycle_time_s'] * 1e3:.2f} | "
                         f"{m['max_rel_move_time_diff']:.1e}, {m['max_abs_sample_diff_Nm']:.1e} Nm |")
    c, p = s["compile_once"], s["cold_workers_2"]
    lines += [
        f"| compile once (cold, `WB_OCP_COMPILE=1`) | 1 | | {c['wall_s']:.2f} | {c['cpu_s']:.2f} | | "
        f"{c['max_rel_move_time_diff']:.1e}, {c['max_abs_sample_diff_Nm']:.1e} Nm |",
        f"| cold, `workers=2` (processes) | 1 | | {p['wall_s']:.2f} | {p['cpu_s']:.2f} (parent only) | | "
        f"{p['max_rel_move_time_diff']:.1e}, {p['max_abs_sample_diff_Nm']:.1e} Nm |",
        f"| 2-process pool start-up (spawn + import) | {s['pool_startup']['rounds']} | | "
        f"{s['pool_startup']['wall_s_median']:.2f} | | | |",
        "",
        "## Where the cold time goes (first cold round, sums over the five moves, wall time per stage)",
        "",
        "Stages: `seed` the linear model's design, `arcs` Newton on the arcs through RK4 (or IPOPT), "
        "`sampled_feasible` / `sampled_probe` an N found feasible / infeasible (min-peak LPs, or IPOPT's NLP), "
        "`sampled_smoothing` the minimal N's secondary objective (SQP); iterations are those of each stage's method.",
        "",
        "| stage | solves | iterations | wall (s) |",
        "|---|---|---|---|",
    ]
    for k, v in s["cold"]["stages_first_round"].items():
        lines.append(f"| {k} | {v['count']} | {v['iterations']} | {v['solve_s']:.2f} |")
    lines += [f"| outside the stages (builds, guesses, verification simulation, evaluation) | | | "
              f"{s['cold']['outside_nlp_s_first_round']:.2f} |", ""]
    if "baseline_cold" in s:
        b = s["baseline_cold"]
        lines += [f"The same for `baseline_cold` (the code before this work, `{out.get('baseline')}`, in the same "
                  "interleaved rounds):", "",
                  "| stage | solves | IPOPT iterations | wall (s) |", "|---|---|---|---|"]
        for k, v in b["stages_first_round"].items():
            lines.append(f"| {k} | {v['count']} | {v['iterations']} | {v['solve_s']:.2f} |")
        lines += [f"| outside the NLPs | | | {b['outside_nlp_s_first_round']:.2f} |", ""]
    lines += [
              "## Per move (first cold round)", "",
              "| move | samples | move time (ms) | solve (s) | of it NLP (s) | build (s) | residual (m/s^2) |",
              "|---|---|---|---|---|---|---|"]
    for m in out["moves_cold_first_round"]:
        lines.append(f"| {m['name']} | {m['samples']} | {m['move_time_s'] * 1e3:.2f} | {m['solve_time_s']:.2f} | "
                     f"{m['nlp_time_s']:.2f} | {m['build_time_s']:.2f} | {m['residual_m_s2']:.2g} |")
    return "\n".join(lines) + "\n"


if __name__ == "__main__":
    main()
