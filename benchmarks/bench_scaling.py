"""Scaling study (issue 11 item 5): how wb_ocp's solve time grows with the grid intervals of its
grid stage (50-800), the robust order (0-3) and the shooting nodes per segment (6-24), on the
linear model and the nonlinear slider-crank, with the peers' scaling where it is cheap.

Move: the descent to first bond (linear: ``problems/thesis/descent_first_bond.toml``; nonlinear:
``problems/nonlinear/descent_first_bond.toml``). Sweeps (one parameter at a time, the others at
their defaults; robust order 1 unless the sweep is over it):

* ``intervals`` -- ``MultipleShooting(intervals=N)`` for wb_ocp; the peers (linear: condensed SX
  ``nlpsol`` and HiGHS LP + Brent of ``bench_linear.py``; nonlinear: the mapped-SX RK4 ``nlpsol``
  of ``bench_nonlinear.py``) on the same N;
* ``robust`` -- r = 0..3 (wb_ocp and the peers at N = 200);
* ``nodes_per_segment`` -- 6, 12, 24 (wb_ocp only; the peers have no arcs).

Every point is a fresh process (``_common.interleaved``; cold = build + first solve, warm = one
re-solve), medians over ``--rounds``. The growth is summarised by the log-log slope of the time
against the parameter (intervals, nodes) or, for the robust order, against the state count
nx = 4 + 2r: slope <= 1 means at most linear growth.

Run ``python benchmarks/bench_scaling.py`` (2 rounds) or ``--quick`` (1 round, fewer points); ``--sweeps``
and ``--no-peers`` run a part (e.g. ``--sweeps robust --no-peers --rounds 5``);
``--render-only`` rewrites ``scaling.md`` from ``scaling.json``. The wb_ocp under test is whatever
``import wb_ocp`` gives (``PYTHONPATH=/path/to/checkout``), in CasADi's virtual machine without a disk cache,
or with ``--default-config`` as it runs by default (its arc Newton's RK4 step compiled, from a private disk cache
that one unrecorded round fills first).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

from _common import (  # noqa: E402
    RESULTS,
    environment,
    fmt_s,
    interleaved,
    markdown_table,
    runs_from_log,
    summarise_runs,
    worker_entry,
    write_results,
)

MOVE = "descent_first_bond"
INTERVALS = (50, 100, 200, 400, 800)
ROBUST = (0, 1, 2, 3)
NODES = (6, 12, 24)
QUICK = {"intervals": (50, 200, 800), "robust": (0, 1, 3), "nodes_per_segment": (6, 24)}
PEERS = {"linear": ("nlpsol", "lp"), "nonlinear": ("nlpsol",)}
#: Skip peers above these sizes (their build alone takes minutes there).
PEER_MAX_INTERVALS = {"linear": 800, "nonlinear": 400}


def run_worker(spec: dict[str, Any]) -> dict[str, Any]:
    if spec["bench"] == "linear":
        import bench_linear

        return bench_linear.run_worker(spec)
    import bench_nonlinear

    return bench_nonlinear.run_worker(spec)


SWEEPS = ("intervals", "robust", "nodes_per_segment")


def points(bench: str, quick: bool, sweeps: tuple[str, ...] = SWEEPS,
           peers: bool = True) -> list[tuple[str, Any, list[dict[str, Any]]]]:
    """``(sweep, value, specs)`` for every point of ``bench`` in ``sweeps`` (``peers`` false: wb_ocp only)."""
    def sweep(name: str, full: tuple[int, ...]) -> tuple[int, ...]:
        return () if name not in sweeps else QUICK[name] if quick else full

    peer_names = PEERS[bench] if peers else ()

    out = []
    for n in sweep("intervals", INTERVALS):
        specs = [{"bench": bench, "method": "wb_ocp", "move": MOVE, "robust": 1, "intervals": n}]
        if n <= PEER_MAX_INTERVALS[bench]:
            specs += [{"bench": bench, "method": p, "move": MOVE, "robust": 1, "N": n} for p in peer_names]
        out.append(("intervals", n, specs))
    for r in sweep("robust", ROBUST):
        specs = [{"bench": bench, "method": "wb_ocp", "move": MOVE, "robust": r}]
        specs += [{"bench": bench, "method": p, "move": MOVE, "robust": r, "N": 200} for p in peer_names]
        out.append(("robust", r, specs))
    for k in sweep("nodes_per_segment", NODES):
        out.append(("nodes_per_segment", k, [{"bench": bench, "method": "wb_ocp", "move": MOVE, "robust": 1,
                                              "nodes_per_segment": k}]))
    return out


def slope(xs: list[float], ts: list[float | None]) -> float | None:
    """Least-squares slope of log t against log x (None with fewer than two points)."""
    pts = [(math.log(x), math.log(t)) for x, t in zip(xs, ts) if t is not None and t > 0]
    if len(pts) < 2:
        return None
    a = np.array(pts)
    return float(np.polyfit(a[:, 0], a[:, 1], 1)[0])


def analyse(rows: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """Per bench x sweep x method: the log-log slope of the cold and warm medians."""
    out = []
    keys = sorted({(r["bench"], r["sweep"], r["method"]) for r in rows})
    for bench, sw, m in keys:
        rs = sorted([r for r in rows if (r["bench"], r["sweep"], r["method"]) == (bench, sw, m)],
                    key=lambda r: r["value"])
        xs = [float(4 + 2 * r["value"]) if sw == "robust" else float(r["value"]) for r in rs]
        out.append({"bench": bench, "sweep": sw, "method": m, "x": "nx = 4 + 2r" if sw == "robust" else sw,
                    "values": [r["value"] for r in rs], "slope_cold": slope(xs, [r["cold_median_s"] for r in rs]),
                    "slope_warm": slope(xs, [r["warm_median_s"] for r in rs]),
                    "failed": [r["value"] for r in rs if r["move_time_s"] is None]})
    return out


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if worker_entry(argv, run_worker):
        return 0
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="1 round, fewer points")
    ap.add_argument("--rounds", type=int, help="rounds (default 2, quick 1)")
    ap.add_argument("--benches", nargs="*", default=["linear", "nonlinear"], choices=["linear", "nonlinear"])
    ap.add_argument("--name", default="scaling")
    ap.add_argument("--sweeps", nargs="*", default=list(SWEEPS), choices=SWEEPS, help="the sweeps to run (all)")
    ap.add_argument("--no-peers", action="store_true", help="wb_ocp only (the peers' robust points take minutes)")
    ap.add_argument("--from-runlog", action="store_true",
                    help="rebuild the results from the workers' run log (an interrupted run) instead of solving")
    ap.add_argument("--render-only", action="store_true")
    ap.add_argument("--timeout", type=float, default=900.0, help="per-process cap (s); a point over it is recorded")
    ap.add_argument("--default-config", action="store_true",
                    help="wb_ocp as it runs by default (the arc Newton's RK4 step compiled, in a private disk cache "
                         "primed by one unrecorded round) instead of CasADi's virtual machine without a disk cache")
    args = ap.parse_args(argv)
    if args.render_only:
        data = json.loads((RESULTS / f"{args.name}.json").read_text())
        print("wrote", *write_results(args.name, data, markdown(data)))
        return 0
    rounds = args.rounds or (1 if args.quick else 2)
    t0 = time.perf_counter()
    env = environment()
    pts = [(b, sw, v, specs) for b in args.benches
           for sw, v, specs in points(b, args.quick, tuple(args.sweeps), not args.no_peers)]
    groups = [[{**s, "warm": 1, "label": f"{b} {sw}={v} {s['method']}"} for s in specs] for b, sw, v, specs in pts]
    config = "virtual machine: WB_OCP_CACHE_DIR=off (nothing compiled)"
    if args.default_config and not args.from_runlog:
        import tempfile

        os.environ["WB_OCP_CACHE_DIR"] = tempfile.mkdtemp(prefix="wb_ocp_scaling_")  # the workers inherit it
        os.environ.pop("WB_OCP_COMPILE", None)
        interleaved(Path(__file__), groups, 1, timeout_s=args.timeout)  # priming: compiles, not recorded
        config = "default: the arc Newton's RK4 step compiled, loaded from a disk cache primed by one unrecorded round"
    runs = runs_from_log(Path(__file__), groups, rounds) if args.from_runlog else interleaved(
        Path(__file__), groups, rounds, timeout_s=args.timeout,
                       log=lambda s: print(s, file=sys.stderr, flush=True))
    rows = []
    for (b, sw, v, _), g, rr in zip(pts, groups, runs):
        for spec, x in zip(g, rr):
            s = summarise_runs(x)
            rows.append({"bench": b, "sweep": sw, "value": v, "method": spec["method"],
                         **{k: s[k] for k in ("cold_median_s", "warm_median_s", "move_time_s", "iterations",
                                              "status")}, "runs": x})
    data = {"benchmark": "scaling", "environment": env, "load_average_end": environment().get("load_average_1_5_15"),
            "rounds": rounds, "quick": args.quick, "configuration": config, "timeout_s": args.timeout, "move": MOVE,
            "rows": rows,
            "growth": analyse(rows),
            "invocation": "python benchmarks/bench_scaling.py " + " ".join(argv),
            "wall_time_s": time.perf_counter() - t0}
    print("wrote", *write_results(args.name, data, markdown(data)))
    return 0


def _slope(v: float | None) -> str:
    return "-" if v is None else f"{v:.2f}"


def markdown(data: dict[str, Any]) -> str:
    env = data["environment"]
    md = ["# Scaling of the solve time (issue 11 item 5)\n",
          f"Generated by `{data['invocation'].strip()}` on {env['date_utc']} ({env['cpu_count']} CPUs, casadi "
          f"{env['casadi']}, wb_ocp {env['wb_ocp']}); load average {env.get('load_average_1_5_15')} at start, "
          f"{data.get('load_average_end')} at the end; {data['rounds']} round(s); wall time "
          f"{data['wall_time_s'] / 60:.0f} min. Move: {data['move']} (linear: thesis linear model; nonlinear: "
          "slider-crank). One parameter varies at a time; robust order 1 unless it is the varied one. "
          f"Per-process cap {data.get('timeout_s', 900):g} s (a point over it is shown as a timeout)"
          + ("; `--quick` points only." if data.get("quick") else ".")
          + f" wb_ocp's configuration: {data.get('configuration', 'virtual machine: WB_OCP_CACHE_DIR=off')}.\n",
          "Each point is a fresh process: cold = build + first solve (imports excluded), warm = one re-solve. "
          "The machine was shared with other jobs: single points carry tens of percent of noise; the slopes "
          "over a sweep are what to read. Slope = least-squares slope of log(time) against log(parameter) "
          "(robust order: against the state count nx = 4 + 2r); slope ≤ 1 means the time grows at most "
          "linearly.\n"]
    for bench in ("linear", "nonlinear"):
        rows = [r for r in data["rows"] if r["bench"] == bench]
        if not rows:
            continue
        md.append(f"## {bench.capitalize()} model\n")
        for sw in ("intervals", "robust", "nodes_per_segment"):
            rs = [r for r in rows if r["sweep"] == sw]
            if not rs:
                continue
            methods = list(dict.fromkeys(r["method"] for r in rs))
            values = sorted({r["value"] for r in rs})
            table = []
            for v in values:
                cells: list[Any] = [v]
                for m in methods:
                    r = next((x for x in rs if x["value"] == v and x["method"] == m), None)
                    if r is None:
                        cells += ["-", "-"]
                    elif r["move_time_s"] is None:
                        cells += [f"failed ({str(r['status'])[:40]})", "-"]
                    else:
                        cells += [f"{fmt_s(r['cold_median_s'])} / {fmt_s(r['warm_median_s'])}",
                                  f"{r['move_time_s'] * 1e3:.4f}"]
                table.append(cells)
            head = [sw] + [h for m in methods for h in (f"{m} cold / warm (s)", f"{m} move (ms)")]
            md += [f"### {sw}\n", markdown_table(head, table)]
            grow = [g for g in data["growth"] if g["bench"] == bench and g["sweep"] == sw]
            md.append("Slopes (cold, warm): " + "; ".join(
                f"{g['method']} {_slope(g['slope_cold'])}, {_slope(g['slope_warm'])}"
                + (f" (failed at {g['failed']})" if g["failed"] else "") for g in grow) + ".\n")
    md += ["## Verdict\n", verdict(data), ""]
    return "\n".join(md) + "\n"


def verdict(data: dict[str, Any]) -> str:
    """One line per wb_ocp sweep: cold and warm each at most linear (slope <= 1.1) or not."""
    def linear(slope: float | None) -> bool:
        return slope is not None and slope <= 1.1

    lines = []
    for g in data["growth"]:
        if g["method"] != "wb_ocp":
            continue
        cold, warm = linear(g["slope_cold"]), linear(g["slope_warm"])
        if g["failed"]:
            say = "NOT shown to be at most linear"
        elif cold and warm:
            say = "at most linear, cold and warm"
        else:
            say = " and ".join(f"{k} NOT at most linear" for k, ok in (("cold", cold), ("warm", warm)) if not ok)
        failed = f"; failed at {g['failed']}" if g["failed"] else ""
        lines.append(f"- {g['bench']}, {g['sweep']}: cold slope {_slope(g['slope_cold'])}, warm "
                     f"{_slope(g['slope_warm'])} -- {say}{failed}.")
    return "\n".join(lines) + "\n"


if __name__ == "__main__":
    raise SystemExit(main())
