"""Bond-cycle benchmark (issue 5): cycle time and worst residual for each front end x design plant,
and the thesis's closed-loop cases (Fig. 7.11-7.15) as numbers.

The cycle is ``problems/bond_cycle.toml`` (SPEC 4.2: 30.3 -> 0 -> 16.5 -> 0 -> 6.6 -> 30.3 deg,
160.8 ms dwell). Design plants:

* ``linear, Table 7.3`` -- the thesis's way: linear model, Table 7.3 inertia factor per move, robust
  order 1, no lag, no gravity (evaluated with the gravity torque added along the planned angle);
* ``nonlinear, no lag`` -- the slider-crank plant with the file's robustness (robust order 2),
  designed without the amplifier lag;
* ``nonlinear + lag`` -- the same with the amplifier lag in the design plant (the problem file's);
* a suffix ``", robust N"`` overrides the file's robust order (2), e.g. ``"nonlinear, no lag, robust 1"``.

Every cycle is judged on the nonlinear plant with the amplifier lag (the problem's evaluation
plant) and, for comparison with the thesis (whose model has no lag), on the nonlinear plant
without it. "Worst residual" is the largest residual vibration of any move over the nominal plant,
omega +-5 %, J +-10 % (``inertia_scale``, J and mP together) and b +-10 %; "worst cycle" is the
largest cycle time over the same plants (settling times re-measured on each).

Closed loop (thesis 7.5): the thesis-way commands through the 2-DOF loop
(:mod:`wb_ocp.analysis.closed_loop`), four cases, with the default PD (critically damped at
100 Hz) and the thesis's gains (Table 4.3, read as N*m/rad and N*m*ms/rad).

Run ``python benchmarks/bench_cycle.py`` (about 10-20 min on 2 cores); ``--front-ends bang-bang``
to restrict; writes ``benchmarks/results/cycle.json`` and ``cycle.md``.
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import re
import sys
import time
import traceback
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parent))

from _common import environment, markdown_table, write_results  # noqa: E402

from wb_ocp.analysis.closed_loop import closed_loop_cases  # noqa: E402
from wb_ocp.cycle import CycleResult, cycle_time_on, evaluate_cycle, solve_cycle  # noqa: E402
from wb_ocp.demo import table_7_3_plants  # noqa: E402
from wb_ocp.front_ends import FRONT_ENDS  # noqa: E402
from wb_ocp.io import load_problem  # noqa: E402
from wb_ocp.ocp.transcription import MultipleShooting  # noqa: E402
from wb_ocp.plants import NonlinearWireBonder  # noqa: E402

ROOT = Path(__file__).resolve().parent.parent
#: Plant errors of the robustness columns (SPEC 5.5 / issue 5).
PERTURBATIONS = ({}, {"omega_scale": 0.95}, {"omega_scale": 1.05}, {"inertia_scale": 0.9}, {"inertia_scale": 1.1},
                 {"damping_scale": 0.9}, {"damping_scale": 1.1})
#: Thesis Table 7.6/7.7 cycle times (ms).
THESIS_MS = {"current": 285.6, "torque-optimised": 216.6, "bang-bang": 191.9, "ramped-sinusoid": 203.9}


def design(prob: Any, front_end: str, design_plant: str, workers: int) -> CycleResult:
    """Design the cycle; ``design_plant`` may end in ``", robust N"`` to override the file's robust order."""
    m = re.fullmatch(r"(.*), robust (\d)", design_plant)
    if m:
        return design(dataclasses.replace(prob, robust=int(m.group(2))), front_end, m.group(1), workers)
    if design_plant == "linear, Table 7.3":
        return solve_cycle(prob, plants=table_7_3_plants(), front_end=front_end, robust=1, scenarios=[],
                           transcription=MultipleShooting(), workers=workers)
    lag = design_plant == "nonlinear + lag"
    return solve_cycle(prob, plants=[NonlinearWireBonder(amplifier_lag=lag)] * len(prob.cycle.moves),
                       front_end=front_end, workers=workers)


def judge(res: CycleResult, plant: Any) -> dict[str, Any]:
    """Cycle time and residuals on ``plant`` and its perturbations."""
    rows = []
    for sc in PERTURBATIONS:
        reps = evaluate_cycle(res, plant.scaled(**sc))
        rows.append({"scales": sc, "cycle_time_s": cycle_time_on(res, reps),
                     "residuals_m_s2": [r.residual_vibration_m_s2 for r in reps],
                     "settling_s": [r.settling_time_s for r in reps]})
    nominal = rows[0]
    omega = [r for r in rows if set(r["scales"]) <= {"omega_scale"}]
    return {
        "plant": plant.name,
        "cycle_time_s": nominal["cycle_time_s"],
        "residuals_m_s2": nominal["residuals_m_s2"],
        "settling_s": nominal["settling_s"],
        "worst_residual_nominal_m_s2": max(nominal["residuals_m_s2"]),
        "worst_residual_omega_m_s2": max(max(r["residuals_m_s2"]) for r in omega),
        "worst_residual_all_m_s2": max(max(r["residuals_m_s2"]) for r in rows),
        "worst_cycle_time_s": max(r["cycle_time_s"] for r in rows),
        "perturbations": rows,
    }


def closed_loop(res: CycleResult) -> list[dict[str, Any]]:
    out = []
    for gains in ("bandwidth", "thesis"):
        for m in res.moves:
            for c in closed_loop_cases(m.solution, gains=gains):
                out.append({"move": m.name, "gains": gains, **c})
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--front-ends", nargs="*", default=sorted(FRONT_ENDS), help="front ends (default: all registered)")
    ap.add_argument("--design-plants", nargs="*", default=["nonlinear + lag", "linear, Table 7.3", "nonlinear, no lag",
                                                           "nonlinear, no lag, robust 1", "nonlinear + lag, robust 1"])
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--name", default="cycle")
    ap.add_argument("--no-closed-loop", action="store_true", help="skip the closed-loop cases")
    args = ap.parse_args(argv)
    prob = load_problem(ROOT / "problems" / "bond_cycle.toml")
    # continuous-time designs of every front end (the file's drive rate is for bang-bang only;
    # sampled designs are measured by bench_drive_rate.py)
    prob = dataclasses.replace(prob, cycle=dataclasses.replace(
        prob.cycle, moves=tuple(m.replace(drive_rate_hz=None) for m in prob.cycle.moves)))
    ev_lag = prob.evaluation_plant
    ev_nolag = NonlinearWireBonder()
    results: list[dict[str, Any]] = []
    thesis_way = None
    t_all = time.perf_counter()
    for fe in args.front_ends:
        for dp in args.design_plants:
            t0 = time.perf_counter()
            entry: dict[str, Any] = {"front_end": fe, "design_plant": dp}
            try:
                res = design(prob, fe, dp, args.workers)
                entry.update({
                    "status": res.to_dict()["status"],
                    "move_times_s": [m.move_time_s for m in res.moves],
                    "move_time_total_s": res.move_time_total_s,
                    "on_lag_plant": judge(res, ev_lag),
                    "on_nolag_plant": judge(res, ev_nolag),
                })
                if fe == "bang-bang" and dp == "linear, Table 7.3":
                    thesis_way = res
            except Exception as exc:  # a front end that cannot design this cycle is a result too
                entry.update({"status": "failed", "error": f"{type(exc).__name__}: {exc}",
                              "traceback": traceback.format_exc(limit=3)})
            entry["wall_time_s"] = time.perf_counter() - t0
            results.append(entry)
            print(f"{fe:>16} | {dp:<18} | {entry['status']:<8} | "
                  + (f"{entry['on_lag_plant']['cycle_time_s'] * 1e3:.2f} ms" if "on_lag_plant" in entry else "-")
                  + f" | {entry['wall_time_s']:.0f} s", flush=True)
            _write(args.name, results, [], t_all)  # partial results survive an interrupted run
    cl = closed_loop(thesis_way) if thesis_way is not None and not args.no_closed_loop else []
    _write(args.name, results, cl, t_all)
    return 0


def _write(name: str, results: list[dict[str, Any]], cl: list[dict[str, Any]], t_all: float) -> None:
    data = {"environment": environment(), "problem": "problems/bond_cycle.toml", "thesis_cycle_ms": THESIS_MS,
            "perturbations": list(PERTURBATIONS), "cycles": results, "closed_loop": cl,
            "wall_time_s": time.perf_counter() - t_all}
    write_results(name, data, markdown(data))


def _ms(v: float) -> str:
    return f"{v * 1e3:.2f}" if math.isfinite(v) else "not settled"


def markdown(data: dict[str, Any]) -> str:
    lines = ["# Bond-cycle benchmark", "",
             "Generated by `python benchmarks/bench_cycle.py`; cycle `problems/bond_cycle.toml` (SPEC 4.2), "
             "dwell 160.8 ms. Cycle time = move times + settling times (|tip| < 10 m/s^2) + dwell. "
             "Worst residual: max over moves of the residual vibration on the nominal plant, "
             "omega +-5 %, and (all) J +-10 %, b +-10 %.", ""]
    rows = []
    for e in data["cycles"]:
        if e["status"] == "failed":
            rows.append([e["front_end"], e["design_plant"], "failed: " + e["error"][:80], "", "", "", "", "", ""])
            continue
        lag, nolag = e["on_lag_plant"], e["on_nolag_plant"]
        rows.append([e["front_end"], e["design_plant"], _ms(e["move_time_total_s"]), _ms(lag["cycle_time_s"]),
                     f"{lag['worst_residual_nominal_m_s2']:.2f}", f"{lag['worst_residual_omega_m_s2']:.2f}",
                     f"{lag['worst_residual_all_m_s2']:.2f}", _ms(lag["worst_cycle_time_s"]),
                     f"{_ms(nolag['cycle_time_s'])} / {nolag['worst_residual_nominal_m_s2']:.2f}"])
    lines.append("## Cycle on the nonlinear plant with the amplifier lag (the evaluation plant)")
    lines.append("")
    lines.append(markdown_table(
        ["front end", "design plant", "moves (ms)", "cycle (ms)", "worst res. nominal", "worst res. omega+-5%",
         "worst res. all", "worst cycle (ms)", "no-lag plant: cycle (ms) / worst res."], rows))
    lines.append("Thesis (Table 7.6/7.7, its linear model without lag): "
                 + ", ".join(f"{k} {v} ms" for k, v in data["thesis_cycle_ms"].items()) + ".")
    lines.append("")
    lines.append("Move times (ms) per design:")
    lines.append("")
    for e in data["cycles"]:
        if e["status"] != "failed":
            lines.append(f"- {e['front_end']}, {e['design_plant']}: "
                         + ", ".join(f"{t * 1e3:.3f}" for t in e["move_times_s"]))
    lines.append("")
    if data["closed_loop"]:
        lines.append("## Closed loop (thesis 7.5), thesis-way commands (linear model, Table 7.3, robust 1)")
        lines.append("")
        lines.append("Reference = linear design model; PD on motor angle; saturation at Tm. `bandwidth` = critically "
                     "damped at 100 Hz; `thesis` = Table 4.3 KP 36 N*m/rad, KD 59.5 N*m*ms/rad (units assumed).")
        lines.append("")
        crow = [[c["move"], c["gains"], c["case"], f"{c['residual_vibration_m_s2']:.2f}",
                 f"{c['max_tracking_error_rad'] * 1e3:.3f}", f"{c['peak_pd_torque_Nm']:.3f}",
                 f"{c['rms_pd_torque_Nm']:.3f}", f"{100 * c['saturated_fraction']:.0f}"] for c in data["closed_loop"]]
        lines.append(markdown_table(["move", "gains", "case", "residual (m/s^2)", "max tracking error (mrad)",
                                     "peak PD (N*m)", "rms PD (N*m)", "saturated (%)"], crow))
    load = data["environment"].get("load_average_1_5_15")
    lines.append(f"Wall time {data['wall_time_s']:.0f} s; load average {load}.")
    return "\n".join(lines) + "\n"


if __name__ == "__main__":
    sys.exit(main())
