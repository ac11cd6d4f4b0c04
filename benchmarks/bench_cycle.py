"""Bond-cycle benchmark: the speed of designing the whole cycle against a peer looped over its
moves (issue 11 item 1), and (``--quality``) cycle time and worst residual of each front end x
design plant with the thesis's closed-loop cases (issue 5).

**Speed** (default; writes the ``speed`` part of ``benchmarks/results/cycle.{json,md}``). Variants
of ``problems/bond_cycle.toml`` (nonlinear slider-crank with the amplifier lag, SPEC 4.2):

* ``robust, 20 kHz`` -- the file as it is (robust order 2, sampled at the drive's 20 kHz): the
  issue's target (<= 1 s cold). No peer: a uniform free-T grid cannot express "a whole number of
  50 us samples", so a peer would solve another problem.
* ``robust, continuous`` -- the same without ``drive_rate_hz`` (robust order 2).
* ``nominal, continuous`` -- robust order 0, no drive rate.

Methods: **wb_ocp** = ``wb_ocp.cycle.solve_cycle(problem)`` with its defaults; **peer** = the
nonlinear benchmark's mapped-SX RK4 ``nlpsol`` (``bench_nonlinear.make_nlpsol``: N = 200, scaled,
rigid-body guess, IPOPT tol 1e-10) built and solved for each of the five moves in turn. cold = a
fresh process's build + first solve of the whole cycle (imports excluded), warm = re-solving it
(wb_ocp: ``solve_cycle`` again, its solvers cached in the process; peer: the five built solvers).
Every command is re-simulated (``wb_ocp.analysis.evaluate``, scipy DOP853) on the evaluation plant
(nonlinear + lag): sum of move times, worst residual, cycle time (moves + settling + dwell).

**Quality** (``--quality``; the ``quality`` part): the front end x design plant study of issue 5 --
cycle times and worst residuals over omega +-5 %, J +-10 %, b +-10 % on the lagged and the lag-free
plant, and the thesis-way closed-loop cases (Fig. 7.11-7.15).

Run ``python benchmarks/bench_cycle.py`` (3 rounds) or ``--quick`` (1 round, no warm re-solve, the
peer on the nominal variant only);
``--render-only`` rewrites the Markdown; ``--quality`` (about 10-20 min) the quality study. The
wb_ocp under test is whatever ``import wb_ocp`` gives (``PYTHONPATH=/path/to/checkout``).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import re
import sys
import time
import traceback
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parent))

from _common import (  # noqa: E402
    RESULTS,
    environment,
    fmt_ratio,
    fmt_s,
    interleaved,
    markdown_table,
    ratio,
    runs_from_log,
    summarise_runs,
    worker_entry,
    write_results,
)

ROOT = Path(__file__).resolve().parent.parent
#: Plant errors of the robustness columns (SPEC 5.5 / issue 5).
PERTURBATIONS = ({}, {"omega_scale": 0.95}, {"omega_scale": 1.05}, {"inertia_scale": 0.9}, {"inertia_scale": 1.1},
                 {"damping_scale": 0.9}, {"damping_scale": 1.1})
#: Thesis Table 7.6/7.7 cycle times (ms).
THESIS_MS = {"current": 285.6, "torque-optimised": 216.6, "bang-bang": 191.9, "ramped-sinusoid": 203.9}


def design(prob: Any, front_end: str, design_plant: str, workers: int) -> Any:
    """Design the cycle; ``design_plant`` may end in ``", robust N"`` to override the file's robust order."""
    from wb_ocp.cycle import solve_cycle
    from wb_ocp.demo import table_7_3_plants
    from wb_ocp.ocp.transcription import MultipleShooting
    from wb_ocp.plants import NonlinearWireBonder

    m = re.fullmatch(r"(.*), robust (\d)", design_plant)
    if m:
        return design(dataclasses.replace(prob, robust=int(m.group(2))), front_end, m.group(1), workers)
    if design_plant == "linear, Table 7.3":
        return solve_cycle(prob, plants=table_7_3_plants(), front_end=front_end, robust=1, scenarios=[],
                           transcription=MultipleShooting(), workers=workers)
    lag = design_plant == "nonlinear + lag"
    return solve_cycle(prob, plants=[NonlinearWireBonder(amplifier_lag=lag)] * len(prob.cycle.moves),
                       front_end=front_end, workers=workers)


def judge(res: Any, plant: Any) -> dict[str, Any]:
    """Cycle time and residuals on ``plant`` and its perturbations."""
    from wb_ocp.cycle import cycle_time_on, evaluate_cycle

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


def closed_loop(res: Any) -> list[dict[str, Any]]:
    from wb_ocp.analysis.closed_loop import closed_loop_cases

    out = []
    for gains in ("bandwidth", "thesis"):
        for m in res.moves:
            for c in closed_loop_cases(m.solution, gains=gains):
                out.append({"move": m.name, "gains": gains, **c})
    return out


def quality_main(argv: list[str]) -> int:
    """The front end x design plant study (``--quality``)."""
    from wb_ocp.front_ends import FRONT_ENDS
    from wb_ocp.io import load_problem
    from wb_ocp.plants import NonlinearWireBonder

    ap = argparse.ArgumentParser(description="bond-cycle quality study")
    ap.add_argument("--quality", action="store_true")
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
    quality = {"environment": environment(), "problem": "problems/bond_cycle.toml", "thesis_cycle_ms": THESIS_MS,
               "perturbations": list(PERTURBATIONS), "cycles": results, "closed_loop": cl,
               "wall_time_s": time.perf_counter() - t_all}
    data = load_results(name)
    data["quality"] = quality
    write_results(name, data, full_markdown(data))


def load_results(name: str) -> dict[str, Any]:
    """The existing ``<name>.json`` as ``{"speed": ..., "quality": ...}`` (an old flat file is the quality part)."""
    path = RESULTS / f"{name}.json"
    if not path.exists():
        return {}
    data = json.loads(path.read_text())
    if "cycles" in data:  # written before the speed part existed
        data = {"quality": data}
    return data


def full_markdown(data: dict[str, Any]) -> str:
    parts = []
    if data.get("speed"):
        parts.append(speed_markdown(data["speed"]))
    if data.get("quality"):
        q = markdown(data["quality"]).replace("# Bond-cycle benchmark", "## Bond-cycle quality (`--quality`)", 1)
        parts.append(q.replace("\n## ", "\n### ").replace("Generated by `python benchmarks/bench_cycle.py`",
                                                          "Generated by `python benchmarks/bench_cycle.py --quality`"))
    return "\n".join(parts)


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


# ---------------------------------------------------------------------------------------------
# speed (issue 11): whole-cycle design time, wb_ocp vs a peer looped over the moves

VARIANTS = ("robust, 20 kHz", "robust, continuous", "nominal, continuous")
#: Variants where a peer solves the same problem (continuous-time rest-to-rest moves).
PEER_VARIANTS = ("robust, continuous", "nominal, continuous")
CYCLE_TARGET_S = 1.0


def cycle_problem(variant: str) -> Any:
    """``problems/bond_cycle.toml`` as the variant asks (drive rate removed, robust order 0)."""
    from wb_ocp.io import load_problem

    prob = load_problem(ROOT / "problems" / "bond_cycle.toml")
    if variant.endswith("continuous"):
        prob = dataclasses.replace(prob, cycle=dataclasses.replace(
            prob.cycle, moves=tuple(m.replace(drive_rate_hz=None) for m in prob.cycle.moves)))
    if variant.startswith("nominal"):
        prob = dataclasses.replace(prob, robust=0)
    return prob


def speed_worker(spec: dict[str, Any]) -> dict[str, Any]:
    """One variant x method in a fresh process: cold (build + solve the five moves), warm re-solves."""
    from _common import time_cold_warm

    from wb_ocp.analysis import evaluate

    prob = cycle_problem(spec["variant"])
    ev = prob.evaluation_plant
    dwell = float(prob.cycle.dwell_total_s)
    if spec["method"] == "wb_ocp":
        from wb_ocp.cycle import solve_cycle

        def make() -> Any:
            return lambda: solve_cycle(prob)

        try:
            res, cold, warm = time_cold_warm(make, int(spec.get("warm", 1)))
        except Exception as exc:
            return {"status": f"failed: {type(exc).__name__}: {str(exc)[:200]}", "failed": True}
        cmds = [(m.solution, m.solution.move) for m in res.moves]
        status = res.to_dict()["status"]
        dwell = res.dwell_s
    else:
        import bench_nonlinear as nl

        cases = [nl.NLCase(prob.plant, mv, prob.robust, None, mv.name) for mv in prob.cycle.moves]

        def make() -> Any:
            solvers = [nl.make_nlpsol(c, nl.N_INTERVALS) for c in cases]
            return lambda: [f() for f in solvers]

        outs, cold, warm = time_cold_warm(make, int(spec.get("warm", 1)))
        if any(o.command is None for o in outs):
            return {"status": "failed: " + ", ".join(o.status for o in outs), "failed": True, "cold_s": cold}
        cmds = [(o.command, c.move) for o, c in zip(outs, cases)]
        status = "ok"
    out: dict[str, Any] = {"cold_s": cold, "warm_s": warm, "status": status}
    reps = []
    for cmd, mv in cmds:
        rep, _ = evaluate(cmd, ev, target=mv.end, limit=mv.vibration_limit, start=mv.start)
        reps.append(rep)
    times = [float(c.move_time_s) if hasattr(c, "move_time_s") else float(c.knots_s[-1]) for c, _ in cmds]
    out.update({"move_times_s": times, "move_time_s": sum(times),
                "residuals_m_s2": [r.residual_vibration_m_s2 for r in reps],
                "worst_residual_m_s2": max(r.residual_vibration_m_s2 for r in reps),
                "cycle_time_s": sum(times) + sum(r.settling_time_s for r in reps) + dwell})
    return out


def speed_main(args: argparse.Namespace, argv: list[str]) -> int:
    rounds = args.rounds or (1 if args.quick else 3)
    warm = 0 if args.quick else args.warm
    groups = []
    for v in args.variants:
        g = [{"method": "wb_ocp", "variant": v, "warm": warm, "label": f"{v} wb_ocp"}]
        if v in PEER_VARIANTS and not args.no_peer and not (args.quick and v.startswith("robust")):
            g.append({"method": "peer", "variant": v, "warm": warm, "label": f"{v} peer"})
        groups.append(g)
    t0 = time.perf_counter()
    env = environment()
    runs = runs_from_log(Path(__file__), groups, rounds) if args.from_runlog else interleaved(
        Path(__file__), groups, rounds, timeout_s=args.timeout,
                       log=lambda s: print(s, file=sys.stderr, flush=True))
    variants = []
    for v, g, rr in zip(args.variants, groups, runs):
        row = {"variant": v, "methods": {}}
        for spec, x in zip(g, rr):
            summ = summarise_runs(x)
            first = x[0] if x else {}
            summ.update({k: first.get(k) for k in ("move_times_s", "residuals_m_s2", "worst_residual_m_s2",
                                                    "cycle_time_s")})
            row["methods"][spec["method"]] = {**summ, "runs": x}
        variants.append(row)
    speed = {"environment": env, "load_average_end": environment().get("load_average_1_5_15"), "rounds": rounds,
             "warm": warm, "quick": args.quick, "variants": variants, "target_s": CYCLE_TARGET_S,
             "invocation": "python benchmarks/bench_cycle.py " + " ".join(argv),
             "wall_time_s": time.perf_counter() - t0}
    data = load_results(args.name)
    data["speed"] = speed
    print("wrote", *write_results(args.name, data, full_markdown(data)))
    return 0


def speed_markdown(sp: dict[str, Any]) -> str:
    env = sp["environment"]
    lines = ["# Bond cycle: design speed (issue 11) and quality", "",
             f"Speed part generated by `{sp['invocation'].strip()}` on {env['date_utc']} ({env['cpu_count']} CPUs, "
             f"casadi {env['casadi']}, wb_ocp {env['wb_ocp']}); load average {env.get('load_average_1_5_15')} at "
             f"start, {sp.get('load_average_end')} at the end; {sp['rounds']} interleaved round(s), {sp['warm']} "
             f"warm re-solve(s) per process; wall time {sp['wall_time_s'] / 60:.0f} min.", "",
             "**Read the ratios, not the absolute times**: the 2-core machine was shared with six other "
             "engineers' jobs; the ratios compare methods measured in the same interleaved rounds (one fresh "
             "process per method and round), medians over the rounds. cold = build + first design of all five "
             "moves in a fresh process (imports and IPOPT library loading excluded); warm = designing the "
             "cycle again in the same process. Peer = the mapped-SX RK4 `nlpsol` of `bench_nonlinear.py` "
             "(N = 200, scaled, rigid-body guess, IPOPT tol 1e-10) looped over the five moves. Every command "
             "is re-simulated by scipy DOP853 (`wb_ocp.analysis.evaluate`) on the evaluation plant (nonlinear "
             "+ amplifier lag); cycle = moves + settling (|tip| < 10 m/s²) + 160.8 ms dwell.", ""]
    rows = []
    for v in sp["variants"]:
        w = v["methods"].get("wb_ocp", {})
        for k, m in v["methods"].items():
            rows.append([v["variant"], "wb_ocp solve_cycle" if k == "wb_ocp" else "peer: nlpsol x 5 moves",
                         _ms(m["move_time_s"]) if m.get("move_time_s") else "-",
                         _ms(m["cycle_time_s"]) if m.get("cycle_time_s") else "-",
                         f"{m['worst_residual_m_s2']:.3g}" if m.get("worst_residual_m_s2") is not None else "-",
                         fmt_s(m.get("cold_median_s"), 2), fmt_s(m.get("warm_median_s"), 2),
                         "" if k == "wb_ocp" else fmt_ratio(ratio(m.get("cold_median_s"), w.get("cold_median_s"))),
                         "" if k == "wb_ocp" else fmt_ratio(ratio(m.get("warm_median_s"), w.get("warm_median_s"))),
                         str(m.get("status"))[:30]])
    lines.append(markdown_table(["variant", "method", "moves (ms)", "cycle (ms)", "worst residual (m/s²)",
                                 "cold (s)", "warm (s)", "peer/wb_ocp cold", "peer/wb_ocp warm", "status"], rows))
    rob = next((v for v in sp["variants"] if v["variant"] == "robust, 20 kHz"), None)
    if rob and rob["methods"].get("wb_ocp", {}).get("cold_median_s") is not None:
        c = rob["methods"]["wb_ocp"]["cold_median_s"]
        lines.append(f"Target (issue 11): the robust bond cycle (`problems/bond_cycle.toml`) cold in ≤ "
                     f"{sp['target_s']:g} s of solve time: {c:.1f} s here -- "
                     f"{'met' if c <= sp['target_s'] else 'not met'} (absolute time on a loaded machine).")
    lines += [f"- {n}" for n in sp.get("notes", [])]
    lines += ["", "No peer on `robust, 20 kHz`: the file designs each move as a whole number of 50 µs drive "
              "samples (sampled-data minimum time); a free-T uniform grid solves a different problem there.", ""]
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if worker_entry(argv, speed_worker):
        return 0
    if "--quality" in argv:
        return quality_main(argv)
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quality", action="store_true", help="run the front end x design plant study instead")
    ap.add_argument("--quick", action="store_true",
                    help="1 round, no warm re-solve, the peer on the nominal variant only (its robust one is slow)")
    ap.add_argument("--rounds", type=int, help="interleaved rounds (default 3, quick 1)")
    ap.add_argument("--warm", type=int, default=1)
    ap.add_argument("--variants", nargs="*", default=list(VARIANTS), choices=VARIANTS)
    ap.add_argument("--no-peer", action="store_true")
    ap.add_argument("--timeout", type=float, default=900.0, help="per-process cap (s); a run over it is recorded")
    ap.add_argument("--name", default="cycle")
    ap.add_argument("--from-runlog", action="store_true",
                    help="rebuild the results from the workers' run log (an interrupted run) instead of solving")
    ap.add_argument("--render-only", action="store_true", help="rewrite <name>.md from <name>.json")
    args = ap.parse_args(argv)
    if args.render_only:
        data = load_results(args.name)
        print("wrote", *write_results(args.name, data, full_markdown(data)))
        return 0
    return speed_main(args, argv)


if __name__ == "__main__":
    sys.exit(main())
