"""Parameterisation benchmark (thesis section 7.6, Tables 7.5-7.7; issue 4).

For each thesis move (``problems/thesis/*.toml``, linear model with the Table 7.3 inertia) and each
front end and baseline -- bang-bang robust order 0 and 1, ramped sinusoid, S-curve, ZV/ZVD/EI shaped
rigid bang-bang, the current waveform, its torque-optimised rescaling, and the thesis's discrete
least squares -- the move time, peak torque, residual vibration on the nominal model and at omega
-5 % / +5 %, settling time, 1 % insensitivity (and the widths at 5-20 %) and solve time; cycle totals
per method (sum of move times + 160.8 ms dwell, Table 7.6/7.7, and with settling times added); the
thesis's values beside ours with a line explaining each difference; PNG figures like Fig. 7.23
(torque profiles) and Fig. 7.17 (sensitivity curves).

    python benchmarks/bench_parameterisations.py            # writes benchmarks/results/parameterisations.*
    python benchmarks/bench_parameterisations.py --quick    # two moves, no LSQ (a smoke run)
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

from _common import RESULTS, environment, markdown_table, write_results  # noqa: E402

from wb_ocp.analysis import evaluate  # noqa: E402
from wb_ocp.analysis.sensitivity import LEVELS, sensitivity_curve  # noqa: E402
from wb_ocp.baselines.current_waveform import CURRENT_MOVE_TIMES_S, current_command, torque_optimised_command  # noqa: E402
from wb_ocp.baselines.pao_lsq import solve_lsq  # noqa: E402
from wb_ocp.baselines.shapers import shaped_bang_bang  # noqa: E402
from wb_ocp.design import solve  # noqa: E402
from wb_ocp.io import load_problem  # noqa: E402

ROOT = Path(__file__).resolve().parent.parent
MOVES = ["descent_first_bond", "ascent_loop", "descent_second_bond", "ascent_clamp", "rise_reset"]
#: Dwell per bond cycle, ms (Table 7.7, current command's "total non-move time").
DWELL_MS = 160.8
OMEGA_ERRORS = (0.95, 1.05)

# Source: thesis Table 7.7 (move times, ms; "total non-move time" and cycle time, ms)
THESIS_MOVE_MS = {
    "current": [35.0, 17.0, 34.0, 18.6, 20.2],
    "torque-optimised": [15.5, 7.8, 14.9, 8.39, 9.13],
    "bang-bang r1": [7.04, 5.52, 5.52, 3.90, 7.24],
    "ramped-sinusoid": [10.6, 7.89, 7.89, 5.28, 9.51],
}
THESIS_CYCLE_MS = {"current": 285.6, "torque-optimised": 216.6, "bang-bang r1": 191.9, "ramped-sinusoid": 203.9}
THESIS_NON_MOVE_MS = {"current": 160.8, "torque-optimised": 160.88, "bang-bang r1": 162.68, "ramped-sinusoid": 163.03}
# Source: thesis Table 7.1 (rigid-body move times, ms)
THESIS_RIGID_MS = [6.7, 5.1, 5.1, 3.8, 7.3]
# Source: thesis Table 7.5 (1 % insensitivity in omega, move 4 = ascent to clamp)
THESIS_INSENSITIVITY_MOVE4 = {"bang-bang r0": 0.061, "bang-bang r1": 0.1655, "ramped-sinusoid": 0.2431}

#: Why our number differs from the thesis's, per method (Markdown notes).
EXPLAIN = {
    "current": "Same move times by construction (the current waveform is rebuilt from Table 7.7's times as "
               "quintic velocity humps: the measured data are not available).",
    "torque-optimised": "The thesis time-scaled its fitted degree-10 velocity profile to a 50 000 rad/s^2 peak "
                        "acceleration; ours scales the quintic hump until the peak torque (damping included) "
                        "reaches Tm, so the shape and the binding limit differ.",
    "bang-bang r1": "Same model and OCP as the thesis; descent to first bond and ascent to loop reproduce "
                    "Table 7.7 within 0.5 %. Table 7.7's clamp (3.90 ms) and reset (7.24 ms) are below what a "
                    "robust command on the stated model allows (7.24 ms is even below its own rigid-body "
                    "time 7.3 ms); ours are 4.12 ms and 7.50 ms. Descent to second bond equals ascent to "
                    "loop in both (same amplitude and Table 7.3 inertia).",
    "ei": "Not in the thesis. EI leaves V = 5 % of the unshaped vibration at the model frequency by design "
          "(4.5 % with the damping correction), so its residual is 17-40 m/s^2 on the nominal model and its 1 % "
          "width is 0; it is meant to be judged at the 5 % level, where it is the widest shaper.",
    "ramped-sinusoid": "The thesis gives no formula for its ramped sinusoid (papers not consulted); ours is "
                       "SPEC 5.4's definition (8 harmonics, low excitation over omega +-15 %, minimum time "
                       "under |u| <= Tm and rest at the end). It lands within 1 % of Table 7.7 on the first three "
                       "moves and on the cycle (204.4 vs 203.9 ms) but is 16 % longer on the clamp and reset, "
                       "where the thesis's basis or band evidently differed; the solver is not the cause (the "
                       "same OCP gives the thesis's bang-bang times).",
}


def methods(prob: Any, quick: bool) -> dict[str, Any]:
    """Name -> callable returning ``(command_or_solution, solve_time_s, extra)``."""
    plant, move = prob.plant, prob.move
    a, b, Tm = move.start, move.end, move.torque_limit

    def ocp(front_end: str, robust: int):
        def run():
            sol = solve(plant, move, front_end, robust=robust)
            return sol, sol.solve_time_s, {"status": sol.status, "iterations": sol.iterations,
                                           "decision": _short_decision(sol.decision)}
        return run

    def ocp_opts(front_end: str, robust: int, **options: Any):
        def run():
            sol = solve(plant, move, front_end, robust=robust, **options)
            return sol, sol.solve_time_s, {"status": sol.status, "iterations": sol.iterations,
                                           "decision": _short_decision(sol.decision), "options": options}
        return run

    def timed(make):
        def run():
            t0 = time.perf_counter()
            out = make()
            return out, time.perf_counter() - t0, {}
        return run

    def lsq():
        r = solve_lsq(plant.robustified(1), a, b, Tm)
        return r.command, r.solve_time_s, {"samples": r.samples, "sample_time_s": r.sample_time_s,
                                           "design": "robust order 1"}

    out: dict[str, Any] = {
        "bang-bang r0": ocp("bang-bang", 0),
        "bang-bang r1": ocp("bang-bang", 1),
        "ramped-sinusoid": ocp("ramped-sinusoid", 0),
        "s-curve": ocp("s-curve", 0),
        "s-curve shared": ocp_opts("s-curve", 0, structure="two-pulse", ramps="shared"),
        "zv": timed(lambda: shaped_bang_bang(plant, a, b, Tm, "zv")),
        "zvd": timed(lambda: shaped_bang_bang(plant, a, b, Tm, "zvd")),
        "ei": timed(lambda: shaped_bang_bang(plant, a, b, Tm, "ei")),
        "current": timed(lambda: current_command(plant, a, b, CURRENT_MOVE_TIMES_S[move.name])),
        "torque-optimised": timed(lambda: torque_optimised_command(plant, a, b, Tm)),
    }
    if not quick:
        out["lsq r1"] = lsq
    return out


def _short_decision(d: Any) -> dict[str, Any]:
    keep = ("signs", "durations_s", "coefficients", "coefficient_sum", "ramp_times_s", "hold_times_s", "levels_Nm",
            "band_measure")
    return {k: v for k, v in d.to_dict().items() if k in keep}


def evaluate_command(obj: Any, prob: Any) -> dict[str, Any]:
    """Residual at nominal and +-5 % omega (simulation), settling, sensitivity widths (modal)."""
    plant, move = prob.plant, prob.move
    kw = {"target": move.end, "start": move.start, "limit": move.vibration_limit}
    rep, traj = evaluate(obj, plant, **kw)
    off = {f"{r:g}": evaluate(obj, plant.scaled(omega_scale=r), **kw)[0] for r in OMEGA_ERRORS}
    curve = sensitivity_curve(obj, plant, "omega", (0.6, 1.4), 1601, start=move.start, end=move.end)
    cmd = obj.command if hasattr(obj, "command") else obj
    return {
        "move_time_s": cmd.duration_s,
        "peak_torque_Nm": float(np.max(np.abs(cmd.values))),
        "residual_m_s2": rep.residual_vibration_m_s2,
        "percentage_residual": rep.percentage_residual,
        "residual_omega_m_s2": {k: v.residual_vibration_m_s2 for k, v in off.items()},
        "percentage_residual_omega": {k: v.percentage_residual for k, v in off.items()},
        "settling_time_s": rep.settling_time_s,
        "end_position_error": rep.end_position_error,
        "insensitivity_1pct": curve.insensitivity_1pct,
        "insensitivity_by_level": curve.by_level(),
        "_curve": curve,
        "_traj": traj,
        "_cmd": cmd,
    }


def run(quick: bool = False) -> dict[str, Any]:
    moves = MOVES[3:5] if quick else MOVES
    rows: dict[str, dict[str, Any]] = {}
    for name in moves:
        prob = load_problem(ROOT / "problems" / "thesis" / f"{name}.toml")
        rows[name] = {}
        for mname, make in methods(prob, quick).items():
            obj, solve_time, extra = make()
            res = evaluate_command(obj, prob)
            res.update(solve_time_s=solve_time, **extra)
            rows[name][mname] = res
            print(f"{name:22s} {mname:18s} {res['move_time_s'] * 1e3:8.4f} ms  residual {res['residual_m_s2']:.3g}"
                  f"  ins1% {res['insensitivity_1pct']:.4f}  {solve_time:.2f} s", file=sys.stderr, flush=True)
    return {"moves": moves, "rows": rows}


def cycle_totals(rows: dict[str, dict[str, Any]], moves: list[str]) -> dict[str, dict[str, Any]]:
    """Per method: sum of move times + dwell, and with settling times too (ms)."""
    out = {}
    for m in rows[moves[0]]:
        mv = sum(rows[n][m]["move_time_s"] for n in moves) * 1e3
        st = sum(rows[n][m]["settling_time_s"] for n in moves) * 1e3
        out[m] = {"sum_move_ms": mv, "cycle_ms": mv + DWELL_MS, "settling_ms": st,
                  "cycle_with_settling_ms": mv + st + DWELL_MS,
                  "all_within_limit": all(rows[n][m]["residual_m_s2"] <= 10.0 for n in moves)}
    return out


def matching_level(rows: dict[str, dict[str, Any]]) -> dict[str, Any]:
    """Which level reproduces Table 7.5 (move 4).

    Judged on the two bang-bang commands (the same OCP as the thesis's; our ramped sinusoid is our own
    definition): the mean relative error of the widths at each of :data:`LEVELS`, and per command the level
    at which its width equals the thesis's (scanned in 0.1 % steps from 0.1 to 40 %).
    """
    r4 = rows.get("ascent_clamp")
    if r4 is None:
        return {}
    same_ocp = [m for m in THESIS_INSENSITIVITY_MOVE4 if m.startswith("bang-bang")]
    errs = {}
    for lv in LEVELS:
        key = f"{lv:g}"
        errs[key] = float(np.mean([abs(r4[m]["insensitivity_by_level"][key] / THESIS_INSENSITIVITY_MOVE4[m] - 1.0)
                                   for m in same_ocp]))
    scan = np.round(np.arange(0.1, 40.0001, 0.1), 1)
    equivalent = {}
    for m, v in THESIS_INSENSITIVITY_MOVE4.items():
        widths = np.array([r4[m]["_curve"].insensitivity(float(lv)) for lv in scan])
        hit = np.flatnonzero(widths >= v)
        equivalent[m] = float(scan[hit[0]]) if hit.size else None
    return {"judged_on": same_ocp, "mean_relative_error_by_level": errs, "best_level_pct": min(errs, key=errs.get),
            "equivalent_level_pct": equivalent}


def figure_data(rows: dict[str, dict[str, Any]], moves: list[str]) -> dict[str, Any]:
    """JSON-able inputs of the figures: the compared commands and sensitivity curves of one move."""
    name = "ascent_clamp" if "ascent_clamp" in rows else moves[0]
    r = rows[name]
    shown = ("torque-optimised", "bang-bang r1", "ramped-sinusoid", "s-curve")
    curves = ("bang-bang r0", "bang-bang r1", "ramped-sinusoid", "s-curve", "zvd", "ei")
    return {"move": name, "commands": {m: r[m]["_cmd"].to_dict() for m in shown},
            "ratio": r[curves[0]]["_curve"].ratio.tolist(),
            "curves": {m: r[m]["_curve"].percentage_residual.tolist() for m in curves}}


#: Sensitivity curves are drawn from this percentage up (the exact zero at ratio 1 would set the scale).
PLOT_FLOOR_PCT = 1e-3


def figures(fd: dict[str, Any]) -> dict[str, str]:
    """Fig. 7.23-like torque profiles and Fig. 7.17-like sensitivity curves (PNG)."""
    from wb_ocp.analysis import simulate
    from wb_ocp.command import Command
    from wb_ocp.plotting import plot_curves, plot_trajectories

    name = fd["move"]
    prob = load_problem(ROOT / "problems" / "thesis" / f"{name}.toml")
    # a short window after the move, so the profiles are readable (the metrics used the full window)
    items = []
    for m, d in fd["commands"].items():
        cmd = Command.from_dict(d)
        items.append((m, cmd, simulate(cmd, prob.plant, after_s=4e-3, start=prob.move.start)))
    out = {}
    p = RESULTS / "parameterisations_torques.png"
    plot_trajectories(items, p, limit=10.0, title=f"{name}: torque profiles (cf. thesis Fig. 7.23)")
    out["torques"] = str(p.relative_to(ROOT))
    p = RESULTS / "parameterisations_sensitivity.png"
    plot_curves(np.array(fd["ratio"]), {m: np.maximum(np.array(v), PLOT_FLOOR_PCT) for m, v in fd["curves"].items()},
                p, xlabel="omega actual / model", ylabel="percentage residual vibration (%)", hlines=LEVELS,
                logy=True, title=f"{name}: sensitivity to omega (cf. thesis Fig. 7.17; floor {PLOT_FLOOR_PCT:g} %)")
    out["sensitivity"] = str(p.relative_to(ROOT))
    return out


def nonlinear_check(rows: dict[str, dict[str, Any]]) -> list[dict[str, Any]]:
    """Every front end on the nonlinear slider-crank plant (ascent to clamp, robust 0), re-simulated there."""
    from wb_ocp.plants import convert

    prob = load_problem(ROOT / "problems" / "thesis" / "ascent_clamp.toml")
    plant = convert(prob.plant, "nonlinear", prob.move.start, prob.move.end)
    out = []
    for fe in ("bang-bang", "ramped-sinusoid", "s-curve"):
        t0 = time.perf_counter()
        sol = solve(plant, prob.move, fe)
        dt = time.perf_counter() - t0
        rep, _ = evaluate(sol, plant)
        out.append({"front_end": fe, "move_time_s": sol.move_time_s, "peak_torque_Nm": sol.peak_torque_Nm,
                    "residual_m_s2": rep.residual_vibration_m_s2, "end_position_error": rep.end_position_error,
                    "solve_time_s": dt})
        print(f"nonlinear {fe:18s} {sol.move_time_s * 1e3:8.4f} ms residual {rep.residual_vibration_m_s2:.3g} "
              f"{dt:.1f} s", file=sys.stderr, flush=True)
    return out


def _f(v: float | str, d: int = 3) -> str:
    v = float(v)  # the JSON holds non-finite numbers as strings
    return f"{v:.{d}f}" if np.isfinite(v) else "not settled"


def markdown(data: dict[str, Any]) -> str:
    moves, rows = data["moves"], data["rows"]
    lines = ["# Parameterisation benchmark (issue 4)", "",
             "Linear design model (Table 7.3 inertia per move), evaluated on the same model by scipy DOP853 "
             "(residuals) and by the vectorised modal sensitivity (widths, omega 0.6-1.4, 1601 points). "
             f"Generated by `python benchmarks/bench_parameterisations.py` on {data['environment']['date_utc']}.", ""]
    for n in moves:
        i = MOVES.index(n)
        lines += [f"## {n} (rigid-body bound: thesis {THESIS_RIGID_MS[i]} ms)", ""]
        hdr = ["method", "move ms", "thesis ms", "peak N*m", "residual m/s^2", "% at 0.95 w", "% at 1.05 w",
               "settling ms", "1 % ins.", "10 % ins.", "15 % ins.", "solve s"]
        body = []
        for m, r in rows[n].items():
            th = THESIS_MOVE_MS.get(m)
            body.append([m, _f(r["move_time_s"] * 1e3, 4), f"{th[i]:g}" if th else "-", _f(r["peak_torque_Nm"], 4),
                         f"{r['residual_m_s2']:.3g}", f"{r['percentage_residual_omega']['0.95']:.3g}",
                         f"{r['percentage_residual_omega']['1.05']:.3g}", _f(r["settling_time_s"] * 1e3, 3),
                         _f(r["insensitivity_1pct"], 4), _f(r["insensitivity_by_level"]["10"], 4),
                         _f(r["insensitivity_by_level"]["15"], 4), _f(r["solve_time_s"], 3)])
        lines += [markdown_table(hdr, body)]
    lines += ["## Cycle totals (sum of move times + 160.8 ms dwell; Table 7.6/7.7)", ""]
    body = []
    for m, c in data["cycles"].items():
        body.append([m, _f(c["sum_move_ms"], 3), _f(c["cycle_ms"], 2), _f(c["cycle_with_settling_ms"], 2),
                     f"{THESIS_CYCLE_MS[m]:g}" if m in THESIS_CYCLE_MS else "-",
                     "yes" if c["all_within_limit"] else "no"])
    lines += [markdown_table(["method", "sum of moves ms", "cycle ms", "cycle + settling ms", "thesis cycle ms",
                              "all residuals <= 10 m/s^2"], body)]
    if len(moves) < len(MOVES):
        lines += ["(quick run: only some moves, so the cycle totals are partial)", ""]
    lines += ["## Why the numbers differ from the thesis", ""]
    lines += [f"- **{m}**: {t}" for m, t in EXPLAIN.items()]
    lines += ["- **Cycle totals**: the thesis's \"total non-move time\" grows from 160.8 ms (current) to "
              "160.88/162.68/163.03 ms, i.e. it adds settling to the dwell; our `cycle ms` column adds the dwell "
              "only (designed moves end at rest: settling is 0 on the design model), `cycle + settling` adds both.",
              "- **Baselines without a thesis column** (ZV/ZVD/EI shapers, S-curve, LSQ, non-robust bang-bang) are "
              "not in Table 7.7. `s-curve` is the default (the bang-bang design's arcs with ramps, no rate limit), "
              "`s-curve shared` is the classic two-pulse, one-ramp-time S-curve; `lsq r1` is the thesis's discrete "
              "least squares (0.1 ms samples) on the robust design model.", ""]
    ml = data.get("matching_level", {})
    if ml:
        lines += ["## Table 7.5: which level reproduces the thesis's insensitivity widths", "",
                  "Ascent to clamp (move 4), band width around omega_actual/omega_model = 1:", ""]
        r4 = rows["ascent_clamp"]
        body = [[m, f"{v:g}"] + [_f(r4[m]["insensitivity_by_level"][f"{lv:g}"], 4) for lv in LEVELS]
                for m, v in THESIS_INSENSITIVITY_MOVE4.items()]
        lines += [markdown_table(["method", "thesis"] + [f"{lv:g} %" for lv in LEVELS], body)]
        err = ", ".join(f"{k} %: {v:.2f}" for k, v in ml["mean_relative_error_by_level"].items())
        eq = ", ".join(f"{m}: {v} %" for m, v in ml["equivalent_level_pct"].items())
        lines += [f"Mean relative error of the two bang-bang widths against Table 7.5, by level: {err}. "
                  f"Best match: **{ml['best_level_pct']} %**. Level at which each width equals the thesis's: {eq}. "
                  "The stated 1 % definition gives much narrower bands for both bang-bang commands; the thesis's "
                  "widths correspond to a level of roughly 10-15 %. The ordering (robust > non-robust, ramped "
                  "sinusoid > non-robust) holds at every level. Our ramped sinusoid is wider than the thesis's "
                  "because its band requirement (+-15 %) is ours.", ""]
    if data.get("nonlinear"):
        lines += ["## Nonlinear plant (ascent to clamp, robust order 0, designed and re-simulated on the slider-crank)",
                  ""]
        body = [[r["front_end"], _f(r["move_time_s"] * 1e3, 4), _f(r["peak_torque_Nm"], 4), f"{r['residual_m_s2']:.3g}",
                 f"{r['end_position_error']:.2e}", _f(r["solve_time_s"], 2)] for r in data["nonlinear"]]
        lines += [markdown_table(["front end", "move ms", "peak N*m", "residual m/s^2", "end error rad", "solve s"],
                                 body)]
    lines += ["## Figures", ""] + [f"- `{v}`" for v in data["figures"].values()] + [""]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="two moves, no LSQ")
    ap.add_argument("--markdown-only", action="store_true",
                    help="re-render parameterisations.md (and the figures) from the saved JSON (no solves)")
    args = ap.parse_args(argv)
    if args.markdown_only:
        import json

        from wb_ocp.io import write_atomic

        data = json.loads((RESULTS / "parameterisations.json").read_text())
        if "figure_data" in data:
            data["figures"] = figures(data["figure_data"])
        write_atomic(RESULTS / "parameterisations.md", markdown(data))
        return 0
    t0 = time.perf_counter()
    data = run(args.quick)
    data["cycles"] = cycle_totals(data["rows"], data["moves"])
    data["matching_level"] = matching_level(data["rows"])
    data["figure_data"] = figure_data(data["rows"], data["moves"])
    data["figures"] = figures(data["figure_data"])
    data["nonlinear"] = nonlinear_check(data["rows"])
    data["thesis"] = {"move_ms": THESIS_MOVE_MS, "cycle_ms": THESIS_CYCLE_MS, "non_move_ms": THESIS_NON_MOVE_MS,
                      "rigid_ms": THESIS_RIGID_MS, "insensitivity_move4": THESIS_INSENSITIVITY_MOVE4}
    data["environment"] = environment()
    data["wall_time_s"] = time.perf_counter() - t0
    for n in data["moves"]:
        for r in data["rows"][n].values():
            for k in ("_curve", "_traj", "_cmd"):
                r.pop(k, None)
    md = markdown(data)
    write_results("parameterisations", data, md)
    print(md)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
