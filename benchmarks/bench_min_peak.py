"""The drive-rate search on the nonlinear plant: min-peak LP per N vs IPOPT's NLP per N, same run.

For the five thesis moves on the nonlinear slider-crank (``problems/nonlinear/*.toml``), robust orders
0, 1, 2, without and with the amplifier lag, at a drive rate (default 10 kHz), each in a **fresh process**
(cold = build + first solve with its continuous seed, imports and the IPOPT/HiGHS libraries loaded before
the clock starts; the disk cache off):

* **min-peak** -- ``wb_ocp.solve(plant, move, robust=r, drive_rate_hz=rate)``, the default: each N decided by
  the least peak of its samples (sequential LP, ``front_ends/bang_bang/sequential.py``), the minimal N
  smoothed by Gauss-Newton SQP;
* **ipopt** -- the same with ``min_peak=False``: IPOPT's smoothing NLP per N, the N - 1 probe capped at twice
  the feasible N's iterations (what every non-LTI drive-rate design did before).

Both must end on the same N, certified; the table gives each method's N, status, cold time, the largest
sample difference where the N agree and the time ratio (ipopt / min-peak). Rounds are interleaved
(``_common.interleaved``); medians. Run::

    PYTHONPATH=$PWD OPENBLAS_NUM_THREADS=1 python benchmarks/bench_min_peak.py [--rounds 1] [--rate 10000] \
        [--random 24 --seed 20261220]

``--random K`` adds K random moves on the descent's problem file (:func:`random_cases`), each at its own rate.

Writes ``benchmarks/results/min_peak.{json,md}``.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))

from _common import (  # noqa: E402
    NONLINEAR_MOVES,
    environment,
    fmt_ratio,
    fmt_s,
    markdown_table,
    median_or_none,
    nonlinear_case,
    nonlinear_sweep,
    nonlinear_thesis_cases,
    ratio,
    timed_design,
    worker_entry,
    write_results,
)

METHODS = {"min_peak": "min-peak LP per N (default)", "ipopt": "IPOPT's NLP per N (min_peak=false)"}


def run(spec: dict[str, Any]) -> dict[str, Any]:
    """One drive-rate design in this (fresh) process: ``spec`` = method, move, robust, lag, rate."""
    from wb_ocp import solve

    prob, plant, move = nonlinear_case(spec)
    sol, row = timed_design(lambda: solve(plant, move, "bang-bang", robust=spec["robust"],
                                          transcription=prob.transcription, drive_rate_hz=spec["rate"],
                                          min_peak=spec["method"] == "min_peak"))
    if sol is None:
        return row
    dr = sol.checks["drive_rate"]
    return {**row, "extra": {"samples": dr["samples"], "certified": dr["certified"], "verified": dr.get("verified"),
                             "search_time_s": dr["search_time_s"], "values": list(sol.decision.samples),
                             "tries": [[t["samples"], t["feasible"], t.get("iterations")] for t in dr["tries"]]}}


def random_cases(n: int, seed: int) -> list[dict[str, Any]]:
    """``n`` random drive-rate designs on the descent's problem file: start and end uniform in 0-30 deg (the
    crank's working range; an end within 2 deg of the start moved 3 deg away), robust order 0-2, lag off or
    on, 5 or 20 kHz (numpy's default generator, ``seed``)."""
    import numpy as np

    rng = np.random.default_rng(seed)
    out = []
    for i in range(n):
        a, b = (round(float(x), 2) for x in rng.uniform(0.0, 30.0, 2))
        if abs(a - b) < 2.0:
            b = round(a + 3.0 if a < 27.0 else a - 3.0, 2)
        out.append({"move": "descent_first_bond", "label": f"random {i} ({a:g} to {b:g} deg)", "start_deg": a,
                    "end_deg": b, "robust": int(rng.integers(0, 3)), "lag": bool(rng.integers(0, 2)),
                    "rate": float(rng.choice([5000.0, 20000.0]))})
    return out


def markdown(data: dict[str, Any]) -> str:
    rows, ratios, same, search, both_failed = [], [], 0, [], 0
    for c in data["cases"]:
        a, b = c["min_peak"], c["ipopt"]
        r = ratio(b.get("cold_s"), a.get("cold_s"))
        both = not a.get("failed") and not b.get("failed")
        same_n = both and a["extra"]["samples"] == b["extra"]["samples"]
        diff = (max(abs(x - y) for x, y in zip(a["extra"]["values"], b["extra"]["values"])) if same_n else None)
        if both and r is not None:
            ratios.append(r)
            search.append(ratio(b["extra"]["search_time_s"], a["extra"]["search_time_s"]))
        same += bool(same_n and a["extra"]["certified"] and b["extra"]["certified"])
        both_failed += bool(a.get("failed") and b.get("failed"))

        def cell(m: dict[str, Any]) -> list[Any]:
            if m.get("failed"):
                return [m.get("status", "failed")[:60], "-", "-", "-"]
            e = m["extra"]
            return [e["samples"], f"{m['status']}{'' if e['certified'] else ', uncertified'}",
                    fmt_s(e["search_time_s"]), fmt_s(m["cold_s"])]
        rows.append([c.get("label", c["move"]), c["robust"], "yes" if c["lag"] else "no", f"{c['rate'] / 1e3:g}",
                     *cell(a), *cell(b),
                     "-" if diff is None else f"{diff:.1e}", fmt_ratio(r)])
    env = data["environment"]
    head = ["move", "r", "lag", "kHz", "min-peak: N", "status", "search (s)", "cold (s)",
            "ipopt: N", "status", "search (s)", "cold (s)", "max |Δu| (Nm)", "ipopt / min-peak"]
    ratios.sort()
    search = sorted(x for x in search if x is not None)
    failed = f" (both methods fail in {both_failed}: see the table)" if both_failed else ""
    summary = (f"**Result:** the same certified N in {same} of {len(data['cases'])} cases{failed}; the min-peak "
               f"search is {median_or_none(search):.1f}x faster than IPOPT's (median of the searches; range "
               f"{search[0]:.1f}-{search[-1]:.1f}x), {median_or_none(ratios):.1f}x cold for the whole design "
               f"(continuous seed included; range {ratios[0]:.2f}-{ratios[-1]:.1f}x)."
               if ratios else "**Result:** no comparable case.")
    return "\n".join([
        f"# Drive-rate search on the nonlinear plant (thesis moves at {data['rate']:g} Hz"
        f"{', and random moves' if data.get('random') else ''}): min-peak LP vs IPOPT per N\n",
        f"Generated by `python benchmarks/bench_min_peak.py {' '.join(data['argv'])}` on {env.get('date_utc')} "
        f"({env.get('cpu_count')} CPUs, casadi {env.get('casadi')}); load average "
        f"{env.get('load_average_1_5_15')} at start; "
        f"{data['rounds']} round(s), medians; per-process cap {data['timeout_s']:.0f} s.\n",
        summary + "\n",
        "Cold = a fresh process's build + first solve (imports excluded), the continuous seed included; search = "
        "the N search alone (`checks.drive_rate.search_time_s`). Samples agree to IPOPT's bound relaxation "
        "(1e-8 of the limit on each saturated sample) and the end map's conditioning.\n",
        markdown_table(head, rows),
    ])


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if worker_entry(argv, run):
        return 0
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rounds", type=int, default=1)
    ap.add_argument("--rate", type=float, default=10000.0, help="drive rate, Hz")
    ap.add_argument("--timeout", type=float, default=300.0, help="per-process cap, s")
    ap.add_argument("--moves", nargs="*", default=list(NONLINEAR_MOVES), choices=NONLINEAR_MOVES)
    ap.add_argument("--random", type=int, default=0, help="also this many random moves (start, end in the crank's "
                    "0-30 deg, at least 2 deg apart; r 0-2, lag, 5 or 20 kHz drawn too)")
    ap.add_argument("--seed", type=int, default=20261220, help="seed of the random moves")
    args = ap.parse_args(argv)
    cases = [{**c, "rate": args.rate} for c in nonlinear_thesis_cases(args.moves)]
    cases += random_cases(args.random, args.seed)
    out = nonlinear_sweep(Path(__file__), list(METHODS), cases, args.rounds, args.timeout)
    data = {"environment": environment(), "argv": argv, "rounds": args.rounds, "rate": args.rate, "random": args.random,
            "timeout_s": args.timeout, "cases": out}
    for p in write_results("min_peak", data, markdown(data)):
        print("wrote", p)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
