"""Sampled-data minimum time at the drive rate (SPEC 8, issue 10) against the continuous optimum and the thesis's peer.

For each of the thesis's five cycle moves on the linear model (Table 7.3 inertias, robust order 1) and
each drive rate (5, 10, 20, 50 kHz):

* **sampled**: ``wb_ocp.solve(..., drive_rate_hz=rate)``: the smallest number of samples N whose
  zero-order-hold command lands at rest through the exact discretisation (an LP per N, HiGHS; N - 1
  certified infeasible), the smoothest such command (least sum of squared sample steps);
* **continuous**: the exact continuous-time optimum (bang-bang with exact switch times) that seeds it;
  ``cost`` = sampled - continuous move time (>= 0 on LTI plants, since every sampled command is a
  continuous one; in samples ``Ts`` as well);
* **peer**: the thesis's discrete least squares (section 6.3.1, eq. 6.23/6.24, after Pao;
  :func:`wb_ocp.baselines.pao_lsq.solve_lsq`, BVLS with its own bisection over k) at the same rate.
  Ours must never be longer.

Times: ``solve`` is the whole ``solve()`` call (continuous design, then the N search); ``search``
the N search alone (LPs, smoothing QP, polish, re-simulation); ``LPs`` its feasibility LPs (the
work the peer's bisection does); ``peer`` the least-squares search.
Then the nonlinear cycle moves (``problems/nonlinear/*.toml``, their plant, robust order and
transcription) at one rate (20 kHz): an NLP per N (IPOPT; a local minimum), re-simulated with scipy.

    python benchmarks/bench_drive_rate.py [--rates 5000 10000 20000 50000] [--no-nonlinear]

writes ``benchmarks/results/drive_rate.{json,md}``.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path
from typing import Any

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")  # tiny matrices: BLAS threads only contend (see tests/conftest.py)

sys.path.insert(0, str(Path(__file__).resolve().parent))

from _common import environment, markdown_table, write_results  # noqa: E402

import wb_ocp  # noqa: E402
from wb_ocp.baselines.pao_lsq import solve_lsq  # noqa: E402
from wb_ocp.io import load_problem  # noqa: E402

ROOT = Path(__file__).resolve().parent.parent
MOVES = ("descent_first_bond", "ascent_loop", "descent_second_bond", "ascent_clamp", "rise_reset")
RATES = (5000.0, 10000.0, 20000.0, 50000.0)
ROBUST = 1
NONLINEAR_RATE = 20000.0


def linear_rows(rates: tuple[float, ...]) -> list[dict[str, Any]]:
    rows = []
    for name in MOVES:
        prob = load_problem(ROOT / "problems" / "thesis" / f"{name}.toml")
        design = prob.plant.robustified(ROBUST)
        for rate in rates:
            t0 = time.perf_counter()
            sol = wb_ocp.solve(prob.plant, prob.move, "bang-bang", robust=ROBUST, drive_rate_hz=rate)
            wall = time.perf_counter() - t0
            dr = sol.checks["drive_rate"]
            peer = solve_lsq(design, prob.move.start, prob.move.end, prob.move.torque_limit, 1.0 / rate)
            cont = sol.decision["continuous"]["move_time_s"]
            rows.append({
                "move": name, "rate_hz": rate, "status": sol.status, "samples": dr["samples"],
                "move_time_s": sol.move_time_s, "continuous_move_time_s": cont,
                "cost_s": sol.move_time_s - cont, "cost_samples": (sol.move_time_s - cont) * rate,
                "certified": dr["certified"], "lp_violation_at_n_minus_1": dr["lp_violation_at_n_minus_1"],
                "tries": [(t["samples"], t["feasible"]) for t in dr["tries"]],
                "simulated_residual_m_s2": dr["simulated_residual_m_s2"],
                "solve_time_s": wall, "search_time_s": dr["search_time_s"],
                "lp_time_s": sum(t["solve_time_s"] for t in dr["tries"]),
                "peer_samples": peer.samples, "peer_move_time_s": peer.move_time_s, "peer_residual": peer.residual,
                "peer_solve_time_s": peer.solve_time_s, "ours_not_longer": dr["samples"] <= peer.samples,
            })
            print(f"{name:22s} {rate / 1e3:4.0f} kHz  N={dr['samples']:4d} {sol.move_time_s * 1e3:7.3f} ms  "
                  f"cont {cont * 1e3:7.4f}  peer N={peer.samples:4d}  solve {wall:6.2f} s  "
                  f"search {dr['search_time_s']:5.2f} s  peer {peer.solve_time_s:5.2f} s", flush=True)
    return rows


def nonlinear_rows(rate: float) -> list[dict[str, Any]]:
    rows = []
    for path in sorted((ROOT / "problems" / "nonlinear").glob("*.toml")):
        prob = load_problem(path)
        t0 = time.perf_counter()
        sol = wb_ocp.solve(prob.plant, prob.move, prob.front_end, robust=prob.robust, transcription=prob.transcription,
                           solver=prob.solver, drive_rate_hz=rate, **prob.front_end_options)
        wall = time.perf_counter() - t0
        dr = sol.checks["drive_rate"]
        cont = sol.decision["continuous"]["move_time_s"]
        rows.append({
            "problem": path.name, "plant": prob.plant.name, "robust": prob.robust, "rate_hz": rate,
            "status": sol.status, "samples": dr["samples"], "move_time_s": sol.move_time_s,
            "continuous_move_time_s": cont, "cost_s": sol.move_time_s - cont,
            "tries": [(t["samples"], t["feasible"], t.get("return_status")) for t in dr["tries"]],
            "simulated_residual_m_s2": dr["simulated_residual_m_s2"], "solve_time_s": wall,
            "search_time_s": dr["search_time_s"],
        })
        print(f"{path.name:34s} N={dr['samples']:4d} {sol.move_time_s * 1e3:7.3f} ms cont {cont * 1e3:7.4f} "
              f"res {dr['simulated_residual_m_s2']:.3g}  solve {wall:6.2f} s search {dr['search_time_s']:5.2f} s",
              flush=True)
    return rows


def markdown(lin: list[dict[str, Any]], nl: list[dict[str, Any]], env: dict[str, Any]) -> str:
    out = ["# Sampled-data minimum time at the drive rate\n",
           f"`python benchmarks/bench_drive_rate.py` on {env['date_utc']} ({env['processor']}, "
           f"{env['cpu_count']} CPUs, load {env.get('load_average_1_5_15')}).\n",
           f"Linear model (Table 7.3 inertias), robust order {ROBUST}. **sampled**: the smallest N whose "
           "zero-order-hold command lands exactly (LP per N, N - 1 certified infeasible); **continuous**: the exact "
           "continuous optimum that seeds it; **peer**: the thesis's discrete least squares (section 6.3.1) at the "
           "same rate. Times: `solve` = whole `solve()` (continuous design + N search), `search` = the N search "
           "alone (LPs, smoothing QP, polish, scipy re-simulation), `LPs` = the feasibility LPs of the search "
           "(what the peer's bisection of bounded least squares does), `peer` = the least-squares search.\n"]
    rows = [[r["move"], f"{r['rate_hz'] / 1e3:g}", r["samples"], f"{r['move_time_s'] * 1e3:.3f}",
             f"{r['continuous_move_time_s'] * 1e3:.4f}", f"{r['cost_s'] * 1e3:+.4f} ({r['cost_samples']:.2f} Ts)",
             r["peer_samples"], "yes" if r["ours_not_longer"] else "**no**", r["status"],
             f"{r['lp_violation_at_n_minus_1']:.2g}", f"{r['solve_time_s']:.2f}", f"{r['search_time_s']:.2f}",
             f"{r['lp_time_s']:.3f}", f"{r['peer_solve_time_s']:.3f}",
             f"{r['lp_time_s'] / r['peer_solve_time_s']:.2f}"] for r in lin]
    out.append(markdown_table(["move", "kHz", "N", "sampled (ms)", "continuous (ms)", "cost (ms)", "peer N",
                               "ours <= peer", "status", "LP viol. at N-1", "solve (s)", "search (s)", "LPs (s)",
                               "peer (s)", "LPs / peer"], rows))
    never = all(r["ours_not_longer"] for r in lin)
    out.append(f"\nOurs never longer than the peer: **{'yes' if never else 'no'}**.\n")
    if nl:
        out.append(f"\n## Nonlinear plant moves at {nl[0]['rate_hz'] / 1e3:g} kHz (NLP per N, local minimum)\n")
        rows = [[r["problem"], r["plant"], r["robust"], r["samples"], f"{r['move_time_s'] * 1e3:.3f}",
                 f"{r['continuous_move_time_s'] * 1e3:.4f}", f"{r['cost_s'] * 1e3:+.4f}",
                 f"{r['simulated_residual_m_s2']:.3g}", r["status"],
                 " ".join(f"{n}{'+' if ok else '-'}" for n, ok, _ in r["tries"]),
                 f"{r['solve_time_s']:.1f}", f"{r['search_time_s']:.1f}"] for r in nl]
        out.append(markdown_table(["problem", "plant", "robust", "N", "sampled (ms)", "continuous (ms)", "cost (ms)",
                                   "re-simulated residual (m/s^2)", "status", "N tried (+ feasible)", "solve (s)",
                                   "search (s)"], rows))
        out.append("\nA negative cost means the grid NLP found a shorter move than the continuous NLP's local "
                   "optimum that seeded it.\n")
    return "\n".join(out)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rates", type=float, nargs="+", default=list(RATES))
    ap.add_argument("--no-nonlinear", action="store_true")
    args = ap.parse_args()
    env = environment()
    lin = linear_rows(tuple(args.rates))
    nl = [] if args.no_nonlinear else nonlinear_rows(NONLINEAR_RATE)
    data = {"environment": env, "robust": ROBUST, "rates_hz": list(args.rates), "linear": lin, "nonlinear": nl,
            "ours_never_longer_than_peer": all(r["ours_not_longer"] for r in lin)}
    j, m = write_results("drive_rate", data, markdown(lin, nl, env))
    print(f"wrote {j} and {m}")


if __name__ == "__main__":
    main()
