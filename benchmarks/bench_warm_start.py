"""Cold vs warm-started solves, and Newton re-solves of the switch times, on the same and a nearby move.

For each plant (the linear model, descent to first bond, 1.08 J, robust r = 0 and 1; the
nonlinear slider-crank, reset 30.3 deg -> first bond 0 deg, r = 1) it measures

* **cold**: ``solve()`` without a warm start: the first call (building the NLP solvers) and
  then, with the built solvers cached, the median of ``--repeats`` calls;
* **warm, same move**: ``solve(..., warm_start=cold)`` (the bang-bang front end takes the
  arc signs and durations from the warm start and skips its grid stage);
* **warm, nearby move**: omega +2 %, end angle +1 deg, warm-started from the cold solution;
* **Newton**: :func:`wb_ocp.resolve` on the same and the nearby move (first call
  builds its CasADi Function; then the median), and how far its move time is from the NLP's
  warm-started solution of the same move (same arcs; ``rel_diff_vs_nlp``) and from the cold
  NLP solution (``rel_diff_vs_cold_nlp``, which may have found other arcs).

Times: ``wall`` is the whole ``solve()`` call (NLP, guesses, switching-function check);
``nlp`` is the IPOPT time alone. The speed-up target of the issue (>= 3x) is on the warm
re-solve of the same move.

    python benchmarks/bench_warm_start.py [--repeats 5] [--no-nonlinear]

writes ``benchmarks/results/warm_start.{json,md}``.
"""

from __future__ import annotations

import argparse
import math
import os
import statistics
import sys
import time
from pathlib import Path
from typing import Any

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")  # tiny matrices: BLAS threads only contend (see tests/conftest.py)

sys.path.insert(0, str(Path(__file__).resolve().parent))


def _timed(fn, repeats: int) -> tuple[Any, list[float], list[float], list[int]]:
    walls, nlps, iters = [], [], []
    out = None
    for _ in range(repeats):
        t0 = time.perf_counter()
        out = fn()
        walls.append(time.perf_counter() - t0)
        nlps.append(float(out.stats.get("nlp_time_s", out.stats.get("newton_time_s", float("nan")))))
        iters.append(int(out.stats.get("iterations", -1)))
    return out, walls, nlps, iters


def case(label: str, plant, move, robust: int, transcription, repeats: int) -> dict[str, Any]:
    from wb_ocp import resolve as newton_resolve
    from wb_ocp import solve
    from wb_ocp.errors import WbOcpError

    near_plant = plant.scaled(omega_scale=1.02)
    near_move = move.replace(end=move.end + math.radians(1.0))
    kw = dict(robust=robust, transcription=transcription)
    res: dict[str, Any] = {"case": label, "robust": robust, "move": move.to_dict(), "near_move": near_move.to_dict()}

    t0 = time.perf_counter()
    cold = solve(plant, move, "bang-bang", **kw)
    res["cold_first_wall_s"] = time.perf_counter() - t0
    res["cold_first_build_s"] = cold.stats["build_time_s"]
    cold, w, n, it = _timed(lambda: solve(plant, move, "bang-bang", **kw), repeats)
    res["cold"] = {"wall_s": statistics.median(w), "nlp_s": statistics.median(n), "iterations": it[-1],
                   "move_time_s": cold.move_time_s, "arcs": len(cold.decision.get("signs", []))}
    warm, w, n, it = _timed(lambda: solve(plant, move, "bang-bang", warm_start=cold, **kw), repeats)
    res["warm_same"] = {"wall_s": statistics.median(w), "nlp_s": statistics.median(n), "iterations": it[-1],
                        "move_time_s": warm.move_time_s,
                        "rel_diff_move_time": abs(warm.move_time_s - cold.move_time_s) / cold.move_time_s}
    near_cold, w, n, it = _timed(lambda: solve(near_plant, near_move, "bang-bang", **kw), max(1, repeats // 2))
    res["cold_near"] = {"wall_s": statistics.median(w), "nlp_s": statistics.median(n), "iterations": it[-1],
                        "move_time_s": near_cold.move_time_s}
    near, w, n, it = _timed(lambda: solve(near_plant, near_move, "bang-bang", warm_start=cold, **kw), repeats)
    res["warm_near"] = {"wall_s": statistics.median(w), "nlp_s": statistics.median(n), "iterations": it[-1],
                        "move_time_s": near.move_time_s,
                        "rel_diff_vs_cold": abs(near.move_time_s - near_cold.move_time_s) / near_cold.move_time_s}
    for key, args, ref in (("newton_same", (), cold), ("newton_near", (near_plant, near_move), near)):
        try:
            t0 = time.perf_counter()
            first = newton_resolve(cold, *args)
            first_s = time.perf_counter() - t0
            sol, w, n, it = _timed(lambda a=args: newton_resolve(cold, *a), repeats * 4)
            res[key] = {"first_wall_s": first_s, "built": bool(first.stats["built"]), "wall_s": statistics.median(w),
                        "wall_min_s": min(w), "newton_s": statistics.median(n), "newton_min_s": min(n),
                        "iterations": it[-1], "move_time_s": sol.move_time_s,
                        "rel_diff_vs_nlp": abs(sol.move_time_s - ref.move_time_s) / ref.move_time_s,
                        "rel_diff_vs_cold_nlp": abs(sol.move_time_s - (near_cold if args else cold).move_time_s)
                        / (near_cold if args else cold).move_time_s,
                        "same_arcs_as_cold_nlp": sol.decision["signs"] == (near_cold if args else cold).decision.get(
                            "signs")}
        except WbOcpError as exc:
            res[key] = {"error": f"{type(exc).__name__}: {exc}"}
    res["speedup_same_nlp"] = res["cold"]["nlp_s"] / res["warm_same"]["nlp_s"]
    res["speedup_same_wall"] = res["cold"]["wall_s"] / res["warm_same"]["wall_s"]
    res["speedup_near_nlp"] = res["cold_near"]["nlp_s"] / res["warm_near"]["nlp_s"]
    res["speedup_near_wall"] = res["cold_near"]["wall_s"] / res["warm_near"]["wall_s"]
    return res


def _ms(v: Any) -> str:
    return f"{1e3 * v:.2f}" if isinstance(v, float) and math.isfinite(v) else "-"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--no-nonlinear", action="store_true", help="skip the (slow) nonlinear plant")
    ap.add_argument("--name", default="warm_start")
    args = ap.parse_args(argv)
    from _common import environment, markdown_table, write_results

    from wb_ocp import LinearWireBonder, Move, MultipleShooting, NonlinearWireBonder
    from wb_ocp.ocp.context import NONLINEAR_NODES_PER_SEGMENT

    # Source: SPEC 4.1 (Table 7.1/7.3) descent to first bond 0.5288 rad at 1.08 J; SPEC 4.2 reset 30.3 -> 0 deg
    cases = [("linear, descent first bond", LinearWireBonder(inertia_factor=1.08), Move(0.5288, 0.0), r,
              MultipleShooting(), args.repeats) for r in (0, 1)]
    if not args.no_nonlinear:
        cases.append(("nonlinear, reset -> first bond", NonlinearWireBonder(), Move(math.radians(30.3), 0.0), 1,
                      MultipleShooting(nodes_per_segment=NONLINEAR_NODES_PER_SEGMENT), max(2, args.repeats // 2)))
    results = []
    for c in cases:
        print(f"{c[0]}, r={c[3]} ...", file=sys.stderr, flush=True)
        results.append(case(*c))
    rows = []
    for r in results:
        ns, nn = r["newton_same"], r["newton_near"]
        rows.append([
            f"{r['case']}, r={r['robust']} ({r['cold']['arcs']} arcs)",
            f"{_ms(r['cold']['wall_s'])} / {_ms(r['cold']['nlp_s'])} ({r['cold']['iterations']} it)",
            f"{_ms(r['warm_same']['wall_s'])} / {_ms(r['warm_same']['nlp_s'])} ({r['warm_same']['iterations']} it)",
            f"**{r['speedup_same_nlp']:.1f}x** / {r['speedup_same_wall']:.1f}x",
            f"{_ms(r['cold_near']['wall_s'])} / {_ms(r['cold_near']['nlp_s'])}",
            f"{_ms(r['warm_near']['wall_s'])} / {_ms(r['warm_near']['nlp_s'])} ({r['warm_near']['iterations']} it)",
            f"{r['speedup_near_nlp']:.1f}x / {r['speedup_near_wall']:.1f}x",
            (f"{_ms(ns['wall_s'])} (min {_ms(ns['wall_min_s'])}, {ns['iterations']} it)" if "wall_s" in ns
             else ns["error"][:60]),
            (f"**{_ms(nn['wall_s'])}** (min {_ms(nn['wall_min_s'])}, {nn['iterations']} it, build "
             f"{nn['first_wall_s']:.2f} s), "
             f"rel. diff to NLP {nn['rel_diff_vs_nlp']:.1e}" if "wall_s" in nn else nn["error"][:60]),
        ])
    env = environment()
    md = ("# Warm start: cold vs warm re-solves\n\n"
          f"`python benchmarks/bench_warm_start.py --repeats {args.repeats}` on {env['cpu_count']} CPUs, load "
          f"average {env.get('load_average_1_5_15')} (the machine was shared; medians). Times in ms as wall / NLP "
          "(IPOPT alone); "
          "cold = no warm start with the NLP solvers already built (cached). Nearby move: omega +2 %, end +1 deg. "
          "Newton = `wb_ocp.resolve` (damped Newton on the arc durations with one compiled CasADi "
          "Function; for the nonlinear plant, which has more arcs than end conditions, on the KKT conditions); "
          "median and, as the least disturbed sample on a shared machine, min.\n\n"
          + markdown_table(["case", "cold", "warm same move", "speed-up same (NLP / wall)", "cold nearby",
                            "warm nearby", "speed-up nearby", "Newton same move", "Newton nearby move"], rows))
    j, m = write_results(args.name, {"environment": env, "repeats": args.repeats, "results": results}, md)
    print(md)
    print(f"wrote {j} and {m}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
