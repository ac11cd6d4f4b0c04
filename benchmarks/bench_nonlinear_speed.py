"""Nonlinear move speed (issue 11), and a nearby move's re-solve: wb_ocp against the peers of ``bench_nonlinear.py``.

The move: descent to first bond on the nonlinear plant (``problems/nonlinear/descent_first_bond.toml``, SPEC
4.2, 30.3 -> 0 deg, 12 shooting nodes x 4 RK4 substeps per arc), robust order 0 and 1.

* **wb_ocp** -- ``wb_ocp.solve(plant, move, "bang-bang", robust=r, transcription=<the file's>)``; **nearby** =
  the same move with ``warm_start=`` the solution of the move ending 0.5 deg lower (the front end's seed
  path: Newton on the arcs, no IPOPT), timed after that solution was designed in the same process.
  Run with ``WB_OCP_COMPILE=0`` and no disk cache: CasADi's virtual machine, as the peers (the like-for-like
  ratio).
* **wb_ocp_compiled** -- the same calls as a user runs them by default: the arc Newton's RK4 step (one per
  parameter family) compiled to C and loaded from the disk cache (a temporary folder) that one priming run
  (reported as ``first_compile``: a fresh machine's first run, the compile included) filled.
* **nlpsol** and **opti** -- ``bench_nonlinear.make_nlpsol`` / ``make_opti``, the strongest peers we wrote (the
  RK4 step as one SX Function ``.map``-ed over 200 intervals, scaled states, a rigid-body guess, IPOPT/mumps,
  tol 1e-10); imported from there, not copied. The ratio is against the faster of the two, same run.

Cold = a fresh process's build + first solve; every method imports its modules and loads the IPOPT plugin
before the clock (``_common.preload_libraries``), scipy.integrate included. Warm = a second solve of the
same move in the same process (wb_ocp: built solvers cached). Rounds interleaved, medians over rounds.
Every command is re-simulated by ``wb_ocp.analysis.evaluate`` (scipy DOP853) on the nominal plant.

Run ``python benchmarks/bench_nonlinear_speed.py [--rounds 5] [--name nonlinear_speed]`` (writes
``benchmarks/results/<name>.{json,md}``).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import statistics
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parent))

from _common import environment, markdown_table, preload_libraries, time_cold_warm, write_results  # noqa: E402

MOVE = "descent_first_bond"
NEARBY_END_DEG = -0.5
TARGET_SPEEDUP = 3.0
PEERS = ("nlpsol", "opti")


def _case(robust: int) -> Any:
    from bench_nonlinear import NLCase

    return NLCase.from_file(MOVE, robust)


def _evaluate(cmd: Any, case: Any) -> dict[str, float]:
    from wb_ocp.analysis import evaluate

    rep, _ = evaluate(cmd, case.plant, target=case.move.end, limit=case.move.vibration_limit, start=case.move.start)
    return {"residual_m_s2": rep.residual_vibration_m_s2, "end_error_rad": rep.end_position_error}


def run_wb_ocp(robust: int) -> dict[str, Any]:
    import wb_ocp

    case = _case(robust)
    plant, move, tr = case.plant, case.move, case.transcription
    t0 = time.perf_counter()
    sol = wb_ocp.solve(plant, move, "bang-bang", robust=robust, transcription=tr)
    cold = time.perf_counter() - t0
    t0 = time.perf_counter()
    wb_ocp.solve(plant, move, "bang-bang", robust=robust, transcription=tr)
    warm = time.perf_counter() - t0
    near = wb_ocp.solve(plant, move.replace(end=math.radians(NEARBY_END_DEG)), "bang-bang", robust=robust,
                        transcription=tr)
    t0 = time.perf_counter()
    again = wb_ocp.solve(plant, move, "bang-bang", robust=robust, transcription=tr, warm_start=near)
    nearby = time.perf_counter() - t0
    return {"cold_s": cold, "warm_s": warm, "nearby_s": nearby, "move_time_s": sol.move_time_s,
            "nearby_move_time_s": again.move_time_s, "status": sol.status, "nearby_status": again.status,
            "switches": len(sol.command.switch_times()),
            "sign_agreement": sol.checks.get("switching_function", {}).get("sign_agreement"),
            "stages": [s["stage"] for s in sol.stats["stages"]],
            "nearby_stages": [s["stage"] for s in again.stats["stages"]], **_evaluate(sol.command, case)}


def run_peer(method: str, robust: int) -> dict[str, Any]:
    from bench_nonlinear import MAKERS, N_INTERVALS

    case = _case(robust)
    out, cold, warm = time_cold_warm(lambda: MAKERS[method](case, N_INTERVALS), 1)
    res = {"cold_s": cold, "warm_s": warm[0], "move_time_s": out.move_time_s, "iterations": out.iterations,
           "status": out.status}
    if out.command is not None:
        res.update(_evaluate(out.command, case))
    return res


METHODS = {"wb_ocp": run_wb_ocp, "wb_ocp_compiled": run_wb_ocp, "wb_ocp_base": run_wb_ocp,
           "nlpsol": lambda r: run_peer("nlpsol", r), "opti": lambda r: run_peer("opti", r)}
#: ``wb_ocp_base``: the same wb_ocp calls on another checkout (``BENCH_BASE_PYTHONPATH``): a before/after
#: ratio in the same run


def child(method: str, robust: int) -> None:
    import scipy.integrate  # noqa: F401  (imports outside the timing, as the issue's cold, for every method)

    import wb_ocp  # noqa: F401

    preload_libraries()
    print(json.dumps(METHODS[method](robust)))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rounds", type=int, default=5)
    ap.add_argument("--robust", type=int, nargs="*", default=[0, 1])
    ap.add_argument("--child", nargs=2, metavar=("METHOD", "R"), help=argparse.SUPPRESS)
    ap.add_argument("--name", default="nonlinear_speed")
    ap.add_argument("--methods", nargs="*", default=["wb_ocp", "wb_ocp_compiled", "nlpsol", "opti"],
                    help="also wb_ocp_base (with BENCH_BASE_PYTHONPATH set)")
    args = ap.parse_args()
    if args.child:
        child(args.child[0], int(args.child[1]))
        return
    # wb_ocp in CasADi's virtual machine, as the peers: no compiling and no disk cache (compiled files load)
    env = {**os.environ, "OPENBLAS_NUM_THREADS": "1", "WB_OCP_COMPILE": "0", "WB_OCP_CACHE_DIR": "off"}
    import tempfile

    compile_dir = tempfile.mkdtemp(prefix="wb_ocp_compiled_")
    env_c = {**{k: v for k, v in env.items() if k != "WB_OCP_COMPILE"}, "WB_OCP_CACHE_DIR": compile_dir}  # default

    def run(m: str, r: int) -> dict[str, Any]:
        e = env_c if m == "wb_ocp_compiled" else env
        if m == "wb_ocp_base":
            e = {**env, "PYTHONPATH": os.environ["BENCH_BASE_PYTHONPATH"]}
        out = subprocess.run([sys.executable, __file__, "--child", m, str(r)], capture_output=True, text=True,
                             env=e, check=True)
        return json.loads(out.stdout.strip().splitlines()[-1])

    first_compile = ({f"r={r}": run("wb_ocp_compiled", r)["cold_s"] for r in args.robust}
                     if "wb_ocp_compiled" in args.methods else {})
    runs: dict[str, list[dict[str, Any]]] = {}
    for rnd in range(args.rounds):
        for r in args.robust:
            for m in args.methods:
                res = run(m, r)
                runs.setdefault(f"{m} r={r}", []).append(res)
                print(f"round {rnd} {m} r={r}: cold {res['cold_s']:.3f} s, T {res['move_time_s'] * 1e3:.5f} ms",
                      flush=True)
    summary: dict[str, Any] = {}
    rows = []
    for r in args.robust:
        peers = {m: {key: statistics.median(x[key] for x in runs[f"{m} r={r}"]) for key in ("cold_s", "warm_s")}
                 for m in PEERS if f"{m} r={r}" in runs}
        best_cold = min(peers, key=lambda m: peers[m]["cold_s"]) if peers else None
        best_warm = min(peers, key=lambda m: peers[m]["warm_s"]) if peers else None
        summary[f"r={r}"] = {"peers": peers, "best_cold_peer": best_cold, "best_warm_peer": best_warm,
                             "first_compile_cold_s": first_compile.get(f"r={r}")}
        for m in [m for m in args.methods if m.startswith("wb_ocp")]:
            w = runs[f"{m} r={r}"]
            med = {key: statistics.median(x[key] for x in w) for key in ("cold_s", "warm_s", "nearby_s")}
            t_w = w[0]["move_time_s"]
            t_p = runs[f"{best_cold} r={r}"][0]["move_time_s"] if best_cold else None
            pc = peers[best_cold]["cold_s"] if best_cold else float("nan")
            pw = peers[best_warm]["warm_s"] if best_warm else float("nan")
            # a ratio only between like and like: the peers run in CasADi's virtual machine (a jit-compiled peer is
            # not run), so wb_ocp's compiled rows get none
            like = not m.endswith("_compiled")
            summary[f"r={r}"][m] = {**med, "cold_ratio": pc / med["cold_s"] if like else None,
                                    "warm_ratio": pw / med["warm_s"] if like else None,
                                    "move_time_s": t_w, "no_longer_than_peer": t_p is None or t_w <= t_p}
            rows.append([f"r={r}", m, f"{med['cold_s'] * 1e3:.0f}", f"{best_cold} {pc * 1e3:.0f}",
                         f"{pc / med['cold_s']:.2f}x" if like else "- (peers uncompiled)",
                         f"{med['warm_s'] * 1e3:.0f}", f"{best_warm} {pw * 1e3:.0f}",
                         f"{pw / med['warm_s']:.2f}x" if like else "-", f"{med['nearby_s'] * 1e3:.1f}",
                         f"{t_w * 1e3:.6f}",
                         f"{t_p * 1e3:.6f}" if t_p else "-",
                         f"{w[0]['residual_m_s2']:.3g}", " + ".join(w[0]["stages"]),
                         " + ".join(w[0]["nearby_stages"])])
    peer_rows = [[f"r={r}", m, f"{summary[f'r={r}']['peers'][m]['cold_s'] * 1e3:.0f}",
                  f"{summary[f'r={r}']['peers'][m]['warm_s'] * 1e3:.0f}",
                  f"{runs[f'{m} r={r}'][0]['move_time_s'] * 1e3:.6f}" if runs[f"{m} r={r}"][0]["move_time_s"] else "-",
                  runs[f"{m} r={r}"][0]["status"], f"{runs[f'{m} r={r}'][0].get('residual_m_s2', float('nan')):.3g}"]
                 for r in args.robust for m in PEERS if f"{m} r={r}" in runs]
    md = ["# Nonlinear move speed and a nearby re-solve: wb_ocp vs the strongest peers (issue 11)", "",
          f"Descent to first bond on the nonlinear plant (`problems/nonlinear/{MOVE}.toml`). {args.rounds} "
          "interleaved rounds of fresh processes, medians; cold = build + first solve (imports and the IPOPT "
          "plugin's loading excluded for every method); ratio = the faster peer (nlpsol or Opti with a mapped SX "
          f"RK4 step, `bench_nonlinear.py`) / wb_ocp; target >= {TARGET_SPEEDUP:g}x cold with a move no longer "
          "than the peer's. Nearby = wb_ocp warm-started from the move ending 0.5 deg lower (target <= 20 ms). "
          "Residual: scipy DOP853 re-simulation on the nominal plant (m/s^2).", "",
          markdown_table(["robust", "method", "cold ms", "best peer cold ms", "cold ratio", "warm ms",
                          "best peer warm ms", "warm ratio", "nearby ms", "T ms", "peer T ms", "residual",
                          "wb_ocp stages", "nearby stages"], rows), "",
          "The peers:", "", markdown_table(["robust", "peer", "cold ms", "warm ms", "T ms", "status", "residual"],
                                           peer_rows),
          "", "`wb_ocp`: CasADi's virtual machine (`WB_OCP_COMPILE=0`, no disk cache), like the peers. "
          "`wb_ocp_compiled`: wb_ocp as it runs by default, the arc Newton's RK4 step compiled to C once per "
          "parameter family and loaded from the disk cache.",
          *(["", "First run of `wb_ocp_compiled` with an empty disk cache (a fresh machine: compiles the RK4 step): "
             + ", ".join(
              f"{k} {v:.2f} s" for k, v in first_compile.items()) + "."] if first_compile else []),
          "", f"Load average at the end (1, 5, 15 min, 2 cores): {environment().get('load_average_1_5_15')}: "
          "absolute times scale with it, the interleaved ratios much less.",
          "", "`" + " ".join(["python", "benchmarks/bench_nonlinear_speed.py", *sys.argv[1:]]) + "`", ""]
    import shutil

    shutil.rmtree(compile_dir, ignore_errors=True)
    write_results(args.name, {"environment": environment(), "summary": summary, "runs": runs,
                              "command": " ".join(sys.argv)}, "\n".join(md))
    print("\n".join(md))


if __name__ == "__main__":
    main()
