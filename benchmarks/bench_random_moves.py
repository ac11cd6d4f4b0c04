"""Random feasible moves across the operating range: do they all solve and arrive at rest?

Each case draws start and end crank angles uniformly in the operating range (linear model:
-30 ... 120 deg; nonlinear slider-crank: -30 ... 100 deg, below the slider's turning point
near 105 deg where the bond cycle lives), at least ``MIN_AMPLITUDE_DEG`` apart, an inertia
factor in [1.0, 1.6] (linear) and a robust order 0 or 1, solves the bang-bang minimum-time
move and re-simulates it on its nominal design plant with scipy DOP853 (not the OCP's
integrator). A case passes if the solve succeeds, the peak torque stays within the limit,
the residual tip acceleration is within the move's limit (10 m/s^2) and the crank is at the
target (``END_TOL_RAD``) at the end.

    python benchmarks/bench_random_moves.py --linear 400 --nonlinear 100 --workers 2

writes ``benchmarks/results/random_moves.{json,md}``. The tests (``tests/test_random_moves.py``)
run a few of the same cases through :func:`random_cases` and :func:`run_case`.
"""

from __future__ import annotations

import argparse
import math
import os
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import Any

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")  # tiny matrices: BLAS threads only contend (see tests/conftest.py)
import numpy as np  # noqa: E402

MIN_AMPLITUDE_DEG = 2.0
#: Position error at the end of the move (rad) that still counts as "at the target".
END_TOL_RAD = 1e-6
LINEAR_RANGE_DEG = (-30.0, 120.0)
NONLINEAR_RANGE_DEG = (-30.0, 100.0)


def random_cases(seed: int, n: int, kind: str) -> list[dict[str, Any]]:
    """``n`` reproducible random cases of plant ``kind`` ("linear" or "nonlinear")."""
    rng = np.random.default_rng(seed)
    lo, hi = LINEAR_RANGE_DEG if kind == "linear" else NONLINEAR_RANGE_DEG
    cases = []
    while len(cases) < n:
        a, b = rng.uniform(lo, hi, 2)
        if abs(a - b) < MIN_AMPLITUDE_DEG:
            continue
        cases.append({
            "kind": kind, "start_deg": float(a), "end_deg": float(b), "robust": int(rng.integers(0, 2)),
            "inertia_factor": float(rng.uniform(1.0, 1.6)) if kind == "linear" else None, "seed": seed,
            "index": len(cases),
        })
    return cases


def run_case(case: dict[str, Any]) -> dict[str, Any]:
    """Solve and re-simulate one case; returns the case with ``ok`` and the numbers."""
    from wb_ocp import LinearWireBonder, Move, MultipleShooting, NonlinearWireBonder, evaluate, solve
    from wb_ocp.errors import WbOcpError
    from wb_ocp.ocp.context import NONLINEAR_NODES_PER_SEGMENT

    out = dict(case)
    if case["kind"] == "linear":
        plant = LinearWireBonder(inertia_factor=case["inertia_factor"])
        tr = MultipleShooting()
    else:
        plant = NonlinearWireBonder()
        tr = MultipleShooting(nodes_per_segment=NONLINEAR_NODES_PER_SEGMENT)
    move = Move(math.radians(case["start_deg"]), math.radians(case["end_deg"]))
    t0 = time.perf_counter()
    try:
        sol = solve(plant, move, "bang-bang", robust=case["robust"], transcription=tr)
    except (WbOcpError, RuntimeError) as exc:  # RuntimeError: CasADi; a crash is a failed case, reported
        msg = str(exc).strip().splitlines()
        out.update(ok=False, error=f"{type(exc).__name__}: {msg[-1] if msg else ''}"[:300],
                   solve_time_s=time.perf_counter() - t0)
        return out
    wall = time.perf_counter() - t0
    rep, _ = evaluate(sol, plant)
    at_rest = abs(rep.end_position_error) <= END_TOL_RAD
    torque_ok = sol.peak_torque_Nm <= move.torque_limit * (1 + 1e-9)
    out.update(
        ok=bool(sol.status == "optimal" and at_rest and torque_ok and rep.within_limit), status=sol.status,
        move_time_s=sol.move_time_s, switches=len(sol.switch_times_s), solve_time_s=wall,
        residual_vibration_m_s2=rep.residual_vibration_m_s2, end_position_error_rad=rep.end_position_error,
        end_velocity=rep.end_velocity, peak_torque_Nm=sol.peak_torque_Nm, error=None,
    )
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--linear", type=int, default=400, help="random moves on the linear model")
    ap.add_argument("--nonlinear", type=int, default=100, help="random moves on the nonlinear plant")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--seed", type=int, default=2026)
    ap.add_argument("--name", default="random_moves")
    args = ap.parse_args(argv)
    sys.path.insert(0, str(Path(__file__).resolve().parent))
    from _common import environment, markdown_table, write_results

    cases = random_cases(args.seed, args.linear, "linear") + random_cases(args.seed + 1, args.nonlinear, "nonlinear")
    t0 = time.perf_counter()
    if args.workers > 1:
        import multiprocessing

        with ProcessPoolExecutor(args.workers, mp_context=multiprocessing.get_context("spawn")) as ex:
            results = []
            for r in ex.map(run_case, cases, chunksize=2):
                results.append(r)
                if len(results) % 25 == 0:
                    print(f"{len(results)}/{len(cases)} cases, {time.perf_counter() - t0:.0f} s", file=sys.stderr,
                          flush=True)
    else:
        results = [run_case(c) for c in cases]
    wall = time.perf_counter() - t0
    summary = {}
    rows = []
    for kind in ("linear", "nonlinear"):
        rs = [r for r in results if r["kind"] == kind]
        if not rs:
            continue
        ok = [r for r in rs if r["ok"]]
        times = [r["solve_time_s"] for r in rs]
        res = [r["residual_vibration_m_s2"] for r in rs if r.get("residual_vibration_m_s2") is not None]
        summary[kind] = {"cases": len(rs), "passed": len(ok), "success_rate": len(ok) / len(rs),
                         "median_solve_time_s": float(np.median(times)), "max_residual_m_s2": max(res) if res else None,
                         "failures": [r for r in rs if not r["ok"]]}
        rows.append([kind, len(rs), len(ok), f"{100 * len(ok) / len(rs):.1f} %", f"{np.median(times):.2f} s",
                     f"{max(res):.3g}" if res else "-"])
    data = {"environment": environment(), "seed": args.seed, "workers": args.workers, "wall_time_s": wall,
            "criteria": {"end_tol_rad": END_TOL_RAD, "vibration_limit_m_s2": 10.0,
                         "min_amplitude_deg": MIN_AMPLITUDE_DEG,
                         "linear_range_deg": LINEAR_RANGE_DEG, "nonlinear_range_deg": NONLINEAR_RANGE_DEG},
            "summary": summary, "results": results}
    md = ("# Random feasible moves\n\n"
          f"`python benchmarks/bench_random_moves.py --linear {args.linear} --nonlinear {args.nonlinear} "
          f"--workers {args.workers} --seed {args.seed}` ({wall:.0f} s wall). A case passes if the bang-bang solve "
          "is optimal, |u| <= Tm, the DOP853 re-simulation on the design plant ends within "
          f"{END_TOL_RAD:g} rad of the target and the residual tip acceleration is within 10 m/s^2.\n\n"
          + markdown_table(["plant", "moves", "passed", "success rate", "median solve time", "max residual (m/s^2)"],
                           rows))
    fails = [r for r in results if not r["ok"]]
    if fails:
        md += "\nFailures:\n\n" + "\n".join(
            f"- {r['kind']} {r['start_deg']:.3f} -> {r['end_deg']:.3f} deg, r={r['robust']}: "
            f"{r.get('error') or r.get('status')} (residual {r.get('residual_vibration_m_s2')}, "
            f"end error {r.get('end_position_error_rad')})" for r in fails) + "\n"
    j, m = write_results(args.name, data, md)
    print(md)
    print(f"wrote {j} and {m}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
