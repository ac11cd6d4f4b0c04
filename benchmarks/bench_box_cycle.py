"""The box cycle (``problems/bond_cycle_box.toml``): the drive-rate search with a budget by the min-peak LP vs by
IPOPT, same run.

The bond cycle on the nonlinear plant with the amplifier lag at 20 kHz, every move robust over omega +-5 %,
J +-10 %, b +-10 % by scenario exchange (:mod:`wb_ocp.robustness`; what ``wb-ocp demo`` designs as its third
row). Each scenario design searches the sample count N; each N is decided

* **min-peak** -- the default: the least peak of its samples by sequential LP over every scenario's end rows
  (the amplitude circle as its inscribed 64-gon, ``front_ends/bang_bang/sequential.py``), the minimal N
  smoothed by Gauss-Newton SQP;
* **ipopt** -- ``[front_end] min_peak = false``: IPOPT's smoothing NLP per N over the scenarios (the exact
  circle), the N - 1 probe capped at twice the feasible N's iterations (what every box design did before; the
  robust-order seeds then by IPOPT too);
* **baseline** (with ``--baseline ROOT``, one round: it is the slow one) -- the defaults with the wb_ocp of
  ``ROOT`` (``git archive <commit> | tar -x -C ROOT``): the code before the budget's min-peak LP, whose box
  designs ran IPOPT per N and whose rest designs (the seeds) the min-peak LP.

Each in a **fresh process** with the cycle's moves in ``--workers`` processes (default 2, as the demo), the
derivative blocks compiled to C (``WB_OCP_COMPILE=1``, as the demo; the compile in a private cache folder
made by the first method run: its time is reported apart and both methods then load the same files).
Judged on an **independent grid** over the box (``bench_robustness.check_grid``: 9 omegas x 4 inertias x 4
dampings, off the design's search grid; the box search's RK4 over the grid, scipy DOP853 at the worst point,
the command gravity-compensated for the nominal plant as the drive plays it). Run::

    OPENBLAS_NUM_THREADS=1 python benchmarks/bench_box_cycle.py [--rounds 1] [--workers 2] [--baseline ROOT]

Writes ``benchmarks/results/box_cycle.{json,md}``.
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))

from _common import environment, markdown_table, spawn_worker, worker_entry, write_results  # noqa: E402

PROBLEM = HERE.parent / "problems" / "bond_cycle_box.toml"
METHODS = ("min-peak", "ipopt", "baseline")
WIDTH = 0.05  # the problem file's omega half-width


def run_method(spec: dict[str, Any]) -> dict[str, Any]:
    """One box cycle by ``spec["method"]`` in this process, judged on the independent grid."""
    import dataclasses

    from bench_robustness import judge

    from wb_ocp import load_problem
    from wb_ocp.cycle import solve_cycle

    prob = load_problem(PROBLEM)
    if spec["method"] == "ipopt":
        prob = dataclasses.replace(prob, front_end_options={**prob.front_end_options, "min_peak": False})
    t0 = time.perf_counter()
    res = solve_cycle(prob, workers=spec["workers"])
    wall = time.perf_counter() - t0
    moves = []
    for m in res.moves:
        box = m.solution.checks["box"]
        moves.append({"name": m.name, "move_time_s": m.move_time_s, "samples": len(m.solution.decision.samples),
                      "exchanges": box["exchanges"], "scenarios": box["n_scenarios"], "result": box["result"],
                      "design_worst_m_s2": box["worst_residual_m_s2"]})
    return {"method": spec["method"], "wall_s": wall, "cycle_time_s": res.cycle_time_s, "moves": moves,
            "judge": judge(res, WIDTH), "status": "ok"}


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if worker_entry(argv, run_method):
        return 0
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rounds", type=int, default=1)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--timeout", type=float, default=3600.0)
    ap.add_argument("--baseline", metavar="ROOT", help="also run the defaults with the wb_ocp of ROOT, one round")
    args = ap.parse_args(argv)
    runs: dict[str, list[dict[str, Any]]] = {m: [] for m in METHODS}
    path0 = os.environ.get("PYTHONPATH")
    with tempfile.TemporaryDirectory() as cache:
        os.environ["WB_OCP_CACHE_DIR"] = cache
        os.environ["WB_OCP_COMPILE"] = "1"
        first = None
        for k in range(args.rounds):
            order = [m for m in (METHODS if k % 2 == 0 else METHODS[::-1])
                     if m != "baseline" or (args.baseline and k == 0)]
            for m in order:
                if m == "baseline":
                    os.environ["PYTHONPATH"] = str(Path(args.baseline).resolve())
                elif path0 is None:
                    os.environ.pop("PYTHONPATH", None)
                else:
                    os.environ["PYTHONPATH"] = path0
                out = spawn_worker(Path(__file__), {"method": m, "workers": args.workers}, args.timeout)
                if first is None:
                    first = {"method": m, **{key: out.get(key) for key in ("wall_s", "process_wall_s")}}
                    out["compiled_here"] = True  # this run compiled the blocks (the cache was empty)
                runs[m].append(out)
                print(f"round {k + 1} {m}: {out.get('wall_s', float('nan')):.1f} s, cycle "
                      f"{(out.get('cycle_time_s') or float('nan')) * 1e3:.2f} ms, {out.get('status')}", flush=True)
    data = {"environment": environment(), "rounds": args.rounds, "workers": args.workers, "runs": runs,
            "first_run_compiled": first, "baseline": args.baseline}
    write_results("box_cycle", data, markdown(data))
    return 0


def markdown(data: dict[str, Any]) -> str:
    runs = data["runs"]

    def med(m: str) -> float | None:
        w = [r["wall_s"] for r in runs[m] if r.get("status") == "ok" and not r.get("compiled_here")]
        w = w or [r["wall_s"] for r in runs[m] if r.get("status") == "ok"]
        return statistics.median(w) if w else None

    rows = []
    for m in METHODS:
        if m == "baseline" and not data.get("baseline"):
            continue
        ok = [r for r in runs[m] if r.get("status") == "ok"]
        if not ok:
            rows.append([m, "-", "-", "-", "-", "-", runs[m][0].get("status") if runs[m] else "not run"])
            continue
        r = ok[0]
        j = r["judge"]
        rows.append([m, f"{med(m):.1f}", f"{r['cycle_time_s'] * 1e3:.2f}",
                     " / ".join(str(x["samples"]) for x in r["moves"]),
                     " / ".join(str(x["exchanges"]) for x in r["moves"]),
                     f"{j['worst_residual_m_s2']:.3f} ({j['worst_move']}), scipy {j['worst_residual_scipy_m_s2']:.3f}",
                     "ok" if j["within_limit"] else "above the limit"])
    a, b, c = med("min-peak"), med("ipopt"), med("baseline")
    lines = ["# The box cycle: the budget's drive-rate search by the min-peak LP vs IPOPT (issue 11)", "",
             f"`problems/bond_cycle_box.toml`, {data['workers']} worker processes, compiled blocks "
             f"(`WB_OCP_COMPILE=1`), {data['rounds']} round(s), fresh processes; judged on the 9 x 4 x 4 grid "
             "over the box (RK4 over the grid, scipy DOP853 at its worst point; limit 10 m/s^2).", "",
             markdown_table(["method", "wall s", "cycle ms", "samples per move", "exchanges per move",
                             "worst on the check grid (m/s^2)", "judged"], rows), ""]
    if a and b:
        lines.append(f"ipopt / min-peak wall time: **{b / a:.1f}x** (same run).")
        lines.append("")
    if a and c:
        lines.append(f"baseline (`{data['baseline']}`) / min-peak wall time: **{c / a:.1f}x** (same run, one "
                     "baseline round).")
        lines.append("")
    f = data.get("first_run_compiled")
    if f:
        lines.append(f"The first run ({f['method']}) compiled the blocks into an empty cache folder; its wall "
                     f"{f.get('wall_s') or float('nan'):.1f} s is not in the medians when another round exists.")
        lines.append("")
    lines.append("`OPENBLAS_NUM_THREADS=1 python benchmarks/bench_box_cycle.py --rounds "
                 f"{data['rounds']} --workers {data['workers']}"
                 + (f" --baseline {data['baseline']}`" if data.get("baseline") else "`"))
    return "\n".join(lines) + "\n"


if __name__ == "__main__":
    raise SystemExit(main())
